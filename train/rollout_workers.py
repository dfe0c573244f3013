"""Rollout workers on Ray for ``corridor-safe train --ray [ADDRESS] --rollout-workers N``.

Each worker is a Ray actor (one CPU) holding its own vectorised simulator with its share of ``num_envs``, a
copy of the policy, and the shield when the config trains with it.  Every iteration the driver puts the
weights into Ray's object store once; each worker loads them and collects its share of
``batch_transitions`` with :func:`.ppo.collect_rollout` (whole episodes, per-UAV trajectories and GAE
exactly as in one process); the driver joins the shares in worker order (:func:`.ppo.concat_rollouts`)
and runs the PPO update and the curriculum on all of them.  A worker whose process dies is rebuilt and its
share collected again (``WORKER_RESTARTS``); that is exact, since a share is a function of the weights,
zeta, iteration and RNG state it is given.  Resuming works with or without Ray: the checkpoint is the
driver's state.

What is bit-identical to a single-process run:

* **One worker: the whole run.**  Its simulator has all ``num_envs`` environments and is reset with the
  same iteration seed, and the driver's torch RNG state travels to the worker and back, so it draws the
  same actions; the update runs on the driver as before.
* **N > 1 workers: not identical, a sample of the same process.**  Worker w's environments are reset from
  (config.seed, iteration, w), its actions come from a torch generator seeded from the same triple, and
  each share stops recording at its own ``ceil(batch_transitions / N)`` transitions (its episodes still
  end whole).  Such a run is reproducible for the same N.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import torch

from corridor_safe.runtime.distributed import RaySession

from .config import TrainConfig
from .models import make_model
from .ppo import Rollout, collect_rollout, concat_rollouts, iteration_seed, make_env

__all__ = ["WORKER_RESTARTS", "RolloutPool", "share_config"]

WORKER_RESTARTS = 3  # times a rollout worker whose process died is rebuilt (its share collected again)


def share_config(config: TrainConfig, workers: int, index: int) -> TrainConfig:
    """Worker ``index``'s config of ``workers``: its share of the environments (the first ones get one more
    when they do not divide) and of ``batch_transitions``; everything else as given."""
    if not 1 <= workers <= config.num_envs:
        raise ValueError(f"--rollout-workers must lie in 1..num_envs = {config.num_envs}, got {workers}")
    envs = config.num_envs // workers + (index < config.num_envs % workers)
    return dataclasses.replace(
        config, num_envs=envs, batch_transitions=math.ceil(config.batch_transitions / workers)
    )


def worker_seed(config: TrainConfig, iteration: int, index: int, workers: int) -> int:
    """The seed of worker ``index``'s simulator episodes and action samples in ``iteration``."""
    if workers == 1:
        return iteration_seed(config, iteration)
    return int(np.random.SeedSequence([config.seed, iteration, index]).generate_state(1)[0])


class RolloutWorker:
    """The body of one Ray actor: a simulator, a policy copy and (with ``config.shield``) a shield."""

    def __init__(self, config_fields: dict, workers: int, index: int):
        self.full = TrainConfig.from_dict(config_fields)
        self.workers, self.index = workers, index
        self.config = share_config(self.full, workers, index)
        torch.set_num_threads(self.config.num_threads)
        self.model = make_model(self.config.model, self.config)
        self.env = make_env(self.config, self.config.zeta_start)
        self.shield = None
        if self.config.shield:
            from corridor_safe.shields import CBFShield

            self.shield = CBFShield()

    def ready(self) -> bool:
        return True

    def collect(self, weights: dict, zeta: float, iteration: int, torch_rng: torch.Tensor | None):
        """This worker's share of ``iteration``'s rollout at ``zeta``; with one worker ``torch_rng`` is the
        driver's torch RNG state, used for the samples and returned advanced (else None)."""
        self.model.load_state_dict(weights)
        self.env.zeta = zeta
        seed = worker_seed(self.full, iteration, self.index, self.workers)
        if torch_rng is not None:
            torch.set_rng_state(torch_rng)
        else:
            torch.manual_seed(seed)
        rollout = collect_rollout(self.model, self.env, self.config, seed, self.shield)
        return rollout, (torch.get_rng_state() if torch_rng is not None else None)


class RolloutPool:
    """``workers`` :class:`RolloutWorker` actors on a Ray session (a local one with ``workers`` CPUs, or the
    cluster at ``address``), used as a context manager; :meth:`collect` stands in for
    :func:`.ppo.collect_rollout` in the training loop.  ``startup_s``: seconds until every actor was built."""

    def __init__(self, config: TrainConfig, workers: int, address: str | None = None):
        for index in range(workers):
            share_config(config, workers, index)  # refuse a worker count the config cannot split
        self.config, self.workers = config, workers
        self.session = RaySession(workers=workers if address is None else None, address=address)
        self.startup_s: float | None = None
        self.actors: list = []  # the workers' Ray actor handles, in worker order, while open

    def __enter__(self) -> RolloutPool:
        t0 = time.perf_counter()
        ray = self.session.__enter__().ray
        actor = ray.remote(num_cpus=1, max_restarts=WORKER_RESTARTS, max_task_retries=WORKER_RESTARTS)(
            RolloutWorker
        )
        fields = self.config.to_dict()
        self.actors = [actor.remote(fields, self.workers, i) for i in range(self.workers)]
        ray.get([a.ready.remote() for a in self.actors])
        self.startup_s = time.perf_counter() - t0
        return self

    def __exit__(self, *exc_info) -> None:
        self.actors = []
        self.session.__exit__(*exc_info)

    def collect(self, model: torch.nn.Module, zeta: float, iteration: int) -> Rollout:
        """One iteration's rollout from every worker, the weights broadcast once, shares joined in worker
        order; ``seconds`` is the wall-clock time of the whole collection."""
        ray = self.session.ray
        t0 = time.perf_counter()
        weights = ray.put({k: v.detach().cpu() for k, v in model.state_dict().items()})
        rng = torch.get_rng_state() if self.workers == 1 else None
        parts = ray.get([a.collect.remote(weights, zeta, iteration, rng) for a in self.actors])
        if rng is not None:
            torch.set_rng_state(parts[0][1])
        rollout = concat_rollouts([p[0] for p in parts])
        rollout.seconds = time.perf_counter() - t0
        return rollout
