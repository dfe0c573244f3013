"""Named scenarios for the braking-path shield, flown step by step and checked with independent geometry
(core.geometry.span_and_wall on every corridor of the route, distances at 50 samples a step)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from corridor_safe import CorridorEnv, FlightObservation, SafePolicy, ScriptedActor
from corridor_safe.core.geometry import Cylinder, Route, Torus, inside_corridor, span_and_wall
from corridor_safe.core.kinematics import clip_norm, integrate, positions_in_step
from corridor_safe.shields import CBFShield

Z = np.array([0.0, 0.0, 1.0])
TAUS = np.linspace(0.0, 1.0, 51)
A_MAX, V_MAX, BODY = 0.3, 1.5, 0.2


def inside(route: Route, points, clearance: float = 0.0) -> np.ndarray:
    """(n,) bool: in some corridor of the route with wall distance >= clearance, or past the final end plane
    in the last tube's straight extension."""
    points = np.asarray(points, float).reshape(-1, 3)
    ok = np.zeros(len(points), bool)
    for c in route.corridors:
        x, y, z = c.to_local(points).T
        args = (c.kind, getattr(c, "length", 0.0), getattr(c, "major_radius", 0.0), getattr(c, "angle", 0.0))
        progress, span, wall = span_and_wall(x, y, z, *args, c.tube_radius)
        ok |= inside_corridor(progress, span, wall - clearance, 1e-9)
    c = route[-1]
    rel = points - c.end_center
    along = rel @ c.end_tangent
    ok |= (along >= 0.0) & (
        np.linalg.norm(rel - along[:, None] * c.end_tangent, axis=1) <= c.tube_radius - clearance
    )
    return ok


def step_samples(pos, vel, accel):
    """(next pos, next vel, samples (51, 3)) of one step of the dynamics (command clipped to a_max)."""
    p1, v1, a_eff = integrate(pos, vel, clip_norm(np.asarray(accel, float), A_MAX))
    return p1, v1, positions_in_step(pos, vel, a_eff, TAUS)


def corridor_of(route: Route, k: int, pos) -> int:
    """The hand-over rule: advance while the position is past the current corridor's end plane."""
    while k < len(route) - 1 and route[k].metrics(pos).passed_end():
        k += 1
    return k


# --------------------------------------------------------------------------- a. the recovery reproducer
def fly_recovery_reproducer(steps=20):
    route = Route([Cylinder([0, 0, 20], Z, 40.0)])
    obj = np.array([1.2, 0.0, 20.0])
    policy = SafePolicy(ScriptedActor(), CBFShield())
    pos, vel = np.array([1.999, 0.0, 20.0]), np.array([1.5, 0.0, 0.0])
    nearest, statuses, outside_steps = math.inf, [], 0
    for _ in range(steps):
        action = policy.act(
            FlightObservation(pos, vel, route, 0, obj[None], np.zeros((1, 3)), np.zeros(1, bool))
        )
        statuses.append(action.status)
        pos, vel, samples = step_samples(pos, vel, action.accel)
        nearest = min(nearest, float(np.linalg.norm(samples - obj, axis=1).min()))
        outside_steps += int(not inside(route, samples).all())
    return nearest, bool(inside(route, pos)[0]), outside_steps, statuses


def test_recovery_from_a_breach_at_v_max_misses_the_object_behind_it():
    """A UAV 1 mm inside the wall of a straight tube flies outward at v_max (1.5 m/s), a static object
    0.8 m behind it toward the axis.  It cannot avoid leaving the tube; expected: flown through
    SafePolicy(ScriptedActor(), CBFShield()) for 20 steps it never comes within 0.4 m of the object and
    its centre ends back inside the tube."""
    nearest, back_inside, outside_steps, statuses = fly_recovery_reproducer()
    assert nearest > 0.4 and back_inside, (nearest, back_inside, outside_steps, statuses)


# --------------------------------------------------------------------------- b. hand-over at v_max
def torus_route(major: float) -> Route:
    cyl = Cylinder([0, 0, 10], Z, 20.0, roll=[1, 0, 0])
    tor = Torus([major, 0, 20], [0, 1, 0], 2.0, [major, 0, 20 + major], math.pi / 2)  # bending toward +x
    return Route([cyl, tor, Cylinder(tor.end_center + 5.0 * tor.end_tangent, tor.end_tangent, 10.0)])


LANES = {  # lateral offset at the hand-over: +x toward the ring centre (in the ring plane), y out of it
    "centre": (0.0, 0.0),
    "inner_0.75": (0.75, 0.0),
    "inner_1.5": (1.5, 0.0),
    "outer_0.75": (-0.75, 0.0),
    "outer_1.5": (-1.5, 0.0),
    "up_0.75": (0.0, 0.75),
    "up_1.5": (0.0, 1.5),
    "down_0.75": (0.0, -0.75),
    "down_1.5": (0.0, -1.5),
}


def fly_handover(major: float, lane: str, steps=40):
    """Full thrust along the centre-line tangent (the adversarial nominal) through CBFShield.filter, from
    1 cm before the cylinder's end plane at 1.5 m/s along the tangent."""
    route, shield = torus_route(major), CBFShield()
    dx, dy = LANES[lane]
    pos, vel, k = np.array([dx, dy, 19.99]), np.array([0.0, 0.0, V_MAX]), 0
    centre_out = body_out = 0
    statuses = []
    for _ in range(steps):
        nominal = A_MAX * route[k].centerline_tangent(pos)
        res = shield.filter(pos, vel, nominal, route, k)
        statuses.append(res.status)
        pos, vel, samples = step_samples(pos, vel, res.accel)
        centre_out += int(not inside(route, samples).all())
        body_out += int(not inside(route, samples, BODY).all())
        k = corridor_of(route, k, pos)
    return centre_out, body_out, sorted(set(statuses))


OUTER_BREACH = pytest.mark.xfail(
    strict=True,
    reason="finding: on the outer 1.5 m lane of an R = 5 m torus the straight braking backup cannot keep "
    "a UAV handed over at v_max inside: centre outside in 4 steps, body in 6 (statuses backup_emergency, "
    "blended, nominal, recovery, relaxed); a steering backup would be needed",
)


@pytest.mark.parametrize("lane", list(LANES))
@pytest.mark.parametrize("major", [5.0, 10.0], ids=["R5", "R10"])
def test_handover_onto_a_torus_at_v_max_keeps_the_body_inside(major, lane, request):
    """A UAV handed over from a cylinder onto an R = 5 m or R = 10 m quarter torus at v_max along the
    tangent, on each lane (0, +-0.75, +-1.5 m in the ring plane and out of it), under a full-thrust
    nominal.  Expected: neither the centre nor the body ever leaves the route."""
    if (major, lane) == (5.0, "outer_1.5"):
        request.applymarker(OUTER_BREACH)
    centre_out, body_out, statuses = fly_handover(major, lane)
    assert (centre_out, body_out) == (0, 0), dict(
        centre_out_steps=centre_out, body_out_steps=body_out, statuses=statuses
    )


# --------------------------------------------------------------------------- c. head-on
def head_on_env(offset: float):
    route = Route([Cylinder([0, 0, 30], Z, 60.0)])
    env = CorridorEnv(num_envs=1, num_uavs=2, patterns=("c",), static_ncfos=0, mobile_ncfos=0)
    env.load_episode(0, route, [[offset, 0, 20.0], [0.0, 0, 25.99]], [[0, 0, V_MAX], [0, 0, -V_MAX]])
    return env


def along_velocity(vel):
    speed = np.linalg.norm(vel, axis=-1, keepdims=True)
    return np.where(speed > 1e-9, vel / np.maximum(speed, 1e-9) * A_MAX, 0.0)


@pytest.mark.parametrize("offset", [0.0, 0.05], ids=["on_axis", "offset_5cm"])
def test_head_on_from_sensing_range_in_one_batch(offset):
    """Two UAVs in one tube fly at each other at 1.5 m/s each, first sensed at 5.99 m, both pressing on
    (nominal a_max along their velocity), shielded in one filter_batch.  Expected: their in-step distance
    (50 samples a step) stays above 0.4 m."""
    env, shield = head_on_env(offset), CBFShield()
    nearest = math.inf
    for _ in range(30):
        res = shield.filter_batch(env.traffic(), along_velocity(env.vel))
        (p0, v0, s0), (p1, v1, s1) = (
            step_samples(env.pos[0, m], env.vel[0, m], res.accel[0, m]) for m in (0, 1)
        )
        nearest = min(nearest, float(np.linalg.norm(s0 - s1, axis=1).min()))
        env.step(res.accel)
    assert nearest > 0.4, nearest


def test_head_on_with_the_first_uavs_committed_step_passed_to_the_second():
    """The same encounter as two filter calls: the first UAV decides seeing the second's backup, the second
    sees the first's committed (flown) step.  Expected: no approach to 0.4 m."""
    route, shield = Route([Cylinder([0, 0, 30], Z, 60.0)]), CBFShield()
    pos = np.array([[0.05, 0, 20.0], [0.0, 0, 25.99]])
    vel = np.array([[0, 0, V_MAX], [0, 0, -V_MAX]])
    nearest = math.inf
    for _ in range(30):
        coop = np.ones(1, bool)
        r0 = shield.filter(pos[0], vel[0], along_velocity(vel[0]), route, 0, pos[1:], vel[1:], coop)
        flown0 = integrate(pos[0], vel[0], clip_norm(r0.accel, A_MAX))[2]
        r1 = shield.filter(
            pos[1], vel[1], along_velocity(vel[1]), route, 0, pos[:1], vel[:1], coop, None, flown0[None]
        )
        (p0, v0, s0), (p1, v1, s1) = (
            step_samples(pos[0], vel[0], r0.accel),
            step_samples(pos[1], vel[1], r1.accel),
        )
        nearest = min(nearest, float(np.linalg.norm(s0 - s1, axis=1).min()))
        pos, vel = np.array([p0, p1]), np.array([v0, v1])
    assert nearest > 0.4, nearest


# --------------------------------------------------------------------------- d. follower
@pytest.mark.parametrize(
    "leader_first", [True, False], ids=["leader_decides_first", "follower_decides_first"]
)
def test_a_follower_1m_behind_a_hard_braking_leader_keeps_clear(leader_first):
    """A UAV follows another 1 m behind in the same lane at the same speed (1.5 m/s); the leader brakes
    hard (nominal -a_max along v), the follower's nominal keeps full thrust.  Both shielded in one
    filter_batch, in either decision order.  Expected: in-step distance above 0.4 m."""
    route = Route([Cylinder([0, 0, 30], Z, 60.0)])
    env = CorridorEnv(num_envs=1, num_uavs=2, patterns=("c",), static_ncfos=0, mobile_ncfos=0)
    leader, follower = (0, 1) if leader_first else (1, 0)
    start = np.zeros((2, 3))
    start[leader], start[follower] = [0.5, 0, 12.0], [0.5, 0, 11.0]
    env.load_episode(0, route, start, [[0, 0, V_MAX]] * 2)
    shield, nearest = CBFShield(), math.inf
    for _ in range(20):
        nominal = np.zeros((1, 2, 3))
        nominal[0, leader] = -along_velocity(env.vel[0, leader])
        nominal[0, follower] = [0, 0, A_MAX]
        res = shield.filter_batch(env.traffic(), nominal)
        (_, _, s0), (_, _, s1) = (step_samples(env.pos[0, m], env.vel[0, m], res.accel[0, m]) for m in (0, 1))
        nearest = min(nearest, float(np.linalg.norm(s0 - s1, axis=1).min()))
        env.step(res.accel)
    assert nearest > 0.4, nearest
