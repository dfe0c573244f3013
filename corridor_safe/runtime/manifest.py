"""The shipped-asset manifest ``corridor_safe/assets/policy.json``: the shipped ONNX files (int8 and fp32)
with their SHA-256 and byte counts, and the settings the runtime applies to them (``object_capacity``:
the most sensed objects, nearest first, the shipped model is given; "0" = every sensed object).

Read by :class:`~corridor_safe.runtime.onnx_actor.OnnxActor` (a shipped file is verified against its
entry wherever it is loaded from this package) and :mod:`corridor_safe.runtime.shipped`.
"""

from __future__ import annotations

import json
from pathlib import Path

from corridor_safe.core.errors import PolicyFileError

__all__ = ["ASSETS_DIR", "MANIFEST", "shipped_models", "shipped_entry"]

ASSETS_DIR = Path(__file__).resolve().parent.parent / "assets"
MANIFEST = "policy.json"


def _read() -> dict:
    manifest = ASSETS_DIR / MANIFEST
    try:
        return json.loads(manifest.read_text())
    except FileNotFoundError:
        raise PolicyFileError(manifest, "does not exist: this installation ships no policy") from None
    except ValueError as exc:
        raise PolicyFileError(manifest, f"is not a valid manifest ({exc!r})") from None


def shipped_models() -> dict[str, tuple[Path, str]]:
    """The shipped model files: precision label -> (file, SHA-256).  Raises
    :class:`~corridor_safe.core.errors.PolicyFileError` naming the manifest when it is missing or bad."""
    try:
        entries = _read()["models"]
        return {label: (ASSETS_DIR / e["file"], str(e["sha256"])) for label, e in entries.items()}
    except (KeyError, TypeError, AttributeError) as exc:
        raise PolicyFileError(ASSETS_DIR / MANIFEST, f"is not a valid manifest ({exc!r})") from None


def shipped_entry(path: str | Path) -> tuple[str, int | None] | None:
    """(SHA-256, object capacity or None = every sensed object) the manifest gives the file at ``path``;
    None when ``path`` is not one of the shipped files."""
    where = Path(path).resolve()
    if where.parent != ASSETS_DIR:
        return None
    digests = {file.resolve(): digest for file, digest in shipped_models().values()}
    if where not in digests:
        return None
    try:
        capacity = int(_read()["metadata"]["object_capacity"])
    except (KeyError, TypeError, ValueError) as exc:
        raise PolicyFileError(
            ASSETS_DIR / MANIFEST, f"has no valid metadata.object_capacity ({exc!r})"
        ) from None
    if capacity < 0:
        raise PolicyFileError(ASSETS_DIR / MANIFEST, f"has a negative metadata.object_capacity ({capacity})")
    return digests[where], capacity or None
