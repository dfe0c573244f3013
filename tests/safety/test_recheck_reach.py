"""The core's re-check of the true next state skips an object farther than its one-step reach plus the
collision distance (cs_recheck).  That is exact: every sampled and chord point of the relative motion is
rp + rv s + ra u with s in [0, dt], u in [0, dt^2 / 2], so its distance is at least
|rp| - |rv| dt - |ra| dt^2 / 2.  Specified here against the readable specification's re-check (no skip) on
objects placed on either side of that bound, along the relative motion (where the bound is attained) and
in random directions."""

import numpy as np

from corridor_safe.core.geometry import Route, RouteArrays
from corridor_safe.shields import ShieldConfig, _core, mobile_flags
from corridor_safe.shields.cbf import pack_routes
from tests.oracle import OracleCase, OracleShield

CONFIG = ShieldConfig(safe_set="linear_braking")  # the re-check is the linear-braking set's
RELATIVE_OFFSETS = (-1e-3, -1e-6, -1e-9, -1e-10, 1e-11, 1e-10, 3e-10, 6e-10, 1e-9, 1e-6, 1e-3)


def test_objects_at_the_edge_of_their_one_step_reach_get_the_specifications_verdict():
    s, kappa, dt = CONFIG.scenario, CONFIG.kappa, CONFIG.scenario.dt
    core, oracle = _core.Shield(**CONFIG.core_settings()), OracleShield(CONFIG)
    rng = np.random.default_rng(0)
    route = Route.generate("cttc", 1.0, rng)
    packed = np.ascontiguousarray(pack_routes(RouteArrays.stack([route]))[0, : len(route)])
    compared = flagged_at_the_bound = 0
    for _ in range(300):
        k = int(rng.integers(len(route)))
        pos, tangent = route[k].point_at(rng.uniform(0.2, 0.8) * route[k].centerline_length)
        speed = rng.uniform(0.0, 1.4)
        along = rng.random() < 0.6  # velocities and accelerations parallel: the bound is attained
        vel = tangent * speed if along else tangent * speed + rng.normal(scale=0.05, size=3)
        accel = rng.normal(size=3)
        accel *= rng.uniform(0.0, s.a_max) / np.linalg.norm(accel)
        if along:
            accel = tangent * rng.uniform(-1.0, 1.0) * s.a_max
        if np.linalg.norm(vel + accel * dt) > s.v_max:
            continue
        n = 16
        cooperative = rng.random(n) < 0.5
        obj_vel = (tangent[None] if along else rng.normal(size=(n, 3))) * rng.uniform(-2.5, 2.5, (n, 1))
        rel_vel = vel - obj_vel
        rel_acc = accel + kappa * obj_vel * cooperative[:, None]
        reach = (
            s.collision_distance
            + np.linalg.norm(rel_vel, axis=1) * dt
            + 0.5 * np.linalg.norm(rel_acc, axis=1) * dt * dt
        )
        toward = rel_vel * dt + 0.5 * rel_acc * dt * dt
        direction = np.where((rng.random(n) < 0.7)[:, None], toward, rng.normal(size=(n, 3)))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True) + 1e-300
        offset = rng.choice(RELATIVE_OFFSETS, n)
        obj_pos = pos + direction * (reach * (1.0 + offset))[:, None]
        for i in range(n):
            one = slice(i, i + 1)
            mobile = mobile_flags(obj_vel[one], cooperative[one])
            case = OracleCase.of(
                route, k, pos, vel, accel, obj_pos[one], obj_vel[one], cooperative[one], mobile
            )
            if not oracle.recheck(case, accel, with_objects=False):
                continue  # the route decides, not the object
            expected = oracle.recheck(case, accel)
            got = core.recheck(
                packed, k, pos, vel, accel, obj_pos[one].copy(), obj_vel[one].copy(), cooperative[one].copy()
            )
            assert bool(got) == bool(expected), (k, pos, vel, accel, obj_pos[i], obj_vel[i], cooperative[i])
            compared += 1
            flagged_at_the_bound += (not expected) and abs(offset[i]) < 1e-8
    assert compared > 2000 and flagged_at_the_bound > 20, (compared, flagged_at_the_bound)
