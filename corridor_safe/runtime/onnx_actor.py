"""The onboard actor: an exported policy run by onnxruntime (numpy + onnxruntime only, never torch).

    actor = OnnxActor("actor.int8.onnx")              # checks the file, warms the session up
    policy = SafePolicy(actor, CBFShield())           # or SafePolicy.load("actor.int8.onnx")

The file must be one written by ``corridor-safe export`` / ``corridor-safe quantize``: the encoder's five
input tensors (:data:`INPUT_NAMES`, symbolic batch and object axes), the outputs :data:`OUTPUT_NAMES`, and
the metadata :data:`REQUIRED_METADATA` with this package's observation-spec version.  A file that is
missing, truncated, not ONNX, or mismatched raises :class:`~corridor_safe.core.errors.PolicyFileError` naming
the file and what is wrong.

Tamper evidence.  The file is read once; its bytes are checked, then handed to onnxruntime (no second read
that a swapped file could slip into):

* ``expected_sha256`` (what the shipped-asset manifest gives, or a caller's own record): the SHA-256 of the
  whole file must equal it;
* the metadata entry :data:`CONTENT_DIGEST_KEY` (written by ``corridor-safe export`` and ``quantize``) must
  equal :func:`content_sha256` of the file: the SHA-256 of every top-level protobuf record of the model
  (graph, every weight, opsets, the rest of the metadata) with that one entry left out.  Any flipped bit
  outside the entry changes the digest; a change inside it makes it disagree.  A file without the entry
  loads only with a matching ``expected_sha256``.  The shipped files predate the entry: a file of
  ``corridor_safe/assets`` is always verified against the manifest's SHA-256, wherever it is loaded.
  Their ``weights_sha256`` entry hashes the *torch* state dict (float32 bytes in name order); it cannot be
  recomputed from the ONNX file (fused attention nodes, int8 weights).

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
from .manifest import shipped_entry

__all__ = [
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "REQUIRED_METADATA",
    "CONTENT_DIGEST_KEY",
    "OnnxActor",
    "content_sha256",
    "file_sha256",
    "session_options",
]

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


CONTENT_DIGEST_KEY = "content_sha256"
_METADATA_FIELD = 14  # ModelProto.metadata_props (onnx.proto), entries StringStringEntryProto(key=1, value=2)


def _varint(data: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if i >= len(data) or shift > 63:
            raise ValueError(f"malformed varint at byte {i}")
        byte = data[i]
        i += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, i
        shift += 7


def _records(data: bytes):
    """Top-level protobuf records of ``data``: (field number, record start, payload start, end) byte offsets
    (payload start = end for fixed-size and varint records).  ValueError for a malformed message."""
    i = 0
    while i < len(data):
        start = i
        tag, i = _varint(data, i)
        field, wire = tag >> 3, tag & 7
        payload = i
        if wire == 0:
            _, i = _varint(data, i)
        elif wire == 1:
            i += 8
        elif wire == 2:
            length, payload = _varint(data, i)
            i = payload + length
        elif wire == 5:
            i += 4
        else:
            raise ValueError(f"unsupported wire type {wire} at byte {start}")
        if i > len(data) or field == 0:
            raise ValueError(f"truncated or malformed record at byte {start}")
        yield field, start, payload, i


def _entry_key_value(payload: bytes) -> tuple[bytes, bytes]:
    key = value = b""
    for field, _, start, end in _records(payload):
        if field == 1:
            key = payload[start:end]
        elif field == 2:
            value = payload[start:end]
    return key, value


def content_sha256(data: bytes) -> tuple[str | None, str]:
    """(recorded, computed) content digests of a serialised ONNX model: the :data:`CONTENT_DIGEST_KEY`
    metadata value (None when absent) and the SHA-256 of every top-level record but that entry, in file
    order.  ValueError when ``data`` is not a protobuf message or holds the entry twice."""
    h, recorded, key = hashlib.sha256(), None, CONTENT_DIGEST_KEY.encode()
    for field, start, payload, end in _records(data):
        if field == _METADATA_FIELD:
            entry_key, value = _entry_key_value(data[payload:end])
            if entry_key == key:
                if recorded is not None:
                    raise ValueError(f"two {CONTENT_DIGEST_KEY} metadata entries")
                recorded = value.decode("ascii", "replace")
                continue
        h.update(data[start:end])
    return recorded, h.hexdigest()


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def session_options(threads: int = 1):
    """onnxruntime session options for low-latency single-UAV inference (timed A/B in ``act()``: the CPU
    arena off, the memory pattern off, no intra-op spinning or ``ORT_ENABLE_EXTENDED`` were no faster;
    ``lab/results/ab_act_latency.json``)."""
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
    ``object_capacity``: the object tokens the model was trained with (None: every sensed object; an
    encoding pads to it).  ``object_limit``: the most object tokens the model is given (None: no limit);
    the manifest's ``object_capacity`` for a shipped file.  Inputs with more tokens keep the first
    ``object_limit`` (the encoder orders objects nearest first, padding last), so the cost of a call is
    bounded whatever the number of sensed objects, and inputs with fewer are not padded.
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
        shipped = shipped_entry(self.path)  # a shipped file: always its manifest's hash and object capacity
        if shipped is not None and expected_sha256 is None:
            expected_sha256 = shipped[0]
        data = self.path.read_bytes()
        self._check_digests(data, expected_sha256)
        try:
            self.session = ort.InferenceSession(
                data, sess_options=session_options(threads), providers=["CPUExecutionProvider"]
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
        self.object_limit = shipped[1] if shipped is not None else None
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

    def _check_digests(self, data: bytes, expected_sha256: str | None) -> None:
        """The file's SHA-256 against ``expected_sha256``, its content digest against its metadata (module
        docstring); PolicyFileError otherwise."""
        if expected_sha256 is not None:
            actual = hashlib.sha256(data).hexdigest()
            if actual != expected_sha256:
                raise PolicyFileError(
                    self.path,
                    f"SHA-256 {actual[:16]}... differs from the expected "
                    f"{expected_sha256[:16]}... (truncated, corrupted or replaced)",
                )
        try:
            recorded, computed = content_sha256(data)
        except ValueError as exc:
            raise PolicyFileError(
                self.path, f"is not a loadable ONNX model (not a protobuf message: {exc})"
            ) from None
        if recorded is None and expected_sha256 is None:
            raise PolicyFileError(
                self.path,
                f"carries no {CONTENT_DIGEST_KEY} metadata entry and no expected_sha256 was given: its "
                "weights cannot be verified (re-export it with 'corridor-safe export' / 'quantize')",
            )
        if recorded is not None and recorded != computed:
            raise PolicyFileError(
                self.path,
                f"content SHA-256 {computed[:16]}... differs from its {CONTENT_DIGEST_KEY} entry "
                f"{recorded[:16]}... (weights or graph corrupted or tampered with)",
            )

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
        objects, valid = obs.objects, obs.object_valid
        if self.object_limit is not None and objects.shape[-2] > self.object_limit:
            objects, valid = objects[..., : self.object_limit, :], valid[..., : self.object_limit]
        return {
            "self_state": np.ascontiguousarray(obs.self_state, np.float32),
            "corridors": np.ascontiguousarray(obs.corridors, np.float32),
            "corridor_valid": np.ascontiguousarray(obs.corridor_valid, bool),
            "objects": np.ascontiguousarray(objects, np.float32),
            "object_valid": np.ascontiguousarray(valid, bool),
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
