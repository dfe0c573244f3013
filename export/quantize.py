"""``corridor-safe quantize``: int8 versions of an exported actor with onnxruntime's quantization tools.

* ``dynamic`` (default): ``quant_pre_process`` (shape inference + graph clean-up), then
  ``quantize_dynamic`` with per-channel int8 weights.  Weight MatMuls become ``MatMulInteger`` (activations
  are quantized per call, so no calibration); LayerNorm, Softmax, the attention's activation x activation
  MatMuls and the Beta output (softplus, division) stay in float.  Weights use 7 of the 8 bits
  (``reduce_range``, on by default): on x86 CPUs without VNNI onnxruntime multiplies uint8 activations by
  int8 weights with ``VPMADDUBSW``, whose int16 pair sums saturate with full-range weights (lab/NOTES.md,
  Quantization).
* ``static``: QDQ format, calibrated (MinMax) on observations from the policy's own rollouts
  (:func:`calibration_observations`), with only MatMul/Gemm quantized - the attention's activation products
  included.

Kept in float in both: the token-embedding layers (:data:`FLOAT_SCOPES`), whose inputs are the raw
mixed-scale features.  The metadata of the source file is carried over, with ``precision`` set to
``int8-dynamic`` or ``int8-static``, the float layers listed in ``float_layers`` and ``reduce_range``
("true"/"false").
"""

from __future__ import annotations

import ast
import tempfile
from pathlib import Path

import numpy as np

from corridor_safe.core.controllers import LearnedController
from corridor_safe.core.env import CorridorEnv
from corridor_safe.core.observation import EncodedObservation, trim_objects
from corridor_safe.runtime.evaluation import episode_seeds
from corridor_safe.runtime.observation_sets import action_error
from corridor_safe.runtime.onnx_actor import INPUT_NAMES, OnnxActor

from .exporter import save_model, set_metadata

__all__ = [
    "METHODS",
    "check_quantize_arguments",
    "quantize_model",
    "count_ops",
    "calibration_observations",
    "action_error",
]

METHODS = ("dynamic", "static")
# Layers kept in float: the corridor- and object-token embeddings see the raw, mixed-scale encoder features
# of many tokens under one int8 activation scale.
FLOAT_SCOPES = ("model.corridor_embed", "model.object_embed")
CALIBRATION_SEED = 1_000_003  # calibration episodes are seeded apart from evaluation seeds (0, 1, ...)


def _load(path: str | Path):
    import onnx

    return onnx.load(str(path))


def count_ops(model) -> dict[str, int]:
    """Node count per op type of an ONNX file or loaded model (e.g. ``count_ops(p)["MatMulInteger"]``)."""
    proto = _load(model) if isinstance(model, (str, Path)) else model
    counts: dict[str, int] = {}
    for node in proto.graph.node:
        counts[node.op_type] = counts.get(node.op_type, 0) + 1
    return counts


def _linear_layers(proto, weights: set[str] | None = None) -> list:
    """MatMul/Gemm nodes with an operand in ``weights`` (default: any initializer): the linear layers."""
    if weights is None:
        weights = {t.name for t in proto.graph.initializer}
    return [
        n for n in proto.graph.node if n.op_type in ("MatMul", "Gemm") and any(i in weights for i in n.input)
    ]


def float_weight_linears(model) -> list[str]:
    """Names of the linear layers of an ONNX file or loaded model that still multiply by a float32 weight
    (not quantized)."""
    import onnx

    proto = _load(model) if isinstance(model, (str, Path)) else model
    float_weights = {t.name for t in proto.graph.initializer if t.data_type == onnx.TensorProto.FLOAT}
    return [n.name for n in _linear_layers(proto, float_weights)]


def _nodes_in_scopes(proto, scopes) -> list[str]:
    """Names of the linear layers that the torch exporter placed under any of ``scopes`` (its
    ``pkg.torch.onnx.name_scopes`` node metadata holds a Python list literal)."""
    names = []
    for node in _linear_layers(proto):
        meta = {p.key: p.value for p in node.metadata_props}
        try:
            node_scopes = ast.literal_eval(meta.get("pkg.torch.onnx.name_scopes", "[]"))
        except (ValueError, SyntaxError):
            node_scopes = []
        if any(sc in scopes for sc in node_scopes):
            names.append(node.name)
    return names


def calibration_observations(
    model: str | Path,
    episodes: int,
    uavs: int = 12,
    paths=("cttcttc", "cttcttcttc"),
    every: int = 5,
    seed: int = CALIBRATION_SEED,
) -> list[EncodedObservation]:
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
                batches.append(trim_objects(obs[env.flying]))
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
        arrays = (
            obs.self_state.astype(np.float32),
            obs.corridors.astype(np.float32),
            obs.corridor_valid,
            obs.objects.astype(np.float32),
            obs.object_valid,
        )
        return dict(zip(INPUT_NAMES, arrays))


def check_quantize_arguments(
    model: str | Path, out: str | Path, method: str, calibration_episodes: int
) -> None:
    """ValueError naming the ``corridor-safe quantize`` argument that cannot work (checked before any work;
    the model file itself is checked by ``OnnxActor``)."""
    if method not in METHODS:
        raise ValueError(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
    if method == "static" and calibration_episodes < 1:
        raise ValueError("--calibration-episodes must be >= 1 for static quantization")
    if Path(out).resolve() == Path(model).resolve():
        raise ValueError(f"--out {out} is the model being quantized; write the int8 file elsewhere")


def quantize_model(
    model: str | Path,
    out: str | Path,
    method: str = "dynamic",
    calibration_episodes: int = 20,
    float_scopes=FLOAT_SCOPES,
    reduce_range: bool = True,
) -> dict:
    """Write the int8 version of the fp32 ONNX actor ``model`` to ``out`` (atomically); returns a summary
    (method, sizes, linear layers in all and kept in float, MatMulInteger count, action error vs fp32)."""
    from onnxruntime.quantization import (
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_dynamic,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    check_quantize_arguments(model, out, method, calibration_episodes)
    model = Path(model)
    source = OnnxActor(model, warmup=1)  # checks the file first: clear errors for wrong input
    if source.precision != "fp32":
        raise ValueError(
            f"{model} is already quantized (precision {source.precision}); quantize the fp32 export"
        )
    fp32_proto = _load(model)
    keep_float = _nodes_in_scopes(fp32_proto, float_scopes)
    with tempfile.TemporaryDirectory() as tmp:
        pre = Path(tmp) / "pre.onnx"
        quant_pre_process(str(model), str(pre), skip_symbolic_shape=False)
        raw = Path(tmp) / "int8.onnx"
        if method == "dynamic":
            quantize_dynamic(
                str(pre),
                str(raw),
                per_channel=True,
                weight_type=QuantType.QInt8,
                op_types_to_quantize=["MatMul"],
                nodes_to_exclude=keep_float,
                reduce_range=reduce_range,
            )
        else:
            reader = _Reader(calibration_observations(model, calibration_episodes))
            quantize_static(
                str(pre),
                str(raw),
                reader,
                quant_format=QuantFormat.QDQ,
                per_channel=True,
                activation_type=QuantType.QInt8,
                weight_type=QuantType.QInt8,
                op_types_to_quantize=["MatMul", "Gemm"],
                calibrate_method=CalibrationMethod.MinMax,
                nodes_to_exclude=keep_float,
            )
        proto = _load(raw)
    ops = count_ops(proto)
    reduced = reduce_range and method == "dynamic"  # static QDQ keeps full-range weights
    metadata = dict(
        source.metadata,
        precision=f"int8-{method}",
        float_layers=",".join(float_scopes),
        quantized_from=source.metadata.get("weights_sha256", ""),
        reduce_range=str(reduced).lower(),
    )
    set_metadata(proto, metadata)
    save_model(proto, out)
    return {
        "method": method,
        "reduce_range": reduced,
        "model": str(model),
        "out": str(out),
        "fp32_bytes": model.stat().st_size,
        "int8_bytes": Path(out).stat().st_size,
        "weight_linears": len(_linear_layers(fp32_proto)),
        "float_linears": len(float_weight_linears(proto)),
        "float_layers": list(float_scopes),
        "MatMulInteger": ops.get("MatMulInteger", 0),
        "action_error_vs_fp32": action_error(model, out),
    }
