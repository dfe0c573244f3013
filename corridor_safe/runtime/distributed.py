"""Evaluation batches as Ray tasks: a local pool of worker processes or a Ray cluster flies the batches of
a setting, and the driver merges them into the record a serial run (:func:`.evaluation.evaluate_setting`)
returns.

Each task receives a :class:`BatchRecipe` (how to build a controller factory and a shield, and the
simulator's keyword arguments) and the seeds of its episodes, and builds its own simulator, controller and
shield; nothing heavier is pickled per task.  Episode i is seeded from (seed, i) alone
(:func:`.evaluation.episode_seeds`), and batches are merged in episode order.  A task whose worker process
dies is retried (``BATCH_RETRIES``); finished batches go to the :class:`.evaluation.BatchStore` as they
arrive, so an interrupted run resumes.  Ray (the ``scale`` extra) is imported only when a pool is opened.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from corridor_safe.core.arguments import int_at_least, require_extra
from corridor_safe.core.env import EpisodeOutcome

from .evaluation import BatchStore, NcfoHits, ShieldStats, episode_seeds, run_batch, setting_record

__all__ = [
    "BATCH_RETRIES",
    "BatchRecipe",
    "RayPool",
    "add_distributed_args",
    "pool_from_args",
]

BATCH_RETRIES = 3  # times a batch is flown again after its worker process died
_HANDLED_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@dataclass(frozen=True)
class BatchRecipe:
    """What a Ray task builds to fly a batch.  ``build_controllers()`` returns a zero-argument controller
    factory (as :func:`.evaluation.run_batch` takes); ``make_shield()`` returns a shield
    (:class:`corridor_safe.shields.CBFShield` or a ``functools.partial`` of it), None flies unshielded.
    Both are pickled by reference, so they must be module-level callables or partials of them.
    ``env_kwargs`` go to :class:`corridor_safe.core.env.CorridorEnv`."""

    build_controllers: Callable[[], Callable[[], Callable]]
    make_shield: Callable[[], object] | None = None
    env_kwargs: dict = field(default_factory=dict)


def fly_batch(recipe: BatchRecipe, seeds: list[int]) -> tuple[list[EpisodeOutcome], ShieldStats, NcfoHits]:
    """The body of one Ray task: build the controller factory and the shield, fly ``seeds`` together."""
    shield = recipe.make_shield() if recipe.make_shield is not None else None
    return run_batch(recipe.build_controllers(), seeds, shield, **recipe.env_kwargs)


class RayPool:
    """A Ray session for evaluation, used as a context manager: ``workers`` starts a local Ray with that
    many CPUs (one batch per CPU at a time); otherwise ``address`` joins a running cluster ("auto": the
    one this machine belongs to or RAY_ADDRESS).  Ray's log lines stay off stdout (workers' output is not
    forwarded, the driver logs warnings and worse to stderr), and the process's SIGINT/SIGTERM handlers
    are restored after shutdown.  ``startup_s``: seconds ``ray.init`` took."""

    def __init__(self, workers: int | None = None, address: str | None = None):
        if (workers is None) == (address is None):
            raise ValueError("RayPool takes either a local worker count or a cluster address")
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers, self.address = workers, address
        self.startup_s: float | None = None
        self._ray = None
        self._fly = None
        self._handlers: dict = {}

    def __enter__(self) -> RayPool:
        try:
            import ray
        except ImportError as exc:
            raise ImportError(
                f"Ray evaluation needs the scale extra: pip install 'corridor-safe[scale]' ({exc})"
            ) from None
        self._handlers = {s: signal.getsignal(s) for s in _HANDLED_SIGNALS}
        t0 = time.perf_counter()
        ray.init(
            address="local" if self.workers is not None else self.address,
            num_cpus=self.workers,
            include_dashboard=False,
            log_to_driver=False,
            logging_level=logging.WARNING,
        )
        self.startup_s = time.perf_counter() - t0
        self._ray = ray
        self._fly = ray.remote(max_retries=BATCH_RETRIES)(fly_batch)
        return self

    def __exit__(self, *exc_info) -> None:
        self._ray.shutdown()
        for s, handler in self._handlers.items():
            signal.signal(s, handler)
        self._ray = self._fly = None

    def run_episodes(
        self,
        recipe: BatchRecipe,
        episodes: int,
        seed: int,
        batch: int = 50,
        progress: Callable[[int], None] | None = None,
        store: BatchStore | None = None,
    ) -> tuple[list[EpisodeOutcome], ShieldStats, NcfoHits]:
        """:func:`.evaluation.run_episodes` on the pool: the same episodes in the same batches, stored
        batches read back, the others flown as Ray tasks and saved to ``store`` as each finishes;
        ``progress`` is called with each finished batch's episode count.  On an exception (Ctrl-C
        included) the batches still in flight are cancelled."""
        if self._ray is None:
            raise RuntimeError("RayPool.run_episodes outside its 'with' block")
        seeds = episode_seeds(seed, episodes)
        finished: dict[int, tuple] = {}
        in_flight: dict = {}
        try:
            for start in range(0, episodes, batch):
                chunk = seeds[start : start + batch]
                done = store.load(start, len(chunk)) if store is not None else None
                if done is None:
                    in_flight[self._fly.remote(recipe, chunk)] = start
                    continue
                finished[start] = done
                if progress is not None:
                    progress(len(chunk))
            while in_flight:
                [ref], _ = self._ray.wait(list(in_flight), num_returns=1)
                start = in_flight.pop(ref)
                done = self._ray.get(ref)
                if store is not None:
                    store.save(start, *done)
                finished[start] = done
                if progress is not None:
                    progress(len(done[0]))
        finally:
            for ref in in_flight:
                self._ray.cancel(ref, force=True)
        outcomes: list[EpisodeOutcome] = []
        stats, hits = ShieldStats(), NcfoHits()
        for start in sorted(finished):
            outcomes.extend(finished[start][0])
            stats.add(finished[start][1])
            hits.add(finished[start][2])
        return outcomes, stats, hits

    def evaluate_setting(
        self,
        build_controllers: Callable[[], Callable[[], Callable]],
        path: str,
        uavs: int,
        episodes: int,
        seed: int,
        batch: int = 50,
        progress: Callable[[int], None] | None = None,
        make_shield: Callable[[], object] | None = None,
        store: BatchStore | None = None,
        **env_kwargs,
    ) -> dict:
        """:func:`.evaluation.evaluate_setting` on the pool: the same record, the controller factory and
        the shield built in each task (see :class:`BatchRecipe`)."""
        recipe = BatchRecipe(
            build_controllers, make_shield, dict(env_kwargs, patterns=(path,), num_uavs=uavs)
        )
        outcomes, stats, hits = self.run_episodes(recipe, episodes, seed, batch, progress, store)
        return setting_record(outcomes, stats, hits, path, uavs, seed, make_shield is not None)


def add_distributed_args(parser: argparse.ArgumentParser) -> None:
    """``--workers N`` and ``--ray [ADDRESS]`` (mutually exclusive) on an evaluation command."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--workers",
        type=int_at_least(1),
        metavar="N",
        help="fly the batches on a local Ray pool of N worker processes (needs the scale extra)",
    )
    group.add_argument(
        "--ray",
        nargs="?",
        const="auto",
        metavar="ADDRESS",
        help="fly the batches on a running Ray cluster: ADDRESS, or without it the one this machine "
        "belongs to (RAY_ADDRESS or 'ray start'); every node needs corridor-safe installed and a "
        "controller file at the same path; needs the scale extra",
    )


def pool_from_args(args: argparse.Namespace) -> contextlib.AbstractContextManager[RayPool | None]:
    """A context manager yielding the pool ``--workers``/``--ray`` ask for, or None for a serial run.
    Raises ValueError when they are given without Ray installed."""
    if args.workers is None and args.ray is None:
        return contextlib.nullcontext(None)
    require_extra("--workers and --ray", "scale", "ray")
    return RayPool(workers=args.workers, address=args.ray)
