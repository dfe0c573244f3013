"""What the shield does with inputs outside its contract: a nominal command with a NaN or infinity is never
flown (it brakes, as the specification in tests/oracle does); a NaN or infinity in the state, or numbers
so large that a row overflows, raises ShieldInputError naming the argument; settings whose facet counts
or speed of the safe set the core cannot honour are refused naming the field; the binding refuses
malformed arrays and an uninitialised Shield."""

import dataclasses

import numpy as np
import pytest

from corridor_safe.core.env import CorridorEnv
from corridor_safe.core.errors import ShieldInputError
from corridor_safe.core.geometry import TORUS, RouteArrays
from corridor_safe.core.scenario import DEFAULT_SCENARIO
from corridor_safe.shields import STATUSES, CBFShield, ShieldConfig, _core
from corridor_safe.shields.cbf import pack_routes
from tests.oracle import LINEAR_BRAKING, OracleCase, OracleShield
from tests.safety.helpers import filter_one_uav, random_safe_state

NOT_FINITE = [np.nan, np.inf, -np.inf]


def safe_states(shield: CBFShield, count: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [random_safe_state(shield, rng, max_objects=3) for _ in range(count)]


def case_of(state: dict, accel_nominal, vel=None) -> OracleCase:
    return OracleCase.of(
        state["route"],
        state["corridor"],
        state["pos"],
        state["vel"] if vel is None else vel,
        accel_nominal,
        state["obj_pos"],
        state["obj_vel"],
        state["coop"],
        np.zeros(len(state["coop"]), bool),
    )


def shield_answer(shield: CBFShield, case: OracleCase):
    return shield.filter(
        case.pos,
        case.vel,
        case.accel_nominal,
        case.route,
        case.corridor,
        case.obj_pos,
        case.obj_vel,
        case.cooperative,
        case.mobile,
    )


# ------------------------------------------------------------------ a nominal command with NaN or infinity
@pytest.mark.parametrize("bad", NOT_FINITE)
def test_a_non_finite_nominal_is_never_flown_it_brakes_as_the_specification_does(bad):
    """In the safe set: linear braking (backup_braking); faster than v_cap: the bounded brake
    (backup_emergency); outside the route: recovery.  The oracle decides the same, command for command."""
    shield, oracle = CBFShield(LINEAR_BRAKING), OracleShield()
    seen = set()
    for i, state in enumerate(safe_states(shield, 30, seed=21)):
        nominal = np.zeros(3)
        nominal[i % 3] = bad
        too_fast = state["vel"] + 1.2 * shield.config.v_cap * np.array([1.0, 0.0, 0.0])
        for vel in (state["vel"], too_fast):
            case = case_of(state, nominal, vel)
            got, want = shield_answer(shield, case), oracle.filter(case)
            assert (got.status, got.rows) == (want.status, want.rows), (got, want)
            assert np.max(np.abs(got.accel - want.accel)) <= 1e-12, (got, want)
            assert np.isfinite(got.accel).all() and got.intervened
            seen.add(got.status)
    assert {"backup_braking", "backup_emergency"} <= seen


def test_a_nan_nominal_outside_the_route_gets_the_recovery_command():
    shield = CBFShield(LINEAR_BRAKING)
    state = safe_states(shield, 1, seed=4)[0]
    far = state["pos"] + np.array([0.0, 0.0, 50.0])
    got = shield.filter(far, state["vel"], [np.nan, 0.0, 0.0], state["route"], state["corridor"])
    assert got.status == "recovery" and np.isfinite(got.accel).all()


def test_filter_batch_brakes_the_uav_whose_nominal_is_nan_and_shields_the_others_as_filter_does():
    env = CorridorEnv(num_envs=2, num_uavs=6, patterns=("ctc",))
    env.reset(seed=3)
    shield = CBFShield(LINEAR_BRAKING)
    traffic = env.traffic()
    a_nom = np.zeros((2, 6, 3))
    e, m = (int(x[0]) for x in np.nonzero(env.flying))
    a_nom[e, m] = [np.nan, 0.0, 0.0]
    batch = shield.filter_batch(traffic, a_nom)
    assert STATUSES[batch.status[e, m]] in ("backup_braking", "backup_emergency")
    assert batch.backup[e, m] and batch.intervened[e, m]
    assert np.isfinite(batch.accel[env.flying]).all()
    one = filter_one_uav(shield, env, traffic, a_nom, e, m)
    assert STATUSES[batch.status[e, m]] == one.status and np.array_equal(batch.accel[e, m], one.accel)


# ------------------------------------------------------------------ a state with NaN or infinity
@pytest.mark.parametrize("bad", NOT_FINITE)
@pytest.mark.parametrize("argument", ["pos", "vel", "obj_pos[1]", "obj_vel[0]"])
def test_a_non_finite_state_raises_shield_input_error_naming_the_argument(argument, bad):
    shield = CBFShield(LINEAR_BRAKING)
    state = safe_states(shield, 1, seed=8)[0]
    inputs = dict(
        pos=state["pos"].copy(),
        vel=state["vel"].copy(),
        obj_pos=np.array([[30.0, 0.0, 0.0], [0.0, 30.0, 0.0]]),
        obj_vel=np.zeros((2, 3)),
    )
    name, _, index = argument.partition("[")
    target = inputs[name][int(index[:-1])] if index else inputs[name]
    target[1] = bad
    with pytest.raises(ShieldInputError) as raised:
        shield.filter(
            inputs["pos"],
            inputs["vel"],
            np.zeros(3),
            state["route"],
            state["corridor"],
            inputs["obj_pos"],
            inputs["obj_vel"],
        )
    assert isinstance(raised.value, ValueError)
    assert raised.value.argument == argument and str(raised.value) == (
        f"shield input {argument}: contains NaN or infinity"
    )


def test_build_problem_refuses_a_non_finite_nominal_naming_it():
    """The rows would not depend on it, but a problem whose objective is NaN has no answer to give."""
    shield = CBFShield(LINEAR_BRAKING)
    state = safe_states(shield, 1, seed=8)[0]
    with pytest.raises(ShieldInputError, match=r"^shield input accel_nominal: contains NaN or infinity$"):
        shield.build_problem(
            state["pos"], state["vel"], [0.0, np.inf, 0.0], state["route"], state["corridor"]
        )


def test_filter_batch_names_the_uav_or_the_sensed_body_with_a_nan():
    env = CorridorEnv(num_envs=2, num_uavs=6, patterns=("ctc",))
    env.reset(seed=5)
    shield = CBFShield(LINEAR_BRAKING)
    traffic = env.traffic()
    e, m = (int(x[-1]) for x in np.nonzero(env.flying))
    vel = traffic.vel.copy()
    vel[e, m, 2] = np.nan
    with pytest.raises(ShieldInputError, match=rf"^shield input vel\[{e}, {m}\]: contains NaN or infinity$"):
        shield.filter_batch(dataclasses.replace(traffic, vel=vel), np.zeros((2, 6, 3)))
    sensed = np.argwhere(traffic.sensed_valid & traffic.flying[..., None])
    e, m, slot = (int(x) for x in sensed[0])
    body = int(traffic.sensed_index[e, m, slot])
    body_pos = traffic.body_pos.copy()
    body_pos[e, body, 0] = np.inf
    with pytest.raises(ShieldInputError, match=rf"^shield input body_pos\[{e}, {body}\]: "):
        shield.filter_batch(dataclasses.replace(traffic, body_pos=body_pos), np.zeros((2, 6, 3)))


def test_rows_that_overflow_are_kept_and_the_shield_refuses_to_answer_from_them():
    """A finite velocity of 1e308 m/s makes rows NaN (inf - inf): build_problem keeps them (a NaN row is
    never pruned as "cannot be violated"), their violation is NaN, and filter raises instead of flying."""
    shield = CBFShield(LINEAR_BRAKING)
    state = safe_states(shield, 1, seed=8)[0]
    vel = np.array([1e308, 1e308, 0.0])
    problem, _ = shield.build_problem(state["pos"], vel, np.zeros(3), state["route"], state["corridor"])
    assert np.isnan(problem.h).any() and np.isnan(problem.violation(np.zeros(3)))
    with pytest.raises(ShieldInputError, match="overflows"):
        shield.filter(state["pos"], vel, np.zeros(3), state["route"], state["corridor"])


# ------------------------------------------------------------------ settings
@pytest.mark.parametrize(
    "field, value",
    [
        ("tube_facets", 2**31),
        ("tube_facets", _core.MAX_TUBE_FACETS + 1),
        ("ring_facet_deg", 1e-8),
        ("ring_facet_deg", 0.5 * _core.MIN_RING_FACET_DEG),
    ],
)
def test_facet_counts_the_core_cannot_hold_are_refused_naming_the_field(field, value):
    """ring_facet_deg=1e-8 used to drop a torus's outer wall rows silently (an int overflow of the facet
    count), 1e-7 raised MemoryError and tube_facets=2**31 a bare OverflowError."""
    with pytest.raises(ValueError, match=f"^{field} must be"):
        ShieldConfig(**{field: value})
    with pytest.raises(ValueError, match=f"{field} is out of range"):  # the core's own bound
        _core.Shield(**{**LINEAR_BRAKING.core_settings(), field: min(value, 2**31 - 1)})


def test_the_finest_allowed_facets_build_every_wall_row_of_a_full_torus():
    config = ShieldConfig(
        safe_set="linear_braking", ring_facet_deg=_core.MIN_RING_FACET_DEG, tube_facets=_core.MAX_TUBE_FACETS
    )
    shield, coarse = CBFShield(config), CBFShield(LINEAR_BRAKING)
    state = next(s for s in safe_states(coarse, 40, seed=2) if s["route"][s["corridor"]].kind == TORUS)
    fine_rows = shield.filter(state["pos"], state["vel"], np.zeros(3), state["route"], state["corridor"]).rows
    coarse_rows = coarse.filter(
        state["pos"], state["vel"], np.zeros(3), state["route"], state["corridor"]
    ).rows
    assert fine_rows > coarse_rows


@pytest.mark.parametrize(
    "settings, field",
    [
        (dict(scenario=dataclasses.replace(DEFAULT_SCENARIO, v_max=DEFAULT_SCENARIO.a_max)), "v_max"),
        (dict(sensing_margin=5.0), "sensing_margin"),
    ],
)
def test_a_safe_set_speed_not_above_a_max_dt_is_refused_naming_the_field(settings, field):
    """v_cap <= a_max dt made the speed row's bound sqrt(v_cap^2 - a_max^2) NaN (and 0/0 at rest)."""
    with pytest.raises(ValueError, match=f"{field} is out of range: the speed of the safe set"):
        ShieldConfig(safe_set="linear_braking", **settings)


def test_a_safe_set_speed_just_above_a_max_is_accepted():
    scenario = dataclasses.replace(DEFAULT_SCENARIO, v_max=1.01 * DEFAULT_SCENARIO.a_max)
    assert ShieldConfig(scenario=scenario).v_cap == scenario.v_max


# ------------------------------------------------------------------ the binding
def core_settings() -> dict:
    return LINEAR_BRAKING.core_settings()


def test_an_uninitialised_core_shield_refuses_every_call():
    """It used to answer NOMINAL with all-zero settings."""
    bare = _core.Shield.__new__(_core.Shield)
    route = np.zeros((1, 20))
    with pytest.raises(RuntimeError, match="not initialised"):
        bare.filter(route, 0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros((0, 3)), np.zeros((0, 3)),
                    np.zeros(0, bool), None, True)  # fmt: skip
    with pytest.raises(RuntimeError, match="not initialised"):
        bare.derived  # noqa: B018


def test_a_failed_re_initialisation_leaves_no_settings_to_fly_with():
    core = _core.Shield(**core_settings())
    with pytest.raises(ValueError, match="tube_facets"):
        core.__init__(**{**core_settings(), "tube_facets": 2})
    with pytest.raises(RuntimeError, match="not initialised"):
        core.derived  # noqa: B018
    core.__init__(**core_settings())
    assert core.derived["v_cap"] == LINEAR_BRAKING.v_cap


def batch_arguments(env: CorridorEnv, shield: CBFShield, **override) -> list:
    """The arguments of _core.Shield.filter_batch as CBFShield.filter_batch builds them."""
    t = env.traffic()
    e_n, m_n = t.flying.shape
    args = dict(
        routes=pack_routes(t.route_arrays),
        n_corridors=t.route_arrays.n_corridors.astype(np.int64),
        pos=np.ascontiguousarray(t.pos),
        vel=np.ascontiguousarray(t.vel),
        accel_nominal=np.zeros((e_n, m_n, 3)),
        corridor=t.corridor.astype(np.int64),
        flying=t.flying.copy(),
        index=t.sensed_index.astype(np.int64),
        valid=t.sensed_valid.copy(),
        body_pos=np.ascontiguousarray(t.body_pos),
        body_vel=np.ascontiguousarray(t.body_vel),
        body_cooperative=t.body_is_uav.copy(),
        body_mobile=np.zeros(t.body_pos.shape[:2], bool),
        closed_form=True,
        accel=np.zeros((e_n, m_n, 3)),
        outcome=np.zeros((e_n, m_n), np.int8),
        sigma=np.zeros((e_n, m_n)),
        rows=np.zeros((e_n, m_n), np.int64),
    )
    args.update(override)
    return list(args.values())


def test_the_batched_binding_checks_corridor_indices_before_narrowing_them():
    """corridor = 2**32 used to be cast to int 0, a valid corridor."""
    env = CorridorEnv(num_envs=1, num_uavs=4, patterns=("ctc",))
    env.reset(seed=1)
    shield = CBFShield(LINEAR_BRAKING)
    corridor = env.corridor.astype(np.int64)
    e, m = (int(x[0]) for x in np.nonzero(env.flying))
    corridor[e, m] = 2**32
    with pytest.raises(ValueError, match=rf"corridor\[{e}, {m}\] = 4294967296: out of range"):
        shield._core.filter_batch(*batch_arguments(env, shield, corridor=corridor))


def test_the_batched_binding_takes_the_uav_count_from_the_shape_of_pos():
    env = CorridorEnv(num_envs=1, num_uavs=4, patterns=("ctc",))
    env.reset(seed=1)
    shield = CBFShield(LINEAR_BRAKING)
    pos = np.concatenate([env.traffic().pos.reshape(-1), [0.0]])  # 4 UAVs and a stray number (was taken)
    with pytest.raises(ValueError, match=r"pos: expected \(E, M, 3\)"):
        shield._core.filter_batch(*batch_arguments(env, shield, pos=pos))


def test_the_route_membership_binding_refuses_ragged_routes_and_points():
    shield = CBFShield(LINEAR_BRAKING)
    state = safe_states(shield, 1, seed=8)[0]
    route = np.ascontiguousarray(pack_routes(RouteArrays.stack([state["route"]]))[0]).reshape(-1)
    points = np.zeros(6)
    inside = np.zeros(2, bool)
    with pytest.raises(ValueError, match="route: expected rows of 20 numbers"):
        shield._core.inside_route(np.ascontiguousarray(route[:-1]), 0, points, inside)
    with pytest.raises(ValueError, match="points: expected rows of 3 numbers"):
        shield._core.inside_route(route, 0, np.zeros(7), inside)


def test_a_route_of_too_many_corridors_says_so():
    shield = CBFShield(LINEAR_BRAKING)
    huge = np.zeros(((1 << 20) + 1, 20))  # never written: calloc'd pages
    with pytest.raises(ValueError, match=r"a route of 1048577 corridors: at most 1048576"):
        shield._core.inside_route(huge, 0, np.zeros(3), np.zeros(1, bool))
