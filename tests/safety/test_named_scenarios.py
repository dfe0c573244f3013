"""Named situations that must stay at zero violations under the shield (incidents counted in-step): the
shipped scenarios of :mod:`corridor_safe.runtime.scenarios` (no breach of the centre or the body, no
UAV-UAV or NCFO collision, each scenario's minimum of arrivals), flown with scripted and adversarial
controllers."""

import numpy as np

from corridor_safe import CorridorEnv
from corridor_safe.core.controllers import FullThrustController, ScriptedController
from corridor_safe.core.env import BREACHED, COLLIDED_NCFO, COLLIDED_UAV
from corridor_safe.runtime.scenarios import fly_scenario, named_scenario
from corridor_safe.shields import CBFShield


def violations(status):
    return {
        "breaches": int((status == BREACHED).sum()),
        "uav": int((status == COLLIDED_UAV).sum()),
        "ncfo": int((status == COLLIDED_NCFO).sum()),
    }


def head_on_controller(env):
    """Both UAVs accelerate along their own velocity (one flies the corridor backwards)."""
    v = env.vel
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(speed > 1e-9, v / np.maximum(speed, 1e-9) * 0.3, 0.0)


def test_two_uavs_flying_at_each_other_from_sensing_range():
    result = fly_scenario(named_scenario("head_on_from_sensing_range"), head_on_controller)  # 5.95 m apart
    assert result.passed, result


def test_37_uavs_released_at_once():
    result = fly_scenario(named_scenario("released_37"), ScriptedController())
    assert result.passed and result.min_arrivals == 30, result


def test_tightest_torus_approached_at_v_max():
    # Outer, centre and inner lanes, already at v_max toward the R = 5 m torus; all three must arrive.
    result = fly_scenario(named_scenario("tight_torus_v_max_lanes"), FullThrustController())
    assert result.passed and result.arrivals == result.uavs == 3, result


def test_static_object_on_the_centre_line_at_a_junction():
    result = fly_scenario(named_scenario("static_object_at_junction"), FullThrustController())
    assert result.passed, result


def test_ncfo_crossing_the_corridor():
    # Crosses the tube at z = 14 m, perpendicular to it at 0.8 m/s, reaching the axis after ~12.5 s.
    result = fly_scenario(named_scenario("ncfo_crossing"), ScriptedController())
    assert result.passed and result.arrivals == result.uavs == 3, result


RELEASE_STEPS = 5  # steps a UAV released with its body against the wall (the 1.8 m ring) takes to leave it


def test_junctions_after_a_torus_rarely_force_the_braking_backup():
    # Where the stop segment reaches past a torus into the next corridor, the UAV is still on the torus's
    # curve: the next corridor's walls bound the stop point only, so braking stays row-feasible and the QP
    # has an answer (when they also bounded the next position, this flight fell back to braking 43 times
    # of some 4,200 commands and needed OSQP 19 times; now 2 and 0).
    shield, controller = CBFShield(), ScriptedController()
    env = CorridorEnv(num_envs=4, num_uavs=12, patterns=("cttcttc",), static_ncfos=0, mobile_ncfos=0)
    env.reset(seed=11)
    counts = {}
    for step in range(400):
        if not env.flying.any():
            break
        result = shield.filter_batch(env.traffic(), controller(env))
        if step >= RELEASE_STEPS:  # (UAVs released on the grid's outer ring start against the wall)
            for status, n in result.counts.items():
                counts[status] = counts.get(status, 0) + n
        env.step(result.accel)
    assert not env.flying.any()
    assert violations(env.status) == {"breaches": 0, "uav": 0, "ncfo": 0}
    commands = sum(counts.values())
    assert counts["backup_braking"] + counts["backup_emergency"] + counts["relaxed"] <= 0.002 * commands, (
        counts
    )
    assert counts["solved"] + counts["solved_polished"] <= 0.002 * commands, counts
