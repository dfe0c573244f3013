"""Routes as JSON documents with a published schema (``corridor_safe/core/route_schema.json``).

A document names its format and version, the frame of its vectors (``"ENU"``, the package's global frame,
or ``"NED"``; :mod:`corridor_safe.core.frames`) and the corridors in flight order::

    {
      "format": "corridor_safe.route",
      "version": 1,
      "frame": "ENU",
      "corridors": [
        {"kind": "cylinder", "anchor": [0, 0, 10], "orientation": [1, 0, 0], "length": 12, "radius": 2,
         "roll": [0, 1, 0]},
        {"kind": "torus", "anchor": [6, 8, 10], "orientation": [0, 0, 1], "radius": 2,
         "end_center": [14, 8, 10], "angle": 1.5707963267948966}
      ]
    }

:func:`route_to_json` writes every parameter the corridor constructors take, the cylinders' ``roll`` (the
standard local frame's +x) included, so a loaded route gives the policy the observations the saved one
gave.  Floats are written with Python's shortest round-trip repr.

Reading checks the document against the schema's rules (the keywords of ``route_schema.json``, evaluated
here: the ``jsonschema`` package is not a dependency), then builds the corridors with the
:class:`~corridor_safe.core.geometry.Cylinder` / :class:`~corridor_safe.core.geometry.Torus`
constructors and joins them into a :class:`~corridor_safe.core.geometry.Route`, which check the geometry
the schema cannot (a torus's end centre perpendicular to its axis, corridors that join).  Every error is a
:class:`RouteFormatError` naming the field the way flight errors do: ``route[2].radius: must be > 0, got
-1``, ``route.frame: must be one of "ENU", "NED", got "enu"``, ``route[3]: does not continue ...``.
"""

from __future__ import annotations

import json
import math
import re
from functools import cache
from importlib import resources
from pathlib import Path

import numpy as np

from .frames import enu_to_ned, ned_to_enu
from .geometry import Cylinder, Route, Torus

__all__ = [
    "ROUTE_FORMAT",
    "ROUTE_FORMAT_VERSION",
    "FRAMES",
    "RouteFormatError",
    "route_schema",
    "validate_route_document",
    "route_to_dict",
    "route_from_dict",
    "route_to_json",
    "route_from_json",
    "save_route",
    "load_route",
]

ROUTE_FORMAT = "corridor_safe.route"
ROUTE_FORMAT_VERSION = 1
FRAMES = ("ENU", "NED")
SCHEMA_FILE = "route_schema.json"
# The keywords the validator evaluates, in this order; the others in the schema are annotations.
VALIDATION_KEYWORDS = (
    "$ref",
    "type",
    "const",
    "enum",
    "minItems",
    "maxItems",
    "items",
    "exclusiveMinimum",
    "exclusiveMaximum",
    "required",
    "properties",
    "additionalProperties",
    "oneOf",
)
ANNOTATION_KEYWORDS = ("$schema", "$id", "$defs", "title", "description")
_PARAMETERS = ("anchor", "orientation", "length", "radius", "roll", "end_center", "angle")


class RouteFormatError(ValueError):
    """A route document is not valid.  Attributes ``field`` (``"route[2].radius"``, ``"route.frame"``,
    ``"route"``) and ``reason``; ``str(err)`` reads ``"<field>: <reason>"``."""

    def __init__(self, field: str, reason: str):
        self.field = str(field)
        self.reason = str(reason)
        super().__init__(f"{self.field}: {self.reason}")

    def __reduce__(self):
        return (type(self), (self.field, self.reason))


# --------------------------------------------------------------------------- the schema and its rules
@cache
def _schema_text() -> str:
    return resources.files(__package__).joinpath(SCHEMA_FILE).read_text(encoding="utf-8")


def route_schema() -> dict:
    """The published JSON Schema of route documents (draft 2020-12), parsed (a fresh dict per call)."""
    return json.loads(_schema_text())


@cache
def _schema() -> dict:
    return route_schema()


def _field(path: tuple) -> str:
    text = "route" + "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in path)
    return text.replace("route.corridors[", "route[", 1)


def _json_type(value) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int | float):
        return "number"
    if isinstance(value, str):
        return "string"
    return (
        "array" if isinstance(value, list) else "object" if isinstance(value, dict) else type(value).__name__
    )


def _is_type(value, name: str) -> bool:
    """JSON Schema's types of the schema (a "number" here must also be finite: JSON has no infinity)."""
    if name == "number":
        return _json_type(value) == "number" and math.isfinite(value)
    return _json_type(value) == name


def _resolve(ref: str) -> dict:
    if not ref.startswith("#/"):
        raise ValueError(f"route schema: only local references are supported, got {ref!r}")
    node = _schema()
    for part in ref[2:].split("/"):
        node = node[part]
    return node


def _errors(value, schema: dict, path: tuple):
    """The first rule of ``schema`` that ``value`` breaks, as (path, reason, keyword), or None."""
    for keyword in VALIDATION_KEYWORDS:
        if keyword not in schema:
            continue
        rule = schema[keyword]
        if keyword == "$ref":
            found = _errors(value, _resolve(rule), path)
            if found:
                return found
        elif keyword == "type" and not _is_type(value, rule):
            article = "an" if rule[0] in "aeio" else "a"
            if rule == "number" and _json_type(value) == "number":
                return path, f"must be a finite number, got {value!r}", keyword
            return path, f"must be {article} {rule}, got {_json_type(value)}", keyword
        elif keyword == "const" and not _same(value, rule):
            return path, f"must be {json.dumps(rule)}, got {_shown(value)}", keyword
        elif keyword == "enum" and not any(_same(value, option) for option in rule):
            options = ", ".join(json.dumps(option) for option in rule)
            return path, f"must be one of {options}, got {_shown(value)}", keyword
        elif keyword in ("minItems", "maxItems") and isinstance(value, list):
            if (keyword == "minItems" and len(value) < rule) or (keyword == "maxItems" and len(value) > rule):
                exact = schema.get("minItems") == schema.get("maxItems")
                bound = "" if exact else ("at least " if keyword == "minItems" else "at most ")
                return (
                    path,
                    f"must have {bound}{rule} item{'' if rule == 1 else 's'}, got {len(value)}",
                    keyword,
                )
        elif keyword == "items" and isinstance(value, list):
            for i, item in enumerate(value):
                found = _errors(item, rule, path + (i,))
                if found:
                    return found
        elif keyword == "exclusiveMinimum" and _is_type(value, "number") and not value > rule:
            return path, f"must be > {rule}, got {value!r}", keyword
        elif keyword == "exclusiveMaximum" and _is_type(value, "number") and not value < rule:
            return path, f"must be < {rule}, got {value!r}", keyword
        elif keyword == "required" and isinstance(value, dict):
            for name in rule:
                if name not in value:
                    return path + (name,), "is required", keyword
        elif keyword == "properties" and isinstance(value, dict):
            for name, sub in rule.items():
                if name in value:
                    found = _errors(value[name], sub, path + (name,))
                    if found:
                        return found
        elif keyword == "additionalProperties" and rule is False and isinstance(value, dict):
            allowed = schema.get("properties", {})
            for name in value:
                if name not in allowed:
                    return path + (name,), f"is not a field here (fields: {', '.join(allowed)})", keyword
        elif keyword == "oneOf":
            branches = [_resolve(b["$ref"]) if "$ref" in b else b for b in rule]
            found = [_errors(value, branch, path) for branch in branches]
            if sum(f is None for f in found) != 1:
                # A union told apart by constant fields (a corridor's kind): report the branch whose
                # constants the value has; else the first branch's error.
                fitting = [f for f, b in zip(found, branches) if f is not None and _has_constants(value, b)]
                return (
                    fitting
                    or [f for f in found if f is not None]
                    or [(path, "matches several forms", keyword)]
                )[0]
    return None


def _has_constants(value, schema: dict) -> bool:
    """``value`` (an object) has every constant field that ``schema``'s properties fix."""
    fixed = {name: sub["const"] for name, sub in schema.get("properties", {}).items() if "const" in sub}
    return isinstance(value, dict) and all(
        name in value and _same(value[name], c) for name, c in fixed.items()
    )


def _same(value, expected) -> bool:
    return _json_type(value) == _json_type(expected) and value == expected


def _shown(value) -> str:
    try:
        return json.dumps(value)
    except (TypeError, ValueError):
        return repr(value)


def validate_route_document(document) -> None:
    """Check a parsed document against the schema's rules; raises :class:`RouteFormatError` on the first
    rule broken (the geometry is checked when the route is built: :func:`route_from_dict`)."""
    found = _errors(document, _schema(), ())
    if found:
        path, reason, _ = found
        raise RouteFormatError(_field(path), reason)


# --------------------------------------------------------------------------- reading and writing
def _floats(vector) -> list[float]:
    return [float(x) for x in vector]


def route_to_dict(route: Route, frame: str = "ENU") -> dict:
    """The document of ``route`` (a :class:`Route` in the global ENU frame) with its vectors in ``frame``."""
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
    convert = enu_to_ned if frame == "NED" else np.asarray
    corridors = []
    for c in route.corridors:
        if isinstance(c, Cylinder):
            entry = dict(kind="cylinder", anchor=c.anchor, orientation=c.orientation)
            entry.update(length=float(c.length), radius=float(c.radius), roll=c.frame.rotation[:, 0])
        else:
            entry = dict(kind="torus", anchor=c.anchor, orientation=c.orientation, radius=float(c.radius))
            entry.update(end_center=c.end_center, angle=float(c.angle))
        corridors.append(
            {k: _floats(convert(v)) if isinstance(v, np.ndarray) else v for k, v in entry.items()}
        )
    return dict(format=ROUTE_FORMAT, version=ROUTE_FORMAT_VERSION, frame=frame, corridors=corridors)


def route_from_dict(document) -> Route:
    """The :class:`Route` (global ENU frame) of a parsed document; raises :class:`RouteFormatError`."""
    validate_route_document(document)
    convert = ned_to_enu if document["frame"] == "NED" else np.asarray
    corridors = []
    for k, entry in enumerate(document["corridors"]):
        vectors = {
            name: convert(np.array(entry[name], float)) for name in entry if isinstance(entry[name], list)
        }
        try:
            if entry["kind"] == "cylinder":
                corridor = Cylinder(
                    vectors["anchor"],
                    vectors["orientation"],
                    entry["length"],
                    entry["radius"],
                    vectors.get("roll"),
                )
            else:
                corridor = Torus(
                    vectors["anchor"],
                    vectors["orientation"],
                    entry["radius"],
                    vectors["end_center"],
                    entry["angle"],
                )
        except ValueError as exc:
            words = re.findall(r"[A-Za-z_]+", str(exc))
            param = next((w for w in words if w in _PARAMETERS), None)
            raise RouteFormatError(f"route[{k}].{param}" if param else f"route[{k}]", str(exc)) from None
        corridors.append(corridor)
    try:
        return Route(corridors)
    except ValueError as exc:
        m = re.search(r"corridors (\d+) and (\d+)", str(exc))
        field = f"route[{m.group(2)}]" if m else "route"
        raise RouteFormatError(field, f"does not continue the corridor before it ({exc})") from None


def route_to_json(route: Route, frame: str = "ENU") -> str:
    """The JSON text of ``route``: one corridor per line, floats in shortest round-trip form."""
    document = route_to_dict(route, frame)
    lines = ",\n".join(f"    {json.dumps(c, allow_nan=False)}" for c in document.pop("corridors"))
    head = "".join(f"  {json.dumps(k)}: {json.dumps(v)},\n" for k, v in document.items())
    return f'{{\n{head}  "corridors": [\n{lines}\n  ]\n}}\n'


def _no_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")


def route_from_json(text: str) -> Route:
    """The :class:`Route` of a JSON text; raises :class:`RouteFormatError` (also for text that is not
    JSON, or holds NaN or Infinity)."""
    try:
        document = json.loads(text, parse_constant=_no_constant)
    except ValueError as exc:
        raise RouteFormatError("route", f"is not valid JSON ({exc})") from None
    return route_from_dict(document)


def save_route(route: Route, path, frame: str = "ENU") -> Path:
    """Write ``route`` as JSON to ``path`` (UTF-8); returns the path."""
    path = Path(path)
    path.write_text(route_to_json(route, frame), encoding="utf-8")
    return path


def load_route(path) -> Route:
    """Read a route JSON file (raises OSError when unreadable, :class:`RouteFormatError` when invalid)."""
    return route_from_json(Path(path).read_text(encoding="utf-8"))
