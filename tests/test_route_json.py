"""Routes load and save as JSON with a published schema (shipped as package data); every invalid document
is a RouteFormatError naming the field."""

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from corridor_safe import FlightObservation, Route, SafePolicy
from corridor_safe.core.frames import enu_to_ned
from corridor_safe.core.geometry import PATTERNS_EVALUATION, PATTERNS_TRAINING
from corridor_safe.core.route_json import (
    ANNOTATION_KEYWORDS,
    VALIDATION_KEYWORDS,
    RouteFormatError,
    load_route,
    route_from_dict,
    route_from_json,
    route_schema,
    route_to_dict,
    route_to_json,
    save_route,
    validate_route_document,
)

ROOT = Path(__file__).resolve().parents[1]


def assert_same_route(a: Route, b: Route):
    assert a.pattern == b.pattern
    for x, y in zip(a.corridors, b.corridors):
        np.testing.assert_allclose(x.frame.rotation, y.frame.rotation, rtol=0, atol=1e-14)
        np.testing.assert_allclose(x.frame.origin, y.frame.origin, rtol=0, atol=1e-12)
        np.testing.assert_allclose(x.end_center, y.end_center, rtol=0, atol=1e-12)
        assert x.centerline_length == pytest.approx(y.centerline_length, rel=1e-15)


@pytest.mark.parametrize("pattern", PATTERNS_EVALUATION + PATTERNS_TRAINING + ("c", "t"))
def test_save_and_load_round_trip(pattern, tmp_path):
    route = Route.generate(pattern, 0.7, np.random.default_rng(len(pattern)))
    path = save_route(route, tmp_path / "route.json")
    loaded = load_route(path)
    assert_same_route(route, loaded)
    assert json.loads(path.read_text())["corridors"][0]["kind"] == (
        "cylinder" if pattern[0] == "c" else "torus"
    )


def test_a_loaded_route_gives_the_policy_the_same_commands():
    route = Route.generate("cttcttc", 1.0, np.random.default_rng(5))
    loaded = route_from_json(route_to_json(route))
    policy = SafePolicy.scripted()
    for k, s in enumerate(route.starts + 0.4):
        point, tangent = route.point_at(s)
        a = policy.act(FlightObservation(point, tangent, route, k))
        b = policy.act(FlightObservation(point, tangent, loaded, k))
        assert a.status == b.status
        np.testing.assert_allclose(a.accel, b.accel, rtol=0, atol=1e-12)


def test_ned_documents_convert_to_the_global_enu_frame():
    route = Route.generate("cttcttc", 1.0, np.random.default_rng(6))
    enu, ned = route_to_dict(route), route_to_dict(route, frame="NED")
    assert ned["frame"] == "NED"
    for a, b in zip(enu["corridors"], ned["corridors"]):
        np.testing.assert_array_equal(enu_to_ned(a["anchor"]), b["anchor"])
        np.testing.assert_array_equal(enu_to_ned(a["orientation"]), b["orientation"])
    assert_same_route(route, route_from_dict(ned))
    with pytest.raises(ValueError, match="frame"):
        route_to_dict(route, frame="XYZ")


def document():
    return route_to_dict(Route.generate("cttcttc", 1.0, np.random.default_rng(7)))  # c t t c t t c


def changed(edit):
    doc = document()
    edit(doc)
    return doc


SCHEMA_CASES = [  # (edit, error): documents the schema refuses
    (lambda d: d["corridors"][2].update(radius=-1), r"^route\[2\]\.radius: must be > 0, got -1$"),
    (lambda d: d["corridors"][0].update(length=0.0), r"^route\[0\]\.length: must be > 0, got 0\.0$"),
    (lambda d: d["corridors"][1].update(angle=7.0), r"^route\[1\]\.angle: must be < 6\.28"),
    (lambda d: d["corridors"][1].pop("end_center"), r"^route\[1\]\.end_center: is required$"),
    (lambda d: d["corridors"][3].pop("kind"), r"^route\[3\]\.kind: is required$"),
    (
        lambda d: d["corridors"][3].update(kind="cone"),
        r'^route\[3\]\.kind: must be one of "cylinder", "torus"',
    ),
    (
        lambda d: d["corridors"][0].update(anchor=[1.0, 2.0]),
        r"^route\[0\]\.anchor: must have 3 items, got 2$",
    ),
    (
        lambda d: d["corridors"][0].update(anchor=[1, "2", 3]),
        r"^route\[0\]\.anchor\[1\]: must be a number",
    ),
    (
        lambda d: d["corridors"][0].update(length=True),
        r"^route\[0\]\.length: must be a number, got boolean$",
    ),
    (lambda d: d["corridors"][0].update(colour="red"), r"^route\[0\]\.colour: is not a field here"),
    (lambda d: d["corridors"].insert(1, 5), r"^route\[1\]: must be an object, got number$"),
    (lambda d: d.update(frame="enu"), r'^route\.frame: must be one of "ENU", "NED", got "enu"$'),
    (lambda d: d.update(version=2), r"^route\.version: must be 1, got 2$"),
    (lambda d: d.update(format="gpx"), r'^route\.format: must be "corridor_safe.route"'),
    (lambda d: d.pop("corridors"), r"^route\.corridors: is required$"),
    (lambda d: d.update(corridors=[]), r"^route\.corridors: must have at least 1 item, got 0$"),
    (lambda d: d.update(extra=1), r"^route\.extra: is not a field here"),
]
# (edit, error): geometry the schema cannot express, checked by the constructors and the route
GEOMETRY_CASES = [
    (
        lambda d: d["corridors"][1].update(end_center=d["corridors"][1]["anchor"]),
        r"^route\[1\]\.end_center: ",
    ),
    (
        lambda d: d["corridors"][4].update(radius=50.0),
        r"^route\[4\]\.radius: .*smaller than the ring radius",
    ),
    (lambda d: d["corridors"][0].update(orientation=[0, 0, 0]), r"^route\[0\]\.orientation: .*non-zero"),
    (lambda d: d["corridors"][3].update(anchor=[1e3, 0, 0]), r"^route\[3\]: does not continue"),
]


@pytest.mark.parametrize("edit, message", SCHEMA_CASES + GEOMETRY_CASES)
def test_errors_name_the_field(edit, message):
    with pytest.raises(RouteFormatError, match=message) as caught:
        route_from_dict(changed(edit))
    assert isinstance(caught.value, ValueError)
    assert str(caught.value) == f"{caught.value.field}: {caught.value.reason}"


@pytest.mark.parametrize(
    "text, message",
    [
        ("{", r"^route: is not valid JSON"),
        ('{"corridors": [NaN]}', r"^route: is not valid JSON \(NaN is not a JSON number\)"),
        ("[]", r"^route: must be an object, got array$"),
    ],
)
def test_text_that_is_not_a_route_document(text, message):
    with pytest.raises(RouteFormatError, match=message):
        route_from_json(text)


def test_infinite_numbers_are_refused():
    text = route_to_json(Route.generate("ct", 1.0, 0)).replace('"radius": 2.0', '"radius": 1e999', 1)
    with pytest.raises(RouteFormatError, match=r"^route\[0\]\.radius: must be a finite number, got inf$"):
        route_from_json(text)


# --------------------------------------------------------------------------- the schema and the validator
def schema_keywords(schema: dict) -> set:
    """Every keyword of a schema and of its subschemas (properties, $defs, items, oneOf)."""
    found = set(schema)
    subschemas = [*schema.get("properties", {}).values(), *schema.get("$defs", {}).values()]
    subschemas += [schema["items"]] if "items" in schema else []
    for sub in subschemas + schema.get("oneOf", []):
        found |= schema_keywords(sub)
    return found


def test_the_schema_ships_as_package_data_and_uses_only_evaluated_keywords():
    schema = route_schema()
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    package_data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "core/route_schema.json" in package_data["corridor_safe"]
    assert schema_keywords(schema) <= set(VALIDATION_KEYWORDS) | set(ANNOTATION_KEYWORDS)


def corridor_rules():
    """(kind, field, rule, value) for every rule the schema puts on a corridor field."""
    schema = route_schema()
    for kind in ("cylinder", "torus"):
        branch = schema["$defs"][kind]
        for name in branch["required"]:
            yield kind, name, "required", None
        for name, sub in branch["properties"].items():
            for rule in ("exclusiveMinimum", "exclusiveMaximum"):
                if rule in sub:
                    yield kind, name, rule, sub[rule]


@pytest.mark.parametrize("kind, name, rule, bound", list(corridor_rules()))
def test_the_validator_enforces_every_rule_of_the_schema(kind, name, rule, bound):
    doc = document()
    k = next(i for i, c in enumerate(doc["corridors"]) if c["kind"] == kind)
    if rule == "required":
        del doc["corridors"][k][name]
        expected = rf"^route\[{k}\]\.{name}: is required$"
    else:
        doc["corridors"][k][name] = bound  # the bound itself is outside an exclusive range
        sign = ">" if rule == "exclusiveMinimum" else "<"
        expected = rf"^route\[{k}\]\.{name}: must be {sign} {bound}"
    with pytest.raises(RouteFormatError, match=expected):
        validate_route_document(doc)


def test_the_schema_and_the_validator_agree_with_jsonschema():
    """Where the jsonschema package is installed (it is not a dependency): it and the validator accept the
    written documents and the geometry cases, and refuse every schema case."""
    jsonschema = pytest.importorskip("jsonschema")
    schema = route_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    valid = [document(), route_to_dict(Route.generate("t", 1.0, 1), frame="NED")]
    valid += [changed(edit) for edit, _ in GEOMETRY_CASES]
    for doc in valid:
        jsonschema.validate(doc, schema)
        validate_route_document(doc)
    for edit, _ in SCHEMA_CASES:
        doc = changed(edit)
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(doc, schema)
        with pytest.raises(RouteFormatError):
            validate_route_document(doc)
