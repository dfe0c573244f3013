"""``corridor-safe quantize``: int8 versions of an exported actor with onnxruntime's quantization tools.

* ``dynamic`` (default): ``quant_pre_process`` (shape inference + graph clean-up), then
  ``quantize_dynamic`` with per-channel int8 weights.  Weight MatMuls become ``MatMulInteger`` (activations
  are quantized per call, so no calibration); LayerNorm, Softmax, the attention's activation x activation
  MatMuls and the Beta output (softplus, division) stay in float.
* ``static``: QDQ format, calibrated (MinMax) on observations from the policy's own rollouts
  (:func:`calibration_observations`), with only MatMul/Gemm quantized (quantizing every op cost accuracy and
  time in the measurements of ``export-notes.md``).

The metadata of the source file is carried over, with ``precision`` set to ``int8-dynamic`` or
``int8-static`` and the op types kept in float listed in ``kept_float``.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from corridor_safe.controllers import LearnedController
from corridor_safe.env import CorridorEnv
from corridor_safe.evaluation import episode_seeds
from corridor_safe.observation import EncodedObservation, trim_objects
from corridor_safe.onnx_actor import INPUT_NAMES, OnnxActor

from .exporter import save_model, set_metadata

__all__ = ["METHODS", "quantize_model", "count_ops", "calibration_observations"]

METHODS = ("dynamic", "static")
CALIBRATION_SEED = 1_000_003  # calibration episodes are seeded apart from evaluation seeds (0, 1, ...)


def count_ops(path: str | Path) -> dict[str, int]:
    """Node count per op type of an ONNX file (e.g. ``count_ops(p)["MatMulInteger"]``)."""
    import onnx

    counts: dict[str, int] = {}
    for node in onnx.load(str(path)).graph.node:
        counts[node.op_type] = counts.get(node.op_type, 0) + 1
    return counts


def calibration_observations(model: str | Path, episodes: int, uavs: int = 12, paths=("cttcttc", "cttcttcttc"),
                             every: int = 5, seed: int = CALIBRATION_SEED) -> list[EncodedObservation]:
    """Flat batches of encoded observations seen while the fp32 policy ``model`` flies ``episodes``
    seeded episodes (4 static + 3 mobile NCFOs), one batch every ``every`` steps, objects trimmed."""
    actor = OnnxActor(model, warmup=1)
    controller = LearnedController(actor.action_mean_batch)
    batches: list[EncodedObservation] = []
    seeds = episode_seeds(seed, episodes)
    for i, s in enumerate(seeds):
        env = CorridorEnv(num_envs=1, num_uavs=uavs, patterns=(paths[i % len(paths)],))
        env.reset(episode_seeds=[s])
        step = 0
        while env.flying.any():
            if step % every == 0:
                obs = env.observe()
                f = env.flying
                batches.append(trim_objects(EncodedObservation(obs.self_state[f], obs.corridors[f],
                                                               obs.corridor_valid[f], obs.objects[f],
                                                               obs.object_valid[f])))
            env.step(controller(env))
            step += 1
    return batches


class _Reader:
    """onnxruntime CalibrationDataReader over recorded observation batches."""

    def __init__(self, batches: list[EncodedObservation]):
        self._it = iter(batches)

    def get_next(self):
        obs = next(self._it, None)
        if obs is None:
            return None
        arrays = (obs.self_state.astype(np.float32), obs.corridors.astype(np.float32), obs.corridor_valid,
                  obs.objects.astype(np.float32), obs.object_valid)
        return dict(zip(INPUT_NAMES, arrays))


def quantize_model(model: str | Path, out: str | Path, method: str = "dynamic",
                   calibration_episodes: int = 20) -> dict:
    """Write the int8 version of the fp32 ONNX actor ``model`` to ``out`` (atomically); returns a summary
    (method, sizes, MatMulInteger / QuantizeLinear counts, op types kept in float)."""
    import onnx
    from onnxruntime.quantization import (CalibrationMethod, QuantFormat, QuantType, quantize_dynamic,
                                          quantize_static)
    from onnxruntime.quantization.shape_inference import quant_pre_process

    if method not in METHODS:
        raise ValueError(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
    model = Path(model)
    source = OnnxActor(model, warmup=1)  # checks the file first: clear errors for wrong input
    if source.precision != "fp32":
        raise ValueError(f"{model} is already quantized (precision {source.precision}); quantize the fp32 export")
    with tempfile.TemporaryDirectory() as tmp:
        pre = Path(tmp) / "pre.onnx"
        quant_pre_process(str(model), str(pre), skip_symbolic_shape=False)
        raw = Path(tmp) / "int8.onnx"
        if method == "dynamic":
            quantize_dynamic(str(pre), str(raw), per_channel=True, weight_type=QuantType.QInt8,
                             op_types_to_quantize=["MatMul"])
        else:
            if calibration_episodes < 1:
                raise ValueError("--calibration-episodes must be >= 1 for static quantization")
            reader = _Reader(calibration_observations(model, calibration_episodes))
            quantize_static(str(pre), str(raw), reader, quant_format=QuantFormat.QDQ, per_channel=True,
                            activation_type=QuantType.QInt8, weight_type=QuantType.QInt8,
                            op_types_to_quantize=["MatMul", "Gemm"], calibrate_method=CalibrationMethod.MinMax)
        proto = onnx.load(str(raw))
    ops = {}
    for node in proto.graph.node:
        ops[node.op_type] = ops.get(node.op_type, 0) + 1
    float_ops = sorted(op for op in ops if op in ("LayerNormalization", "Softmax", "Softplus", "Div", "MatMul",
                                                  "Gemm", "Add", "Mul", "Relu", "Where"))
    metadata = dict(source.metadata, precision=f"int8-{method}", kept_float=",".join(float_ops),
                    quantized_from=source.metadata.get("weights_sha256", ""))
    set_metadata(proto, metadata)
    save_model(proto, out)
    return {"method": method, "model": str(model), "out": str(out), "fp32_bytes": model.stat().st_size,
            "int8_bytes": Path(out).stat().st_size, "MatMulInteger": ops.get("MatMulInteger", 0),
            "QuantizeLinear": ops.get("QuantizeLinear", 0) + ops.get("DynamicQuantizeLinear", 0),
            "float_MatMul": ops.get("MatMul", 0), "kept_float": float_ops}
