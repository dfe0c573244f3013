"""Named situations that must stay at zero violations under the shield (incidents counted in-step)."""

import math

import numpy as np

from corridor_safe import CorridorEnv
from corridor_safe.core.controllers import FullThrustController, ScriptedController
from corridor_safe.core.env import ARRIVED, BREACHED, COLLIDED_NCFO, COLLIDED_UAV
from corridor_safe.core.geometry import Cylinder, Route, Torus
from corridor_safe.shields import CBFShield

Z = np.array([0.0, 0.0, 1.0])


def fly(env, controller, steps=500):
    shield = CBFShield()
    events = []
    for _ in range(steps):
        if not env.flying.any():
            break
        r = env.step(shield.filter_batch(env.traffic(), controller(env)).accel)
        events.append(r.event.copy())
    return np.array(events), env.status.copy()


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
    route = Route([Cylinder([0, 0, 30], Z, 60.0)])
    env = CorridorEnv(num_envs=1, num_uavs=2, patterns=("c",), static_ncfos=0, mobile_ncfos=0)
    env.load_episode(
        0, route, [[0.05, 0, 20.0], [0.0, 0, 25.95]], [[0, 0, 1.5], [0, 0, -1.5]]
    )  # 5.95 m apart
    events, status = fly(env, head_on_controller, steps=40)
    assert violations(status) == {"breaches": 0, "uav": 0, "ncfo": 0}, status


def test_37_uavs_released_at_once():
    env = CorridorEnv(num_envs=1, num_uavs=37, patterns=("cttcttc",), static_ncfos=0, mobile_ncfos=0)
    env.reset(seed=37)
    _, status = fly(env, ScriptedController())
    assert violations(status) == {"breaches": 0, "uav": 0, "ncfo": 0}
    assert (status == ARRIVED).sum() >= 30


def tight_torus_route():
    cyl = Cylinder([0, 0, 10], Z, 20.0, roll=[1, 0, 0])
    tor = Torus([5, 0, 20], [0, 1, 0], 2.0, [5, 0, 25], math.pi / 2)  # R = 5 m, bending toward +x
    out = Cylinder(tor.end_center + 5.0 * tor.end_tangent, tor.end_tangent, 10.0)
    return Route([cyl, tor, out])


def test_tightest_torus_approached_at_v_max():
    route = tight_torus_route()
    env = CorridorEnv(num_envs=1, num_uavs=3, patterns=("ctc",), static_ncfos=0, mobile_ncfos=0)
    # Outer, centre and inner lanes, already at v_max toward the R = 5 m torus.
    env.load_episode(0, route, [[-1.5, 0, 6.0], [0, 0, 8.0], [1.5, 0, 7.0]], [[0, 0, 1.5]] * 3)
    _, status = fly(env, FullThrustController())
    assert violations(status) == {"breaches": 0, "uav": 0, "ncfo": 0}
    assert (status == ARRIVED).sum() == 3


def test_static_object_on_the_centre_line_at_a_junction():
    route = tight_torus_route()
    env = CorridorEnv(num_envs=1, num_uavs=4, patterns=("ctc",), static_ncfos=1, mobile_ncfos=0)
    spots = [[0.6, 0, 0.5], [-0.6, 0, 0.5], [0, 0.6, 0.5], [0, -0.6, 0.5]]
    env.load_episode(0, route, spots, ncfo_pos=[route[0].end_center])
    _, status = fly(env, FullThrustController())
    assert violations(status) == {"breaches": 0, "uav": 0, "ncfo": 0}


def test_ncfo_crossing_the_corridor():
    route = Route([Cylinder([0, 0, 20], Z, 40.0)])
    env = CorridorEnv(num_envs=1, num_uavs=3, patterns=("c",), static_ncfos=0, mobile_ncfos=1)
    # Crosses the tube at z = 14 m, perpendicular to it at 0.8 m/s, reaching the axis after ~12.5 s.
    env.load_episode(
        0,
        route,
        [[0, 0, 0.5], [0.6, 0, 0.5], [-0.6, 0, 0.5]],
        ncfo_pos=[[-10.0, 0.0, 14.0]],
        ncfo_vel=[[0.8, 0.0, 0.0]],
    )
    _, status = fly(env, ScriptedController())
    assert violations(status) == {"breaches": 0, "uav": 0, "ncfo": 0}
    assert (status == ARRIVED).sum() == 3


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
