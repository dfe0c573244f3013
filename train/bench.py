"""``corridor-safe bench train``: a config's training throughput, where an iteration's time goes, and how
near it runs to this CPU's arithmetic ceiling.

* **Throughput**: ``iterations`` fresh iterations of the config at its ``zeta_start`` (curriculum,
  behaviour cloning, warm start and TensorBoard off, in a temporary directory) through the trainer itself;
  agent-steps/s is transitions over iteration seconds, the first iteration (warm-up) left out when there
  are more.
* **Split**: the rollout (policy forward passes and the simulator) against the PPO update, from the
  trainer's own per-iteration records.
* **Arithmetic**: the floating-point operations of one rollout and one update of the same config, counted
  by ``torch.utils.flop_counter.FlopCounterMode`` (matrix products and attention, forward and backward),
  per agent-step; the ceiling is the best of five 1024 x 1024 x 1024 fp32 matrix products with the config's
  ``num_threads``.  The fraction is achieved FLOP/s over that ceiling.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from .config import TrainConfig
from .models import make_model, parameter_count
from .ppo import collect_rollout, iteration_seed, make_env, make_optimizer, ppo_update
from .trainer import run_training

__all__ = ["bench_train", "gemm_flops_per_s"]


def gemm_flops_per_s(threads: int, size: int = 1024, repeats: int = 5) -> float:
    """FLOP/s of the best of ``repeats`` fp32 ``size``-cubed matrix products on ``threads`` torch threads."""
    torch.set_num_threads(threads)
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b  # warm-up
    best = min(_seconds(lambda: a @ b) for _ in range(repeats))
    return 2.0 * size**3 / best


def _seconds(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _flops_per_agent_step(config: TrainConfig) -> tuple[dict[str, float], int]:
    """Counted FLOPs per stored transition of one rollout and of one PPO update (all its epochs), and the
    model's parameter count."""
    torch.manual_seed(config.seed)
    model = make_model(config.model, config)
    env = make_env(config, config.zeta_start)
    with FlopCounterMode(display=False) as counter:
        rollout = collect_rollout(model, env, config, iteration_seed(config, 0))
    rollout_flops = counter.get_total_flops()
    optimizer = make_optimizer(model, config)
    with FlopCounterMode(display=False) as counter:
        ppo_update(model, optimizer, rollout, config, np.random.default_rng(config.seed))
    n = len(rollout.actions)
    return {"rollout": rollout_flops / n, "update": counter.get_total_flops() / n}, parameter_count(model)


def bench_train(config: TrainConfig, iterations: int = 3) -> dict:
    """The measurements of the module docstring for ``config``, as one JSON-able record."""
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    config = dataclasses.replace(
        config,
        total_iterations=iterations,
        bc_steps=0,
        init_from="",
        tensorboard=False,
        checkpoint_every=iterations,
        max_seconds=0.0,
        curriculum=False,
    )
    with tempfile.TemporaryDirectory() as tmp:
        run_training(config, tmp)
        records = [json.loads(line) for line in (Path(tmp) / "progress.jsonl").read_text().splitlines()]
    first = records[0] if len(records) > 1 else {"seconds": 0.0, "agent_steps": 0}  # warm-up left out
    timed = records[1:] if len(records) > 1 else records
    total_s = records[-1]["seconds"] - first["seconds"]
    total_steps = records[-1]["agent_steps"] - first["agent_steps"]
    rollout_s = sum(r["rollout_seconds"] for r in timed)
    flops, parameters = _flops_per_agent_step(config)
    ceiling = gemm_flops_per_s(config.num_threads)
    rate = total_steps / total_s
    achieved = rate * (flops["rollout"] + flops["update"])
    return {
        "bench": "train",
        "model": config.model,
        "parameters": parameters,
        "num_threads": config.num_threads,
        "iterations": iterations,
        "timed_iterations": len(timed),
        "agent_steps": total_steps,
        "seconds": total_s,
        "agent_steps_per_s": rate,
        "rollout_share": rollout_s / total_s,
        "update_share": 1.0 - rollout_s / total_s,
        "mflop_per_agent_step": {k: v / 1e6 for k, v in flops.items()},
        "gemm_gflop_per_s": ceiling / 1e9,
        "achieved_gflop_per_s": achieved / 1e9,
        "ceiling_fraction": achieved / ceiling,
    }
