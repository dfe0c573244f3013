"""Parity of an exported ONNX actor with its torch model on encoded simulator observations
(:func:`corridor_safe.runtime.observation_sets.simulator_observations`), each run alone (batch 1) and
inside mixed batches (padded to the batch's largest object count)."""

from __future__ import annotations

import numpy as np
import torch

from corridor_safe.core.observation import trim_objects
from corridor_safe.runtime.observation_sets import CLASSES, simulator_observations
from corridor_safe.runtime.onnx_actor import OnnxActor
from corridor_safe.train.models import PolicyNet, to_tensors

__all__ = ["parity_report"]


def parity_report(
    model: PolicyNet, onnx_path, observations: int = 1200, batch: int = 64, seed: int = 0
) -> dict:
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
            part = trim_objects(obs[start : start + batch])
            alpha, beta, _ = model(*to_tensors(part))
            ref_ab, ref_mean = torch.cat([alpha, beta], 1).numpy(), model.deterministic(alpha, beta).numpy()
            compare(ref_ab, ref_mean, actor.outputs_batch(part))
            for i in range(len(part.self_state)):
                compare(
                    ref_ab[i : i + 1], ref_mean[i : i + 1], actor.outputs_batch(trim_objects(part[i : i + 1]))
                )
    counts = obs.object_valid.sum(axis=1)
    return {
        "observations": n,
        "batch": batch,
        "max_objects": int(counts.max()),
        "class_counts": {
            f"{lo}-{hi}" if hi < 10_000 else f">={lo}": int(((counts >= lo) & (counts <= hi)).sum())
            for lo, hi in CLASSES
        },
        "max_abs_diff_mean": worst_mean,
        "max_rel_diff_beta": worst_rel,
    }
