"""``corridor-safe export``: a trained actor to ONNX, with its provenance in the file's metadata.

The graph holds the actor only (no value head output, no sampling: ``torch.distributions.Beta`` does not
export).  Inputs are exactly the encoder's tensors
(:class:`corridor_safe.core.observation.EncodedObservation`), with a symbolic batch axis ``batch`` and a
symbolic object axis ``objects``:

    self_state (batch, 6) float32, corridors (batch, 4, 15) float32, corridor_valid (batch, 4) bool,
    objects (batch, objects, 10) float32, object_valid (batch, objects) bool

Outputs: ``alpha`` and ``beta`` (batch, 3) (> 1) and ``action_mean`` (batch, 3) = alpha / (alpha + beta),
the deterministic Beta-domain action in [0, 1]^3 (paper Eq. 12 turns it into the local acceleration).

Metadata (``metadata_props``; :data:`corridor_safe.runtime.onnx_actor.REQUIRED_METADATA`): observation-spec
version, model family, SHA-256 of the canonical config JSON, curriculum level reached, training iteration
and agent-steps, SHA-256 of the weights (the state dict's tensors in name order, float32 bytes), precision,
``lineage`` (JSON list: the exported checkpoint with its run, iteration and config hash, then each warm
start back along the chain; see :func:`load_trained`) and ``fused_attention``: how many attention blocks
run as one onnxruntime ``com.microsoft.MultiHeadAttention`` node.  The exporter writes each block as ~20
small reshaping nodes; onnxscript's onnxruntime fusions (``onnxscript.rewriter.ort_fusions``) fold them
into one, which onnxruntime's own optimiser does not, and the actor runs faster with identical outputs.
Last, ``content_sha256`` (written by :func:`save_model`, also for ``quantize``): the SHA-256 of every other
record of the file (graph, weights, the metadata above), which ``OnnxActor`` checks on load.
The file then needs onnxruntime (the contrib domain), as the flight runtime does anyway.
"""

from __future__ import annotations

import hashlib
import json
import logging
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from corridor_safe.core.io import atomic_path
from corridor_safe.core.observation import OBS_SPEC_VERSION, EncodedObservation
from corridor_safe.runtime.onnx_actor import CONTENT_DIGEST_KEY, INPUT_NAMES, OUTPUT_NAMES, content_sha256
from corridor_safe.train.config import TrainConfig
from corridor_safe.train.models import PolicyNet, make_model, to_tensors
from corridor_safe.train.ppo import Curriculum
from corridor_safe.train.trainer import CHECKPOINT, load_checkpoint

__all__ = [
    "TrainedActor",
    "ActorGraph",
    "load_trained",
    "run_directory",
    "weights_sha256",
    "config_sha256",
    "export_onnx",
    "torch_action_mean",
]

OPSET = 20


@dataclass
class TrainedActor:
    """A trained model read back from a run directory, with what the ONNX metadata records."""

    model: PolicyNet
    config: TrainConfig
    source: Path
    iteration: int
    agent_steps: int  # of the whole lineage: a warm-started run adds those of its init_from run
    zeta: float
    curriculum_finished: bool  # here or in the run it was warm-started from
    warm_start: str = ""  # "CHECKPOINT (iteration N)" of init_from, or ""
    lineage: tuple[dict, ...] = ()  # this checkpoint, then each warm start: run, checkpoint, iteration,
    # config_sha256 (paths as recorded, relative to the working directory of the command that wrote them)


def run_directory(checkpoint: Path) -> Path:
    """The run a checkpoint belongs to: the directory holding ``progress.jsonl`` among the checkpoint's
    folder (``RUN/checkpoint.pt``) and the one above it (``RUN/selected/``, ``RUN/snapshots/``); the
    checkpoint's folder when neither holds one."""
    checkpoint = Path(checkpoint)
    folders = (checkpoint.parent, checkpoint.parent.parent)
    return next((d for d in folders if (d / "progress.jsonl").is_file()), checkpoint.parent)


def load_trained(path: str | Path, _chain: tuple[Path, ...] = ()) -> TrainedActor:
    """Read a run directory or its ``checkpoint.pt`` (written by
    :func:`corridor_safe.train.trainer.run_training`; tensors loaded with ``weights_only=True``).  A run
    warm-started from another (``init_from``) adds that run's agent steps, and its link of the lineage,
    back along the chain."""
    p = Path(path)
    if p.is_dir():
        p = p / CHECKPOINT
    if not p.is_file():
        raise ValueError(
            f"{path}: no {CHECKPOINT} to export (give a training run directory or its {CHECKPOINT})"
        )
    if p.resolve() in _chain:
        raise ValueError(f"{p}: its warm-start chain ({' -> '.join(map(str, _chain))}) comes back to it")
    state = load_checkpoint(p)
    config = TrainConfig.from_dict(state["config"])
    curriculum = Curriculum(config)
    curriculum.load_state_dict(state["curriculum"])
    model = make_model(config.model, config)
    model.load_state_dict(state["model"])
    model.eval()
    agent_steps, finished, warm_start = int(state.get("agent_steps", -1)), curriculum.finished, ""
    link = {
        "run": str(run_directory(p)),
        "checkpoint": str(p),
        "iteration": int(state["iteration"]),
        "config_sha256": config_sha256(config),
    }
    lineage = (link,)
    if config.init_from:
        try:
            parent = load_trained(config.init_from, _chain + (p.resolve(),))
        except ValueError as exc:
            raise ValueError(
                f"{p} was warm-started from {config.init_from}, which cannot be read: {exc}"
            ) from None
        agent_steps += parent.agent_steps
        finished = finished or parent.curriculum_finished
        warm_start = f"{config.init_from} (iteration {parent.iteration})"
        lineage += parent.lineage
    return TrainedActor(
        model, config, p, int(state["iteration"]), agent_steps, curriculum.zeta, finished, warm_start, lineage
    )


def weights_sha256(model: nn.Module) -> str:
    """SHA-256 over the state dict: each tensor's name and float32 little-endian bytes, in name order."""
    h = hashlib.sha256()
    for name, tensor in sorted(model.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().to(torch.float32).contiguous().numpy().astype("<f4").tobytes())
    return h.hexdigest()


def config_sha256(config: TrainConfig) -> str:
    """SHA-256 of the config's fields that differ from TrainConfig's defaults, so that a field added to
    TrainConfig later (with a default that keeps the old behaviour) leaves the hash of a recipe unchanged."""
    default = TrainConfig().to_dict()
    changed = {k: v for k, v in config.to_dict().items() if v != default[k]}
    return hashlib.sha256(json.dumps(changed, sort_keys=True).encode()).hexdigest()


class ActorGraph(nn.Module):
    """The exported function: encoder tensors -> (alpha, beta, action_mean)."""

    def __init__(self, model: PolicyNet):
        super().__init__()
        self.model = model

    def forward(self, self_state, corridors, corridor_valid, objects, object_valid):
        alpha, beta, _ = self.model(self_state, corridors, corridor_valid, objects, object_valid)
        return alpha, beta, self.model.deterministic(alpha, beta)


def torch_action_mean(model: PolicyNet, obs: EncodedObservation) -> np.ndarray:
    """The torch model's deterministic action (B, 3) of a flat batch (the reference for parity checks)."""
    with torch.no_grad():
        alpha, beta, _ = model(*to_tensors(obs))
        return model.deterministic(alpha, beta).numpy()


def _example_inputs(batch: int = 3, objects: int = 4):
    g = torch.Generator().manual_seed(0)
    valid = torch.ones(batch, objects, dtype=torch.bool)
    valid[0, objects // 2 :] = False
    return (
        torch.randn(batch, 6, generator=g),
        torch.randn(batch, 4, 15, generator=g),
        torch.tensor([[False, True, True, True]] * batch),
        torch.randn(batch, objects, 10, generator=g),
        valid,
    )


def export_onnx(trained: TrainedActor, out: str | Path) -> dict:
    """Write the actor of ``trained`` to ``out`` (atomically) with the dynamo exporter, check it with
    ``onnx.checker``, and return the metadata written.  Example sizes are >= 2 on both symbolic axes (a
    size-1 example would be specialised away)."""
    import onnx

    batch, objects = torch.export.Dim("batch", min=1), torch.export.Dim("objects", min=0)
    dynamic = {
        "self_state": {0: batch},
        "corridors": {0: batch},
        "corridor_valid": {0: batch},
        "objects": {0: batch, 1: objects},
        "object_valid": {0: batch, 1: objects},
    }
    graph = ActorGraph(trained.model).eval()
    logging.getLogger("torch.onnx").setLevel(logging.ERROR)  # "torchvision is not installed" notices
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(
            graph,
            _example_inputs(),
            input_names=list(INPUT_NAMES),
            output_names=list(OUTPUT_NAMES),
            dynamic_shapes=dynamic,
            dynamo=True,
            opset_version=OPSET,
            verbose=False,
        )
    import onnx_ir
    from onnxscript.rewriter import ort_fusions

    fused, _ = ort_fusions.optimize_for_ort(program.model)
    proto = onnx_ir.to_proto(fused)
    attention_nodes = sum(1 for n in proto.graph.node if n.op_type == "MultiHeadAttention")
    metadata = {
        "obs_spec_version": str(OBS_SPEC_VERSION),
        "model_family": trained.config.model,
        "config_sha256": config_sha256(trained.config),
        "config": json.dumps(trained.config.to_dict(), sort_keys=True),
        "curriculum_zeta": f"{trained.zeta:g}",
        "curriculum_finished": str(trained.curriculum_finished).lower(),
        "training_iteration": str(trained.iteration),
        "training_agent_steps": str(trained.agent_steps),
        "warm_start": trained.warm_start,
        "lineage": json.dumps(list(trained.lineage)),
        "weights_sha256": weights_sha256(trained.model),
        "object_capacity": str(trained.config.object_capacity),
        "precision": "fp32",
        "fused_attention": str(attention_nodes),
        "producer": "corridor_safe.export",
    }
    set_metadata(proto, metadata)
    onnx.checker.check_model(proto, full_check=True)
    save_model(proto, out)
    return metadata


def set_metadata(proto, metadata: dict) -> None:
    """Replace the model's ``metadata_props`` with ``metadata`` (string keys and values)."""
    del proto.metadata_props[:]
    for key, value in metadata.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, str(value)


def save_model(proto, out: str | Path) -> None:
    """Serialise ``proto`` to ``out`` atomically, as one self-contained file, with a fresh
    :data:`~corridor_safe.runtime.onnx_actor.CONTENT_DIGEST_KEY` metadata entry (the SHA-256 of everything
    else in the file, :func:`~corridor_safe.runtime.onnx_actor.content_sha256`; ``OnnxActor`` refuses a file
    that disagrees with it).  A digest entry ``proto`` already holds (a quantized copy's source) is
    replaced."""
    kept = [(e.key, e.value) for e in proto.metadata_props if e.key != CONTENT_DIGEST_KEY]
    set_metadata(proto, dict(kept))
    _, digest = content_sha256(proto.SerializeToString())
    set_metadata(proto, dict(kept + [(CONTENT_DIGEST_KEY, digest)]))
    data = proto.SerializeToString()
    if content_sha256(data) != (digest, digest):  # the entry must be the only thing added
        raise RuntimeError("the serialised model's content digest does not reproduce")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        Path(tmp).write_bytes(data)
