"""Encoded simulator observations for export checks (parity, quantization error); no torch needed.

Observations come from seeded scripted flights (1 and 36 UAVs, 4 static + 3 mobile NCFOs, both evaluation
paths) and are drawn in equal shares from four object-count classes: 0, 1, 2-8 ("typical") and >= 9
("many").
"""

from __future__ import annotations

import numpy as np

from corridor_safe.core.controllers import ScriptedController
from corridor_safe.core.env import CorridorEnv
from corridor_safe.core.observation import EncodedObservation, concat_observations, trim_objects

__all__ = ["CLASSES", "simulator_observations"]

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
