"""Property-based fuzz test of ``SafePolicy.act()``: every field of a FlightObservation drawn valid (in any of
its accepted forms: lists, tuples, float32/int dtypes, read-only and non-contiguous arrays, empty and
51-corridor routes, extreme but plausible values) or invalid (NaN, infinity, beyond the plausibility
limits, wrong shapes, booleans, complex numbers, objects, strings, out-of-range indices, corrupted
corridors), several fields at once, for the scripted actor and the shipped int8 model in both modes.

Specification: strict mode returns a command or raises ObservationError naming a field that was made
invalid, nothing else; fail_safe mode never raises and answers an invalid observation with
``fault:<that field>`` and the documented braking command; every command is finite and inside the a_max
ball (the braking ball h_a for a fault)."""

import copy

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from corridor_safe import FlightObservation, ObservationError, SafePolicy
from corridor_safe.core.geometry import Cylinder, Route
from corridor_safe.core.kinematics import fail_safe_braking
from corridor_safe.shields import STATUSES, ShieldConfig

A_MAX = ShieldConfig().scenario.a_max
H_A = ShieldConfig().accel_offset
EXAMPLES = 1500
ROUTES = [
    Route.generate(p, z, np.random.default_rng(i))
    for i, (p, z) in enumerate([("c", 1.0), ("t", 1.0), ("ctc", 0.5), ("cttc", 0.3), ("c" + "tc" * 25, 0.5)])
] + [Route.generate("tct", 1.0, np.random.default_rng(9), start=[8.9e5, -8.9e5, 0.0])]  # far out
FIELDS = (
    "position",
    "velocity",
    "route",
    "corridor_index",
    "objects_position",
    "objects_velocity",
    "objects_cooperative",
    "objects_committed_accel",
)


@pytest.fixture(scope="module")
def policies():
    """(strict, fail_safe) pairs, one per actor, shared by every example."""
    return {
        "scripted": (SafePolicy.scripted(), SafePolicy.scripted(mode="fail_safe")),
        "int8": (SafePolicy.default(), SafePolicy.default(mode="fail_safe")),
    }


def within_ball(a, limit):
    a = np.asarray(a)
    return (
        a.shape == (3,)
        and a.dtype == float
        and np.all(np.isfinite(a))
        and np.linalg.norm(a) <= limit * (1 + 1e-9)
    )


# --------------------------------------------------------------------------- valid forms
def valid_form(draw, arr: np.ndarray):
    """``arr`` (float) in one of the forms the contract accepts, same values up to float32 rounding."""
    forms = ["array", "list", "tuple", "float32", "readonly", "strided", "fortran"]
    form = draw(st.sampled_from(forms + (["int"] if np.isfinite(arr).all() else [])))
    if form == "list":
        return arr.tolist()
    if form == "tuple":
        return tuple(map(tuple, arr)) if arr.ndim == 2 else tuple(arr.tolist())
    if form == "float32":
        return arr.astype(np.float32)
    if form == "readonly":
        out = arr.copy()
        out.setflags(write=False)
        return out
    if form == "strided":  # a non-contiguous view
        wide = np.zeros(arr.shape + (2,))
        wide[..., 1] = arr
        return wide[..., 1]
    if form == "fortran":
        return np.asfortranarray(arr)
    if form == "int":
        return np.rint(arr).astype(np.int64)
    return arr


def valid_flags(draw, flags: np.ndarray):
    form = draw(st.sampled_from(["array", "list", "int", "readonly", "strided"]))
    if form == "list":
        return flags.tolist()
    if form == "int":
        return flags.astype(np.int8)
    if form == "readonly":
        out = flags.copy()
        out.setflags(write=False)
        return out
    if form == "strided":
        wide = np.zeros(2 * len(flags), bool)
        wide[1::2] = flags
        return wide[1::2]
    return flags


def valid_route(draw, route: Route):
    form = draw(st.sampled_from(["route", "list", "tuple", "regrown"]))
    if form == "list":
        return list(route.corridors)
    if form == "tuple":
        return tuple(route.corridors)
    if form == "regrown":  # a Route whose corridor list grew after construction
        grown = Route(route.corridors[:2])
        grown.corridors.extend(route.corridors[2:])
        return grown
    return route


def valid_index(draw, k: int):
    return draw(st.sampled_from([int, np.int64, np.int32, np.uint16]))(k)


# --------------------------------------------------------------------------- invalid values
NOT_REAL_3 = [
    np.array([True, False, False]),
    [True, False, False],
    [0.5, True, 0.0],
    np.zeros(3, complex),
    np.zeros(3, object),
    ["a", "b", "c"],
    np.array(["1", "2", "3"]),
    np.arange(3).astype("datetime64[s]"),
    None,
    {"x": 1.0},
    b"abc",
]
BAD_SHAPES_3 = [(2,), (4,), (3, 1), (1, 3), (), (0,), (3, 3)]


def bad_vector(draw, name: str, arr: np.ndarray):
    """An invalid (3,) value for ``name`` ("position" or "velocity"): (value, field the error must name)."""
    kind = draw(st.sampled_from(["nonfinite", "beyond", "shape", "ragged", "not_real"]))
    if kind == "nonfinite":
        out = arr.copy()
        out[draw(st.integers(0, 2))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
        return out, name
    if kind == "beyond":
        if name == "velocity" and draw(st.booleans()):
            return np.array([800.0, -800.0, 0.0]), name  # every component plausible, the speed not
        out = arr.copy()
        out[draw(st.integers(0, 2))] = draw(st.sampled_from([1.5e6, -2e6, 1e30, -1e308]))
        return out, name
    if kind == "shape":
        return np.ones(draw(st.sampled_from(BAD_SHAPES_3))), name
    if kind == "ragged":
        return [[1.0, 2.0], [3.0]], name
    return draw(st.sampled_from(NOT_REAL_3)), name


def bad_rows(draw, name: str, arr: np.ndarray, speed: bool):
    """An invalid (K, 3) value for an objects field: (value, field, changes the row count)."""
    k = len(arr)
    kinds = ["shape", "rows", "not_real"] + (["nonfinite", "beyond"] if k else [])
    kind = draw(st.sampled_from(kinds))
    if kind in ("nonfinite", "beyond"):
        out = arr.copy()
        i = draw(st.integers(0, k - 1))
        if kind == "nonfinite":
            out[i, draw(st.integers(0, 2))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
        elif speed and draw(st.booleans()):
            out[i] = [800.0, 800.0, 0.0]
        else:
            out[i, draw(st.integers(0, 2))] = draw(st.sampled_from([2e6, -1e30]))
        return out, f"{name}[{i}]", False
    if kind == "shape":
        shapes = [(k, 2), (k, 4), (k, 3, 1), ()] + ([(k,)] if k else [(0, 2), (2, 2)])
        return np.ones(draw(st.sampled_from(shapes))), name, False
    if kind == "rows":
        n = draw(st.sampled_from([k + 1, k + 4] + ([k - 1] if k else [])))
        return np.ones((n, 3)), name, True
    bad = draw(
        st.sampled_from(
            [
                np.zeros((k, 3), bool),
                np.zeros((k, 3), complex),
                np.zeros((k, 3), object),
                np.full((k, 3), "a"),
                [[1.0, 2.0, 3.0], [1.0, 2.0]],
                None,
            ]
        )
    )
    return bad, name, False


def bad_flags(draw, k: int):
    """An invalid objects_cooperative: (value, changes the row count)."""
    options = [(np.ones(k + 1, bool), True), (np.ones((k, 2), bool), False), (None, True)]
    if k:
        options += [
            (np.ones(k - 1, bool), True),
            (np.full(k, 0.5), False),
            (np.full(k, 2), False),
            (np.full(k, "x"), False),
            (np.zeros(k, complex), False),
        ]
    else:
        options += [(np.zeros((0, 2), bool), False)]
    return draw(st.sampled_from(options))


def bad_committed(draw, k: int):
    """An invalid objects_committed_accel: (value, field)."""
    name = "objects_committed_accel"
    options = ["shape", "not_real"] + (["wild"] if k else [])
    kind = draw(st.sampled_from(options))
    if kind == "wild":
        out = np.full((k, 3), np.nan)
        i = draw(st.integers(0, k - 1))
        out[i] = [draw(st.sampled_from([1e4, -np.inf, np.inf, 2e3])), 0.0, 0.0]
        return out, f"{name}[{i}]"
    if kind == "shape":
        shapes = [(k + 1, 3), (k, 2), (k, 3, 1)] + ([(k,)] if k else [(2,)])
        return np.zeros(draw(st.sampled_from(shapes))), name
    return draw(
        st.sampled_from([np.zeros((k, 3), bool), np.zeros((k, 3), complex), np.full((k, 3), "x")])
    ), name


def bad_index(draw, n: int):
    return draw(
        st.sampled_from(
            [-1, n, n + 3, 10**9, 2**70, -(2**70), 0.0, 1.5, "0", None, True, False, np.bool_(False)]
            + [np.nan, np.float64(0.0), np.array(0), [0]]
        )
    )


def bad_route(draw, route: Route):
    """An invalid route: (value, field prefix the error must name)."""
    kind = draw(st.sampled_from(["empty", "type", "element", "parameter", "junction", "appended"]))
    if kind == "empty":
        return draw(st.sampled_from([[], ()])), "route"
    if kind == "type":
        return draw(st.sampled_from([None, "cttc", 3.0, np.zeros(3), {"c": 1}])), "route"
    if kind == "element":
        j = draw(st.integers(0, len(route) - 1))
        corridors = list(route.corridors)
        corridors[j] = draw(st.sampled_from([None, "torus", 3, np.zeros(3)]))
        return corridors, f"route[{j}]"
    if kind == "junction":
        return [route[0], ROUTES[1][0]], "route[1]"
    if kind == "appended":  # a Route whose corridor list was changed after construction
        grown = Route(route.corridors)
        grown.corridors.append(draw(st.sampled_from([ROUTES[1][0], "torus"])))
        return grown, f"route[{len(route)}]"
    j = draw(st.integers(0, len(route) - 1))
    c = copy.copy(route[j])
    if isinstance(c, Cylinder):
        param = draw(st.sampled_from(["length", "radius", "orientation", "anchor"]))
    else:
        param = draw(st.sampled_from(["angle", "radius", "orientation", "anchor", "end_center_"]))
    if param in ("length", "radius"):
        setattr(c, param, draw(st.sampled_from([0.0, -1.0, np.nan, np.inf, 1e30])))
    elif param == "angle":
        c.angle = draw(st.sampled_from([0.0, 2 * np.pi, 7.0, np.nan]))
    elif param == "orientation":
        c.orientation = draw(st.sampled_from([np.zeros(3), np.array([np.nan, 0.0, 1.0]), np.ones(3)]))
    else:
        bad = getattr(c, param).copy()
        bad[draw(st.integers(0, 2))] = draw(st.sampled_from([np.nan, np.inf, 1e30]))
        setattr(c, param, bad)
    corridors = list(route.corridors)
    corridors[j] = c
    return corridors, f"route[{j}]"


# --------------------------------------------------------------------------- observations
@st.composite
def observations(draw):
    """(observation, names): ``names`` the fields an error may name (empty: the observation is valid)."""
    route = ROUTES[draw(st.integers(0, len(ROUTES) - 1))]
    k = draw(st.integers(0, len(route) - 1))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    point, tangent = route[k].point_at(rng.uniform(0.0, route[k].centerline_length))
    offset = rng.normal(size=3)
    position = point + offset * draw(
        st.sampled_from([0.0, 0.3, 0.8, 1.2, 1.6, 2.5, 10.0, 1e5])
    ) / np.linalg.norm(offset)
    velocity = tangent * draw(st.sampled_from([0.0, 0.3, 0.8, 1.2, 1.5, 5.0, 50.0, 900.0])) + rng.normal(
        scale=0.2, size=3
    )
    n = draw(st.sampled_from([0, 0, 1, 2, 5, 12, 40, 150]))
    obj_pos = position + rng.normal(size=(n, 3)) * rng.choice([0.0, 1.0, 3.0, 10.0], size=(n, 1))
    speed = draw(st.sampled_from([0.7, 0.7, 50.0, 500.0]))
    obj_vel = rng.normal(scale=speed, size=(n, 3)) * (rng.uniform(size=(n, 1)) < 0.6)
    obj_vel *= np.minimum(1.0, 990.0 / np.maximum(np.linalg.norm(obj_vel, axis=1, keepdims=True), 1e-9))
    coop = rng.uniform(size=n) < 0.5
    committed = None
    if draw(st.booleans()):
        committed = np.where(
            rng.uniform(size=(n, 1)) < 0.5,
            np.nan,
            rng.uniform(-1.0, 1.0, size=(n, 3)) * draw(st.sampled_from([0.17, 1e3])),
        )

    faults = draw(st.sampled_from([0, 0, 1, 1, 2, 3]))
    bad = draw(st.sets(st.sampled_from(FIELDS), min_size=faults, max_size=faults))
    names: set[str] = set()
    kw = {}
    for name, arr in (("position", position), ("velocity", velocity)):
        if name in bad:
            kw[name], expected = bad_vector(draw, name, arr)
            names.add(expected)
        else:
            kw[name] = valid_form(draw, arr)
    if "route" in bad:
        kw["route"], expected = bad_route(draw, route)
        names.add(expected)
    else:
        kw["route"] = valid_route(draw, route)
    if "corridor_index" in bad:
        kw["corridor_index"] = bad_index(draw, len(route))
        names.add("corridor_index")
    else:
        kw["corridor_index"] = valid_index(draw, k)
    recount = False
    recounted = []
    for name, arr in (("objects_position", obj_pos), ("objects_velocity", obj_vel)):
        if name in bad:
            kw[name], expected, changed = bad_rows(draw, name, arr, speed=name == "objects_velocity")
            names.add(expected)
            recount |= changed
            recounted += [len(kw[name])] if changed else []
        else:
            kw[name] = valid_form(draw, arr) if n or draw(st.booleans()) else []
    if len(recounted) == 2 and recounted[0] == recounted[1]:
        # Positions and velocities agree on a new row count: objects_cooperative is the one out of step.
        names.add("objects_cooperative")
    if "objects_cooperative" in bad:
        kw["objects_cooperative"], changed = bad_flags(draw, n)
        names.add("objects_cooperative")
        if recount or changed and bad & {"objects_position", "objects_velocity"}:
            # Row counts in dispute with no third field to settle them: either side is out of step.
            names |= {"objects_position", "objects_velocity"}
    else:
        kw["objects_cooperative"] = valid_flags(draw, coop)
    if "objects_committed_accel" in bad:
        kw["objects_committed_accel"], expected = bad_committed(draw, n)
        names.add(expected)
    else:
        kw["objects_committed_accel"] = None if committed is None else valid_form(draw, committed)
    return FlightObservation(**kw), names


def names_match(field: str, names: set[str]) -> bool:
    return any(field == m or field.startswith(m + ".") or field.startswith(m + "[") for m in names)


@settings(
    max_examples=EXAMPLES,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(observations())
def test_act_never_crashes_and_always_flies_a_bounded_command(policies, case):
    obs, names = case
    for actor, (strict, fail_safe) in policies.items():
        error = None
        try:
            action = strict.act(obs)
        except ObservationError as err:  # any other exception fails the test
            error = err
        safe = fail_safe.act(obs)
        if names:
            assert error is not None, (actor, names, action.status)
            assert names_match(error.field, names), (actor, error.field, names, error.reason)
            assert str(error) == f"observation.{error.field}: {error.reason}" and "\n" not in str(error)
            assert safe.status == f"fault:{error.field}", (actor, safe.status, error.field)
            assert within_ball(safe.accel, H_A) and safe.state_safe is False
            np.testing.assert_array_equal(safe.accel, fail_safe_braking(obs.velocity, H_A))
        else:
            assert error is None, (actor, error)
            for a in (action, safe):
                assert a.status in STATUSES, (actor, a.status)
                assert within_ball(a.accel, A_MAX), (actor, a)
                assert a.committed.shape == (3,) and np.all(np.isfinite(a.committed)), (actor, a)
                assert isinstance(a.state_safe, bool) and np.isfinite(a.slack)
