"""Encoded simulator observations for checks of a policy file (export parity, quantization error,
``corridor-safe verify``), and the action error between two ONNX actors on them; no torch needed.

Observations come from seeded scripted flights (1 and 36 UAVs, 4 static + 3 mobile NCFOs, both evaluation
paths) and are drawn in equal shares from four object-count classes: 0, 1, 2-8 ("typical") and >= 9
("many").
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from corridor_safe.core.controllers import ScriptedController
from corridor_safe.core.env import CorridorEnv
from corridor_safe.core.observation import EncodedObservation, concat_observations, trim_objects

from .onnx_actor import OnnxActor

__all__ = ["CLASSES", "simulator_observations", "action_error"]

CLASSES = ((0, 0), (1, 1), (2, 8), (9, 10_000))


def simulator_observations(count: int, seed: int = 0) -> EncodedObservation:
    """``count`` single-UAV observations (flat, padded to the largest object count), equal shares of the
    object-count classes 0, 1, 2-8, >= 9 (as far as the flights provide them), in a seeded order."""
    rng = np.random.default_rng(seed)
    rows: list[list[EncodedObservation]] = [[] for _ in CLASSES]
    per_class = -(-count // len(CLASSES))
    episode = 0
    while min(len(r) for r in rows) < per_class and episode < 80:
        uavs = (1, 36)[episode % 2]
        env = CorridorEnv(num_envs=1, num_uavs=uavs, patterns=(("cttcttc", "cttcttcttc")[episode // 2 % 2],))
        env.reset(seed=seed * 1000 + episode)
        episode += 1
        ctrl = ScriptedController()
        step = 0
        while env.flying.any():
            if step % 3 == 0:
                obs = env.observe()
                for m in np.flatnonzero(env.flying[0]):
                    n = int(obs.object_valid[0, m].sum())
                    c = next(i for i, (lo, hi) in enumerate(CLASSES) if lo <= n <= hi)
                    if len(rows[c]) < per_class:
                        rows[c].append(trim_objects(obs[0, m]))  # sensed objects come first
            env.step(ctrl(env))
            step += 1
    chosen = [o for r in rows for o in r]
    order = rng.permutation(len(chosen))[:count]
    return concat_observations([chosen[i][None] for i in order])


def action_error(
    reference: str | Path, candidate: str | Path, observations: int = 1000, seed: int = 2
) -> dict:
    """|difference| of the deterministic action (Beta domain, [0, 1]) between two ONNX actors on simulator
    observations, one call per observation (batch 1, as on board): p50 / p99 / max over observations of
    the largest component difference."""
    obs = simulator_observations(observations, seed)
    a, b = OnnxActor(reference, warmup=1), OnnxActor(candidate, warmup=1)
    singles = [trim_objects(obs[i : i + 1]) for i in range(len(obs.self_state))]
    diffs = np.array([np.abs(a.action_mean_batch(x) - b.action_mean_batch(x)).max() for x in singles])
    return {
        "observations": len(diffs),
        "p50": float(np.percentile(diffs, 50)),
        "p99": float(np.percentile(diffs, 99)),
        "max": float(diffs.max()),
    }
