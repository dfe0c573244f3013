"""The shipped policy: ``corridor_safe/assets/policy.json`` (the manifest) names the shipped ONNX files
(int8 and fp32) and their SHA-256.

:func:`load_shipped_actor` checks the file's hash against the manifest, then (in
:class:`~corridor_safe.runtime.onnx_actor.OnnxActor`) the observation-spec version and the model's inputs,
and raises :class:`~corridor_safe.core.errors.PolicyFileError` naming the file and what is wrong.
"""

from __future__ import annotations

import json
from pathlib import Path

from corridor_safe.core.errors import PolicyFileError

from .onnx_actor import OnnxActor

__all__ = ["ASSETS_DIR", "MANIFEST", "shipped_models", "load_shipped_actor"]

ASSETS_DIR = Path(__file__).resolve().parent.parent / "assets"
MANIFEST = "policy.json"


def shipped_models() -> dict[str, tuple[Path, str]]:
    """The shipped model files from the manifest ``assets/policy.json``: precision label -> (file,
    SHA-256).  Raises :class:`~corridor_safe.core.errors.PolicyFileError` naming the manifest when it is
    missing or bad."""
    manifest = ASSETS_DIR / MANIFEST
    try:
        entries = json.loads(manifest.read_text())["models"]
        return {label: (ASSETS_DIR / e["file"], str(e["sha256"])) for label, e in entries.items()}
    except FileNotFoundError:
        raise PolicyFileError(manifest, "does not exist: this installation ships no policy") from None
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise PolicyFileError(manifest, f"is not a valid manifest ({exc!r})") from None


def load_shipped_actor(precision: str = "int8") -> OnnxActor:
    """The shipped actor of ``precision`` ("int8" or "fp32"), its file checked against the manifest."""
    models = shipped_models()
    if precision not in models:
        raise PolicyFileError(
            ASSETS_DIR / MANIFEST, f"has no entry for precision {precision!r} (shipped: {', '.join(models)})"
        )
    file, digest = models[precision]
    return OnnxActor(file, expected_sha256=digest)
