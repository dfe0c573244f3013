"""Parity of an exported ONNX actor with its torch model on encoded simulator observations.

Observations come from seeded scripted flights (1 and 36 UAVs, 4 static + 3 mobile NCFOs, both evaluation
paths) and are drawn in equal shares from four object-count classes: 0, 1, 2-8 ("typical") and >= 9
("many").  Each is run alone (batch 1) and inside mixed batches (padded to the batch's largest count).
"""

from __future__ import annotations

import numpy as np
import torch

from corridor_safe.controllers import ScriptedController
from corridor_safe.env import CorridorEnv
from corridor_safe.observation import EncodedObservation, trim_objects
from corridor_safe.onnx_actor import OnnxActor
from corridor_safe.train.models import PolicyNet, to_tensors

__all__ = ["simulator_observations", "parity_report"]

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
                        rows[c].append(EncodedObservation(obs.self_state[0, m], obs.corridors[0, m],
                                                          obs.corridor_valid[0, m], obs.objects[0, m, :n],
                                                          obs.object_valid[0, m, :n]))
            env.step(ctrl(env))
            step += 1
    chosen = [o for r in rows for o in r]
    order = rng.permutation(len(chosen))[:count]
    return _stack([chosen[i] for i in order])


def _stack(items: list[EncodedObservation]) -> EncodedObservation:
    k = max(o.objects.shape[0] for o in items)
    objects = np.zeros((len(items), k, items[0].objects.shape[-1]), np.float32)
    valid = np.zeros((len(items), k), bool)
    for i, o in enumerate(items):
        objects[i, :len(o.objects)] = o.objects
        valid[i, :len(o.objects)] = o.object_valid
    return EncodedObservation(np.stack([o.self_state for o in items]), np.stack([o.corridors for o in items]),
                              np.stack([o.corridor_valid for o in items]), objects, valid)


def _rows(obs: EncodedObservation, sel) -> EncodedObservation:
    return trim_objects(EncodedObservation(obs.self_state[sel], obs.corridors[sel], obs.corridor_valid[sel],
                                           obs.objects[sel], obs.object_valid[sel]))


def parity_report(model: PolicyNet, onnx_path, observations: int = 1200, batch: int = 64, seed: int = 0) -> dict:
    """Differences between torch and onnxruntime, each observation alone and in batches of ``batch``:
    ``max_abs_diff_mean``, the largest |difference| of the deterministic action (what is flown), and
    ``max_rel_diff_beta``, the largest |difference| / value of alpha and beta (which reach ~100, where one
    float32 rounding step is already ~1e-5 absolute)."""
    actor = OnnxActor(onnx_path, warmup=1)
    obs = simulator_observations(observations, seed)
    n = len(obs.self_state)
    worst_mean = worst_rel = 0.0

    def compare(ref_ab, ref_mean, got):
        nonlocal worst_mean, worst_rel
        worst_rel = max(worst_rel, float((np.abs(ref_ab - np.concatenate(got[:2], axis=1)) / ref_ab).max()))
        worst_mean = max(worst_mean, float(np.abs(ref_mean - got[2]).max()))

    with torch.no_grad():
        for start in range(0, n, batch):
            part = _rows(obs, slice(start, start + batch))
            alpha, beta, _ = model(*to_tensors(part))
            ref_ab, ref_mean = torch.cat([alpha, beta], 1).numpy(), (alpha / (alpha + beta)).numpy()
            compare(ref_ab, ref_mean, actor.outputs_batch(part))
            for i in range(len(part.self_state)):
                compare(ref_ab[i:i + 1], ref_mean[i:i + 1], actor.outputs_batch(_rows(part, slice(i, i + 1))))
    counts = obs.object_valid.sum(axis=1)
    return {"observations": n, "batch": batch, "max_objects": int(counts.max()),
            "class_counts": {f"{lo}-{hi}" if hi < 10_000 else f">={lo}": int(((counts >= lo) & (counts <= hi)).sum())
                             for lo, hi in CLASSES},
            "max_abs_diff_mean": worst_mean, "max_rel_diff_beta": worst_rel}
