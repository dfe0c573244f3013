"""The input contract of ``SafePolicy.act()``: well-formed observations (any number of objects) always give
a finite command inside the a_max ball with the shield's status; malformed ones raise ObservationError
naming the field in strict mode and give the documented braking command in fail_safe mode."""

import copy

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from corridor_safe import CorridorEnv, FlightObservation, ObservationError, SafePolicy
from corridor_safe.core.controllers import ScriptedController
from corridor_safe.core.errors import ActorError, ShieldError
from corridor_safe.core.geometry import Cylinder, Route, Torus
from corridor_safe.core.kinematics import fail_safe_braking
from corridor_safe.runtime.actors import ScriptedActor
from corridor_safe.runtime.evaluation import flight_observation
from corridor_safe.shields import INTERVENTION_THRESHOLD, STATUSES, CBFShield, ShieldConfig

A_MAX = 0.3
H_A = ShieldConfig().accel_offset
ROUTES = [
    Route.generate(p, z, np.random.default_rng(i))
    for i, (p, z) in enumerate([("c", 1.0), ("t", 1.0), ("ctc", 0.5), ("tt", 1.0), ("cttc", 0.3)])
]
SETTINGS = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

SHIELD = CBFShield()
STRICT = SafePolicy(ScriptedActor(), SHIELD)
FAIL_SAFE = SafePolicy(ScriptedActor(), SHIELD, mode="fail_safe")


def within_ball(a, limit=A_MAX):
    return np.all(np.isfinite(a)) and a.shape == (3,) and np.linalg.norm(a) <= limit * (1 + 1e-9)


# --------------------------------------------------------------------------- well-formed observations
@st.composite
def well_formed(draw, max_objects=40):
    route = ROUTES[draw(st.integers(0, len(ROUTES) - 1))]
    k = draw(st.integers(0, len(route) - 1))
    c = route[k]
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    point, tangent = c.point_at(rng.uniform(0.0, c.centerline_length))
    offset = rng.normal(size=3)
    offset -= tangent * (offset @ tangent)
    offset *= draw(st.floats(0.0, 2.5)) / max(np.linalg.norm(offset), 1e-9)  # a few start outside the tube
    pos = point + offset
    vel = tangent * draw(st.floats(0.0, 1.5)) + rng.normal(scale=0.2, size=3)
    n = draw(st.integers(0, max_objects))
    obj_pos = pos + rng.normal(size=(n, 3)) * rng.choice([1.0, 3.0, 10.0], size=(n, 1))
    obj_vel = rng.normal(scale=0.7, size=(n, 3)) * (rng.uniform(size=(n, 1)) < 0.6)
    coop = rng.uniform(size=n) < 0.5
    as_list = draw(st.booleans())
    return FlightObservation(pos, vel, list(route.corridors) if as_list else route, k, obj_pos, obj_vel, coop)


@SETTINGS
@given(well_formed())
def test_well_formed_observations_give_a_bounded_command(obs):
    for policy in (STRICT, FAIL_SAFE):
        action = policy.act(obs)
        assert within_ball(action.accel)
        assert action.status in STATUSES, action.status
        assert action.shield_us > 0.0 and action.inference_us > 0.0
        assert isinstance(action.state_safe, bool) and np.isfinite(action.slack)


def test_simulator_states_mid_flight_under_both_modes():
    env = CorridorEnv(num_envs=1, num_uavs=12, patterns=("cttcttc",))
    env.reset(seed=7)
    ctrl = ScriptedController()
    for _ in range(15):
        env.step(ctrl(env))
    seen = set()
    for m in np.flatnonzero(env.flying[0]):
        obs = flight_observation(env, 0, int(m))
        a, b = STRICT.act(obs), FAIL_SAFE.act(obs)
        assert within_ball(a.accel) and a.status in STATUSES
        # Same shield (OSQP warm-started from the previous call): equal to the solver's tolerance.
        np.testing.assert_allclose(a.accel, b.accel, atol=1e-5)
        assert a.status == b.status or {a.status, b.status} <= {
            "solved_closed_form",
            "solved",
            "solved_polished",
        }
        seen.add(a.status)
    assert seen  # statuses flow through from the shield


class FullThrust:
    """An adversarial actor: full thrust along a fixed global direction."""

    def __init__(self, direction, magnitude=A_MAX):
        self.direction = np.asarray(direction, float) / np.linalg.norm(direction)
        self.magnitude = magnitude

    def act(self, encoded, context):
        return self.magnitude * self.direction


def test_shield_statuses_flow_through():
    route = ROUTES[0]
    c = route[0]
    point, tangent = c.point_at(0.5 * c.length)
    outward = np.cross(tangent, [0.3, 0.5, 0.8])
    outward /= np.linalg.norm(outward)
    near_wall = FlightObservation(point + 1.7 * outward, 0.6 * outward + 0.5 * tangent, route, 0)
    action = SafePolicy(FullThrust(outward), CBFShield()).act(near_wall)
    assert action.intervened and action.status in (
        "solved_closed_form",
        "solved",
        "solved_polished",
        "relaxed",
        "backup_braking",
        "backup_emergency",
    )
    assert within_ball(action.accel) and np.allclose(action.nominal, A_MAX * outward)
    # Gently speeding up down the centre line (inside the acceleration polytope): nothing to do.
    calm = FlightObservation(point, 0.5 * tangent, route, 0)
    action = SafePolicy(FullThrust(tangent, 0.5 * H_A), CBFShield()).act(calm)
    assert action.status == "nominal" and not action.intervened
    np.testing.assert_allclose(action.accel, 0.5 * H_A * tangent)
    # Already outside the corridor: the shield's bounded recovery, flagged.
    outside = FlightObservation(point + 2.5 * outward, 0.4 * outward, route, 0)
    for mode in ("strict", "fail_safe"):
        action = SafePolicy(FullThrust(outward), CBFShield(), mode=mode).act(outside)
        assert action.status == "recovery" and action.intervened and not action.state_safe
        assert within_ball(action.accel)
        assert action.accel @ outward < 0.0  # back toward the centre line
    # No shield: flagged, the actor's command limited to the a_max ball.
    action = SafePolicy(FullThrust(outward), None).act(outside)
    assert action.status == "no_shield" and action.state_safe is None and within_ball(action.accel)


def test_huge_and_empty_object_lists_work():
    route = ROUTES[2]
    c = route[1]
    point, tangent = c.point_at(0.3 * c.centerline_length)
    rng = np.random.default_rng(5)
    # 500 objects: most far away, 25 within the sensing radius (but clear of the UAV).
    far = point + rng.normal(size=(475, 3)) * 30.0
    far = np.where((np.linalg.norm(far - point, axis=1) < 6.5)[:, None], far + 20.0, far)
    direction = rng.normal(size=(25, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    near = point + direction * rng.uniform(2.0, 5.9, size=(25, 1))
    objects = np.concatenate([far, near])
    vel = rng.normal(scale=0.5, size=(500, 3))
    coop = rng.uniform(size=500) < 0.5
    obs = FlightObservation(point, 0.8 * tangent, route, 1, objects, vel, coop)
    for mode in ("strict", "fail_safe"):
        action = SafePolicy(ScriptedActor(), CBFShield(), mode=mode).act(obs)
        assert within_ball(action.accel) and action.status in STATUSES
        assert action.objects_sensed == 25 and action.objects_to_model == 25
    capped = SafePolicy(ScriptedActor(), CBFShield(), object_capacity=8).act(obs)
    assert capped.objects_sensed == 25 and capped.objects_to_model == 8 and within_ball(capped.accel)
    for empty in ([], np.zeros((0, 3))):
        obs = FlightObservation(point, 0.8 * tangent, route, 1, empty, empty, [])
        action = STRICT.act(obs)
        assert within_ball(action.accel) and action.status in STATUSES and action.objects_sensed == 0


# --------------------------------------------------------------------------- malformed observations
BAD_NUMBERS = st.sampled_from([np.nan, np.inf, -np.inf])
BAD_SHAPES = st.sampled_from([(2,), (4,), (3, 1), (1, 3), (), (0,)])


def base_observation(draw):
    route = ROUTES[draw(st.integers(0, len(ROUTES) - 1))]
    k = draw(st.integers(0, len(route) - 1))
    point, tangent = route[k].point_at(0.5 * route[k].centerline_length)
    n = draw(st.integers(1, 8))
    rng = np.random.default_rng(draw(st.integers(0, 1000)))
    obj_pos = point + rng.normal(size=(n, 3)) * 3.0
    obj_vel = rng.normal(scale=0.5, size=(n, 3))
    return dict(
        position=point.copy(),
        velocity=tangent * draw(st.floats(0.0, 1.5)),
        route=list(route.corridors),
        corridor_index=k,
        objects_position=obj_pos,
        objects_velocity=obj_vel,
        objects_cooperative=rng.uniform(size=n) < 0.5,
    )


def corrupt_corridor(draw, corridors):
    """Replace one corridor by a copy with one bad parameter; return (corridors, expected field)."""
    j = draw(st.integers(0, len(corridors) - 1))
    c = copy.copy(corridors[j])
    if isinstance(c, Cylinder):
        param = draw(st.sampled_from(["length", "radius", "orientation", "anchor"]))
    else:
        param = draw(st.sampled_from(["angle", "radius", "orientation", "anchor", "end_center"]))
    if param in ("length", "radius"):
        value = draw(st.sampled_from([0.0, -1.0, -1e-3, np.nan, np.inf]))
        if param == "radius" and isinstance(c, Torus) and draw(st.booleans()):
            value = c.major_radius + 0.5  # tube wider than the ring
        setattr(c, param, value)
    elif param == "angle":
        c.angle = draw(st.sampled_from([0.0, -0.5, 2 * np.pi, 7.0, np.nan, np.inf]))
    elif param == "orientation":
        c.orientation = draw(
            st.sampled_from([np.zeros(3), np.array([np.nan, 0, 1]), np.array([0, np.inf, 0])])
        )
    else:
        attr = "end_center_" if param == "end_center" else param
        bad = getattr(c, attr).copy()
        bad[draw(st.integers(0, 2))] = draw(BAD_NUMBERS)
        setattr(c, attr, bad)
    corridors = list(corridors)
    corridors[j] = c
    return corridors, f"route[{j}].{param}"


@st.composite
def malformed(draw):
    """(observation, expected field) with exactly one fault."""
    kw = base_observation(draw)
    n = len(kw["objects_position"])
    fault = draw(st.sampled_from(["nonfinite", "shape", "not_real", "route", "corridor", "index", "objects"]))
    if fault == "nonfinite":
        name = draw(st.sampled_from(["position", "velocity", "objects_position", "objects_velocity"]))
        arr = np.array(kw[name], float)
        flat = arr.reshape(-1)
        flat[draw(st.integers(0, flat.size - 1))] = draw(BAD_NUMBERS)
        kw[name] = arr
        expected = name
    elif fault == "shape":
        name = draw(
            st.sampled_from(
                ["position", "velocity", "objects_position", "objects_velocity", "objects_cooperative"]
            )
        )
        if name in ("position", "velocity"):
            kw[name] = np.ones(draw(BAD_SHAPES))
        elif name == "objects_cooperative":
            kw[name] = np.ones((n, 2), bool)
        else:
            kw[name] = np.ones(draw(st.sampled_from([(n, 2), (n, 4), (n,), (n, 3, 1)])))
        expected = name
    elif fault == "not_real":  # booleans ([True, False, False] is no position), complex, objects
        name = draw(st.sampled_from(["position", "velocity", "objects_position", "objects_velocity"]))
        shape = np.shape(kw[name])
        as_bool = np.zeros(shape, bool)
        as_bool.reshape(-1)[0] = True
        kw[name] = draw(
            st.sampled_from([as_bool, as_bool.tolist(), np.zeros(shape, complex), np.zeros(shape, object)])
        )
        expected = name
    elif fault == "route":
        kw["route"] = draw(st.sampled_from([[], (), None, "cttc", 3.0, [None], [ROUTES[0][0], "torus"]]))
        expected = "route"
    elif fault == "corridor":
        kw["route"], expected = corrupt_corridor(draw, kw["route"])
    elif fault == "index":
        n_route = len(kw["route"])
        kw["corridor_index"] = draw(
            st.sampled_from([-1, n_route, n_route + 3, 10**9, 0.0, 1.5, "0", None, True, np.nan])
        )
        expected = "corridor_index"
    else:
        which = draw(st.sampled_from(["position_rows", "velocity_rows", "coop_len", "coop_dtype", "text"]))
        if which == "position_rows":
            kw["objects_position"] = np.ones((n + draw(st.sampled_from([1, 5])), 3))
            expected = "objects_position"
        elif which == "velocity_rows":
            kw["objects_velocity"] = np.zeros((n + draw(st.sampled_from([-1, 1, 5])), 3))
            expected = "objects_velocity"
        elif which == "coop_len":
            kw["objects_cooperative"] = np.ones(n + draw(st.sampled_from([-1, 1, 7])), bool)
            expected = "objects_cooperative"
        elif which == "coop_dtype":
            kw["objects_cooperative"] = np.full(n, 0.5)
            expected = "objects_cooperative"
        else:
            kw["objects_position"] = [["a", "b", "c"]] * n
            expected = "objects_position"
    return FlightObservation(**kw), expected


@settings(SETTINGS, max_examples=250)
@given(malformed())
def test_malformed_input_strict_raises_fail_safe_brakes(case):
    obs, expected = case
    with pytest.raises(ObservationError) as info:
        STRICT.act(obs)
    err = info.value
    assert err.field == expected or err.field.startswith(expected + "["), (err.field, expected, err.reason)
    assert err.reason and str(err).startswith(f"observation.{err.field}: ")
    action = FAIL_SAFE.act(obs)
    assert action.status == f"fault:{err.field}" and action.fault == err.field
    assert within_ball(action.accel, H_A) and action.state_safe is False
    np.testing.assert_array_equal(action.accel, fail_safe_braking(obs.velocity, H_A))
    # No nominal (zeros): an intervention where the braking command is more than the threshold.
    assert action.intervened == (np.linalg.norm(action.accel - action.nominal) > INTERVENTION_THRESHOLD)


BAD_PARAMETERS = {
    "length": [0.0, -1.0, np.nan, np.inf],
    "radius": [0.0, -2.0, np.nan, np.inf],
    "angle": [0.0, -0.5, 2 * np.pi, np.nan],
    "orientation": [np.zeros(3), np.array([np.nan, 0.0, 1.0])],
    "anchor": [np.array([np.nan, 0.0, 0.0]), np.array([0.0, np.inf, 0.0])],
    "end_center": [np.array([0.0, 0.0, np.nan])],
}


def test_every_bad_corridor_parameter_of_every_corridor_is_named():
    checked = 0
    for route in ROUTES:
        for j, c in enumerate(route):
            point, tangent = route[0].point_at(1.0)
            for param, values in BAD_PARAMETERS.items():
                if (
                    param == "length"
                    and isinstance(c, Torus)
                    or param in ("angle", "end_center")
                    and isinstance(c, Cylinder)
                ):
                    continue
                for value in values:
                    bad = copy.copy(c)
                    setattr(bad, "end_center_" if param == "end_center" else param, value)
                    corridors = list(route.corridors)
                    corridors[j] = bad
                    obs = FlightObservation(point, tangent, corridors, 0)
                    with pytest.raises(ObservationError) as info:
                        STRICT.act(obs)
                    assert info.value.field == f"route[{j}].{param}", (info.value, param, value)
                    action = FAIL_SAFE.act(obs)
                    assert action.status == f"fault:route[{j}].{param}" and within_ball(action.accel, H_A)
                    checked += 1
    assert checked > 100


def test_fail_safe_braking_is_the_documented_one():
    v = np.array([0.6, -0.8, 0.0])  # |v| = 1
    np.testing.assert_allclose(fail_safe_braking(v, H_A), -v * H_A)
    np.testing.assert_allclose(fail_safe_braking(0.1 * v, H_A), -0.1 * v)  # stops, does not reverse
    assert not fail_safe_braking(np.zeros(3), H_A).any()
    assert not fail_safe_braking([np.nan, 0, 0], H_A).any() and not fail_safe_braking([1, 2], H_A).any()
    huge = fail_safe_braking([1e308, 1e308, 0.0], H_A)  # finite, full braking along -v
    assert np.all(np.isfinite(huge)) and np.isclose(np.linalg.norm(huge), H_A) and huge[0] < 0
    assert H_A <= A_MAX


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=4))
def test_fail_safe_braking_always_bounded(v):
    a = fail_safe_braking(v, H_A)
    assert a.shape == (3,) and np.all(np.isfinite(a)) and np.linalg.norm(a) <= H_A * (1 + 1e-12)


def test_absurd_but_finite_values_are_faults():
    route = ROUTES[0]
    point, tangent = route[0].point_at(2.0)
    with pytest.raises(ObservationError, match="observation.velocity: speed .* beyond"):
        STRICT.act(FlightObservation(point, [1e200, 0, 0], route, 0))
    with pytest.raises(ObservationError, match="observation.position: coordinate"):
        STRICT.act(FlightObservation([1e12, 0, 0], tangent, route, 0))


def test_object_speed_limit_is_on_the_norm_not_the_components():
    # Validation takes a fast path when every component is below limit / sqrt(3); just above it the norm
    # decides: (700, 700, 0) m/s is 990 m/s (plausible), (800, 800, 0) is 1131 m/s (a fault).
    route = ROUTES[0]
    point, tangent = route[0].point_at(2.0)
    far = point + np.array([[50.0, 0.0, 0.0], [60.0, 0.0, 0.0]])  # beyond the sensing range

    def observe(v):
        return FlightObservation(
            point, tangent, route, 0, far, np.array([[0.0, 0.0, 0.0], v]), [False, False]
        )

    assert STRICT.act(observe([700.0, 700.0, 0.0])).status in ("nominal", "solved_closed_form", "solved")
    with pytest.raises(ObservationError, match=r"observation.objects_velocity\[1\]: speed beyond"):
        STRICT.act(observe([800.0, 800.0, 0.0]))
    with pytest.raises(ObservationError, match=r"observation.objects_position\[1\]: coordinate beyond"):
        STRICT.act(
            FlightObservation(
                point,
                tangent,
                route,
                0,
                np.array([[0.0, 0, 0], [0, 2e6, 0]]),
                np.zeros((2, 3)),
                [False, False],
            )
        )


def test_corridor_changed_after_construction_is_caught():
    corridors = list(ROUTES[2].corridors)
    route = Route(corridors)
    point, tangent = route[0].point_at(1.0)
    assert STRICT.act(FlightObservation(point, tangent, route, 0)).status in STATUSES
    anchor = corridors[0].anchor
    corridors[0].anchor = anchor + [0.0, 0.0, 0.1]  # a valid value, but the frame is now stale
    try:
        with pytest.raises(ObservationError) as info:
            STRICT.act(FlightObservation(point, tangent, route, 0))
        assert info.value.field == "route[0]" and "modified after construction" in info.value.reason
    finally:
        corridors[0].anchor = anchor
    corridors[0].length += 1.0  # a consistent cylinder, but it no longer meets the torus after it
    try:
        with pytest.raises(ObservationError) as info:
            STRICT.act(FlightObservation(point, tangent, route, 0))
        assert info.value.field == "route[1]" and "does not continue" in info.value.reason
    finally:
        corridors[0].length -= 1.0
    assert STRICT.act(FlightObservation(point, tangent, route, 0)).status in STATUSES
    broken = [ROUTES[0][0], ROUTES[1][0]]  # two corridors that do not meet
    with pytest.raises(ObservationError) as info:
        STRICT.act(FlightObservation(point, tangent, broken, 0))
    assert info.value.field == "route[1]" and "does not continue" in info.value.reason


# --------------------------------------------------------------------------- actor and shield faults
class BadActor:
    def __init__(self, output=None, exc=None):
        self.output, self.exc = output, exc

    def act(self, encoded, context):
        if self.exc is not None:
            raise self.exc
        return self.output


class BadShield:
    def __init__(self, accel):
        self.inner = CBFShield()
        self.config = self.inner.config
        self.accel = np.asarray(accel, float)

    def filter(self, *args, **kwargs):
        result = self.inner.filter(*args, **kwargs)
        result.accel = self.accel
        return result


@pytest.mark.parametrize("output", [[np.nan, 0, 0], [0.1, 0.2], "up", None])
def test_actor_faults(output):
    route = ROUTES[1]
    point, tangent = route[0].point_at(2.0)
    obs = FlightObservation(point, 0.9 * tangent, route, 0)
    with pytest.raises(ActorError):
        SafePolicy(BadActor(output), CBFShield()).act(obs)
    action = SafePolicy(BadActor(output), CBFShield(), mode="fail_safe").act(obs)
    assert action.status == "fault:actor" and within_ball(action.accel, H_A)
    np.testing.assert_allclose(action.accel, fail_safe_braking(obs.velocity, H_A))
    crash = BadActor(exc=RuntimeError("model crashed"))
    with pytest.raises(ActorError, match="actor raised RuntimeError: model crashed"):
        SafePolicy(crash, CBFShield()).act(obs)
    assert SafePolicy(crash, CBFShield(), mode="fail_safe").act(obs).status == "fault:actor"


@pytest.mark.parametrize("accel", [[np.nan, 0, 0], [0.5, 0, 0]])
def test_shield_faults_are_never_flown(accel):
    route = ROUTES[0]
    point, tangent = route[0].point_at(2.0)
    obs = FlightObservation(point, 0.9 * tangent, route, 0)
    with pytest.raises(ShieldError):
        SafePolicy(ScriptedActor(), BadShield(accel)).act(obs)
    action = SafePolicy(ScriptedActor(), BadShield(accel), mode="fail_safe").act(obs)
    assert action.status == "fault:shield" and within_ball(action.accel, H_A)


@pytest.mark.parametrize("name", ["position", "velocity", "objects_position", "objects_velocity"])
def test_booleans_are_not_coordinates(name):
    kw = dict(position=np.array([0.0, 0.0, 1.0]), velocity=np.zeros(3), route=ROUTES[0], corridor_index=0)
    kw.update(
        objects_position=[[0.0, 0.0, 4.0]], objects_velocity=[[0.0, 0.0, 0.0]], objects_cooperative=[False]
    )
    flag = [True, False, False]
    for value in (flag, np.array(flag), [flag] if name.startswith("objects") else [0.5, True, 0.0]):
        obs = FlightObservation(**{**kw, name: value})
        with pytest.raises(
            ObservationError, match=rf"observation\.{name}: must hold real numbers, got booleans"
        ):
            STRICT.act(obs)
        assert FAIL_SAFE.act(obs).status == f"fault:{name}"


def test_a_row_count_error_names_the_field_out_of_step():
    kw = dict(position=np.array([0.0, 0.0, 1.0]), velocity=np.zeros(3), route=ROUTES[0], corridor_index=0)
    three = dict(
        objects_position=np.ones((3, 3)), objects_velocity=np.zeros((3, 3)), objects_cooperative=[0, 1, 0]
    )
    for field, wrong in [("objects_position", np.ones((4, 3))), ("objects_velocity", np.zeros((2, 3)))]:
        obs = FlightObservation(**kw, **{**three, field: wrong})
        with pytest.raises(ObservationError) as info:
            STRICT.act(obs)
        assert info.value.field == field, info.value
        assert FAIL_SAFE.act(obs).status == f"fault:{field}"
