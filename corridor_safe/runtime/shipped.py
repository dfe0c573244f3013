"""The shipped policy: ``corridor_safe/assets/policy.json`` (the manifest,
:mod:`corridor_safe.runtime.manifest`) names the shipped ONNX files (int8 and fp32), their SHA-256 and the
number of nearest sensed objects the model is given.

:func:`load_shipped_actor` checks the file's hash against the manifest, then (in
:class:`~corridor_safe.runtime.onnx_actor.OnnxActor`) the observation-spec version and the model's inputs,
and raises :class:`~corridor_safe.core.errors.PolicyFileError` naming the file and what is wrong.
"""

from __future__ import annotations

from corridor_safe.core.errors import PolicyFileError

from .manifest import ASSETS_DIR, MANIFEST, shipped_models
from .onnx_actor import OnnxActor

__all__ = ["ASSETS_DIR", "MANIFEST", "shipped_models", "load_shipped_actor"]


def load_shipped_actor(precision: str = "int8") -> OnnxActor:
    """The shipped actor of ``precision`` ("int8" or "fp32"), its file checked against the manifest and
    given the manifest's object capacity."""
    models = shipped_models()
    if precision not in models:
        raise PolicyFileError(
            ASSETS_DIR / MANIFEST, f"has no entry for precision {precision!r} (shipped: {', '.join(models)})"
        )
    file, digest = models[precision]
    return OnnxActor(file, expected_sha256=digest)
