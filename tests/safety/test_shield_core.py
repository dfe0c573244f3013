"""The C shield core (through CBFShield) against the readable specification in tests/oracle: the same
statuses, row counts and commands on simulated views and random safe states; settings with many facets
and faces; the batched entry against the per-UAV one; settings validation; the shipped sources."""

from importlib import resources

import numpy as np
import pytest

from corridor_safe.core.controllers import ScriptedController
from corridor_safe.core.env import CorridorEnv
from corridor_safe.runtime.bench import record_views
from corridor_safe.shields import STATUSES, CBFShield, ShieldConfig
from tests.oracle import LINEAR_BRAKING, OracleCase, OracleShield
from tests.safety.helpers import NOMINALS, filter_one_uav, nominal, random_safe_state

ITERATIVE_TOL = 1e-9  # m/s^2: the same OSQP set-up on rows equal to rounding


def agree(shield: CBFShield, oracle: OracleShield, case: OracleCase) -> str:
    got = shield.filter(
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
    want = oracle.filter(case)
    assert (got.status, got.rows) == (want.status, want.rows), (got, want)
    assert np.max(np.abs(got.accel - want.accel)) <= ITERATIVE_TOL, (got, want)
    assert abs(got.slack - want.slack) <= ITERATIVE_TOL, (got, want)
    return got.status


def view_case(v: dict) -> OracleCase:
    return OracleCase.of(
        v["route"],
        v["corridor"],
        v["pos"],
        v["vel"],
        v["a_nom"],
        v["obj_pos"],
        v["obj_vel"],
        v["coop"],
        v["mobile"],
    )


@pytest.mark.parametrize("objects", [0, 6, 20])
def test_the_core_agrees_with_the_specification_on_simulated_views(objects):
    shield, oracle = CBFShield(LINEAR_BRAKING), OracleShield()
    statuses = [agree(shield, oracle, view_case(v)) for v in record_views(objects, 400, seed=1)]
    assert statuses.count("solved_closed_form") >= 200


def test_the_core_agrees_with_the_specification_on_random_safe_states_and_adversarial_nominals():
    """Cylinders and tori of every allowed size, neighbours and static objects, mobile objects too."""
    shield, oracle = CBFShield(LINEAR_BRAKING), OracleShield()
    rng = np.random.default_rng(7)
    statuses = []
    for i in range(1500):
        state = random_safe_state(shield, rng, max_objects=4)
        mobile = (rng.uniform(size=len(state["coop"])) < 0.3) & ~state["coop"]
        obj_vel = np.where(mobile[:, None], rng.normal(size=(len(mobile), 3)), state["obj_vel"])
        case = OracleCase.of(
            state["route"],
            state["corridor"],
            state["pos"],
            state["vel"],
            nominal(NOMINALS[i % len(NOMINALS)], state, rng),
            state["obj_pos"],
            obj_vel,
            state["coop"],
            mobile,
        )
        statuses.append(agree(shield, oracle, case))
    assert statuses.count("solved_closed_form") >= 500 and statuses.count("nominal") >= 50


@pytest.mark.parametrize("settings", [dict(tube_facets=129), dict(tube_facets=5, accel_faces=26)])
def test_settings_with_many_facets_or_faces_work_and_agree(settings):
    """No fixed cap: 129 tube facets (more than 64) and the 26-face polytope agree with the specification."""
    config = ShieldConfig(safe_set="linear_braking", **settings)
    shield, oracle = CBFShield(config), OracleShield(config)
    for v in record_views(6, 150, seed=2):
        agree(shield, oracle, view_case(v))


def test_the_batched_entry_gives_what_the_per_uav_entry_gives():
    env = CorridorEnv(num_envs=3, num_uavs=12, patterns=("cttcttc",))
    env.reset(seed=11)
    shield, controller = CBFShield(LINEAR_BRAKING), ScriptedController()
    seen = set()
    for _ in range(40):
        a_nom = controller(env)
        traffic = env.traffic()
        batch = shield.filter_batch(traffic, a_nom)
        for e, m in zip(*np.nonzero(env.flying)):
            one = filter_one_uav(shield, env, traffic, a_nom, e, m)
            assert STATUSES[batch.status[e, m]] == one.status
            # (bitwise where the core answers; an OSQP answer repeats to rounding only)
            tol = 0.0 if one.status in ("nominal", "solved_closed_form", "recovery") else ITERATIVE_TOL
            assert (
                np.max(np.abs(batch.accel[e, m] - one.accel)) <= tol
                and abs(batch.slack[e, m] - one.slack) <= tol
            )
            assert batch.intervened[e, m] == one.intervened and batch.backup[e, m] == one.backup
            seen.add(one.status)
        assert (batch.status[~env.flying] == -1).all()
        assert sum(batch.counts.values()) == env.flying.sum()
        env.step(batch.accel)
    assert {"nominal", "solved_closed_form"} <= seen


def test_non_contiguous_inputs_are_copied_not_refused():
    shield = CBFShield(LINEAR_BRAKING)
    state = random_safe_state(shield, np.random.default_rng(3), max_objects=3)
    wide = np.zeros((len(state["obj_pos"]), 6))
    wide[:, ::2] = state["obj_pos"]
    args = (state["pos"], state["vel"], np.array([0.3, 0.0, 0.0]), state["route"], state["corridor"])
    a = shield.filter(*args, wide[:, ::2], state["obj_vel"], state["coop"])
    b = shield.filter(*args, state["obj_pos"], state["obj_vel"], state["coop"])
    assert np.array_equal(a.accel, b.accel) and a.status == b.status


@pytest.mark.parametrize(
    "field, value",
    [
        ("tube_facets", 2),
        ("tube_facets", 16.0),
        ("accel_faces", 20),
        ("wall_margin", -0.1),
        ("wall_margin", 2.5),
        ("ring_facet_deg", 0.0),
        ("slack_weight", float("nan")),
        ("accept_tol", -1e-6),
        ("sensing_margin", 6.0),
        ("sensing_guarantee", 1),
    ],
)
def test_shield_config_names_the_field_it_refuses(field, value):
    with pytest.raises(ValueError, match=field):
        ShieldConfig(**{field: value})


def test_the_package_ships_the_core_header_and_source():
    """Flight software gets the plain C99 core from the installed package (no Python headers in it)."""
    core = resources.files("corridor_safe.shields") / "core"
    header = (core / "corridor_shield.h").read_text()
    source = (core / "corridor_shield.c").read_text()
    assert "int cs_filter(" in header and "cs_settings" in header
    assert "Python.h" not in header + source
