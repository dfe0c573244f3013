"""The onboard actor: an exported policy run by onnxruntime (numpy + onnxruntime only, never torch).

    actor = OnnxActor("actor.int8.onnx")              # checks the file, warms the session up
    policy = SafePolicy(actor, CBFShield())           # or SafePolicy.load("actor.int8.onnx")

The file must be one written by ``corridor-safe export`` / ``corridor-safe quantize``: the encoder's five
input tensors (:data:`INPUT_NAMES`, symbolic batch and object axes), the outputs :data:`OUTPUT_NAMES`, and
the metadata :data:`REQUIRED_METADATA` with this package's observation-spec version.  A file that is
missing, truncated, not ONNX, or mismatched raises :class:`~corridor_safe.core.errors.PolicyFileError` naming
the file and what is wrong.  With ``expected_sha256`` (what the shipped-asset manifest gives) the file's
bytes are hashed and compared first.

Session settings for the flight computer (timed by ``corridor-safe bench act``): one intra-op and one
inter-op thread, sequential execution, all graph optimisations, warm-up calls at construction.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import onnxruntime as ort

from corridor_safe.core.errors import PolicyFileError
from corridor_safe.core.observation import (
    CORRIDOR_DIM,
    CORRIDOR_TOKENS,
    OBJECT_DIM,
    OBS_SPEC_VERSION,
    SELF_DIM,
    EncodedObservation,
)

from .actors import BetaActor, register_actor_loader

__all__ = ["INPUT_NAMES", "OUTPUT_NAMES", "REQUIRED_METADATA", "OnnxActor", "file_sha256", "session_options"]

INPUT_NAMES = ("self_state", "corridors", "corridor_valid", "objects", "object_valid")
OUTPUT_NAMES = ("alpha", "beta", "action_mean")
REQUIRED_METADATA = (
    "obs_spec_version",
    "model_family",
    "config_sha256",
    "curriculum_zeta",
    "weights_sha256",
    "precision",
)
_INPUT_TYPES = {
    "self_state": ("tensor(float)", 2, SELF_DIM),
    "corridors": ("tensor(float)", 3, CORRIDOR_DIM),
    "corridor_valid": ("tensor(bool)", 2, CORRIDOR_TOKENS),
    "objects": ("tensor(float)", 3, OBJECT_DIM),
    "object_valid": ("tensor(bool)", 2, None),
}
WARMUP_CALLS = 20


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def session_options(threads: int = 1):
    """onnxruntime session options for low-latency single-UAV inference."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.log_severity_level = 3  # warnings and below stay out of the flight log
    return options


class OnnxActor(BetaActor):
    """A :class:`~corridor_safe.runtime.actors.BetaActor` backed by an onnxruntime session.

    ``beta_action(encoded)``: the deterministic Beta-domain action (3,) of one UAV (the Beta mean, as
    trained policies are flown); ``action_mean_batch(encoded)``: (B, 3) for a flat batch (evaluation).
    ``metadata``: the file's provenance (spec version, family, hashes, curriculum level, precision).
    ``object_capacity``: the object tokens the model was trained with (None: every sensed object).
    """

    def __init__(
        self,
        path: str | Path,
        threads: int = 1,
        expected_sha256: str | None = None,
        warmup: int = WARMUP_CALLS,
    ):
        self.path = Path(path)
        if not self.path.is_file():
            raise PolicyFileError(self.path, "does not exist")
        if expected_sha256 is not None:
            actual = file_sha256(self.path)
            if actual != expected_sha256:
                raise PolicyFileError(
                    self.path,
                    f"SHA-256 {actual[:16]}... differs from the expected "
                    f"{expected_sha256[:16]}... (truncated, corrupted or replaced)",
                )
        try:
            self.session = ort.InferenceSession(
                str(self.path), sess_options=session_options(threads), providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises its own types for bad protobufs and graphs
            raise PolicyFileError(
                self.path,
                f"is not a loadable ONNX model ({type(exc).__name__}: {str(exc).splitlines()[0][:200]})",
            ) from None
        self.metadata = dict(self.session.get_modelmeta().custom_metadata_map)
        self._check_interface()
        capacity = int(self.metadata.get("object_capacity", "0") or 0)
        self.object_capacity = capacity or None
        self.family = self.metadata["model_family"]
        self.precision = self.metadata["precision"]
        for k in (0, 6):  # warm-up: allocations and kernel selection happen on the first calls
            dummy = EncodedObservation(
                np.zeros((1, SELF_DIM), np.float32),
                np.zeros((1, CORRIDOR_TOKENS, CORRIDOR_DIM), np.float32),
                np.ones((1, CORRIDOR_TOKENS), bool),
                np.zeros((1, k, OBJECT_DIM), np.float32),
                np.ones((1, k), bool),
            )
            for _ in range(max(warmup // 2, 1)):
                self.action_mean_batch(dummy)

    def _check_interface(self) -> None:
        missing = [k for k in REQUIRED_METADATA if k not in self.metadata]
        if missing:
            raise PolicyFileError(
                self.path,
                f"lacks the corridor_safe metadata {missing} (not written by 'corridor-safe export')",
            )
        version = self.metadata["obs_spec_version"]
        if version != str(OBS_SPEC_VERSION):
            raise PolicyFileError(
                self.path,
                f"was exported for observation spec version {version}, this "
                f"corridor_safe encodes version {OBS_SPEC_VERSION}",
            )
        inputs = {i.name: i for i in self.session.get_inputs()}
        if tuple(i.name for i in self.session.get_inputs()) != INPUT_NAMES:
            raise PolicyFileError(self.path, f"has inputs {list(inputs)}, expected {list(INPUT_NAMES)}")
        for name, (dtype, rank, width) in _INPUT_TYPES.items():
            shape = inputs[name].shape
            if inputs[name].type != dtype or len(shape) != rank or (width is not None and shape[-1] != width):
                raise PolicyFileError(
                    self.path,
                    f"input {name!r} is {inputs[name].type} {shape}, expected "
                    f"{dtype} of rank {rank}" + (f" ending in {width}" if width else ""),
                )
            if isinstance(shape[0], int) or (name.startswith("object") and isinstance(shape[1], int)):
                raise PolicyFileError(
                    self.path,
                    f"input {name!r} has fixed dims {shape}; the batch and object axes must be symbolic",
                )
        outputs = tuple(o.name for o in self.session.get_outputs())
        if outputs != OUTPUT_NAMES:
            raise PolicyFileError(self.path, f"has outputs {list(outputs)}, expected {list(OUTPUT_NAMES)}")

    def _feed(self, obs: EncodedObservation) -> dict:
        return {
            "self_state": np.ascontiguousarray(obs.self_state, np.float32),
            "corridors": np.ascontiguousarray(obs.corridors, np.float32),
            "corridor_valid": np.ascontiguousarray(obs.corridor_valid, bool),
            "objects": np.ascontiguousarray(obs.objects, np.float32),
            "object_valid": np.ascontiguousarray(obs.object_valid, bool),
        }

    def outputs_batch(self, obs: EncodedObservation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(alpha, beta, action_mean), each (B, 3), for a flat batch of encoded observations."""
        alpha, beta, mean = self.session.run(None, self._feed(obs))
        return alpha, beta, mean

    def action_mean_batch(self, obs: EncodedObservation) -> np.ndarray:
        """Deterministic Beta-domain actions (B, 3) in [0, 1] for a flat batch."""
        return self.session.run(["action_mean"], self._feed(obs))[0]

    def beta_action(self, encoded: EncodedObservation) -> np.ndarray:
        """(3,) deterministic action of one UAV's unbatched model input."""
        return self.action_mean_batch(encoded.reshape(1))[0]


register_actor_loader(".onnx", OnnxActor)
