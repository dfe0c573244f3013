"""Named scenarios for the braking-path shield, flown step by step and checked with independent geometry
(core.geometry.span_and_wall on every corridor of the route, distances at 50 samples a step).

b-d fly the shipped scenarios of :mod:`corridor_safe.runtime.scenarios` (and must also meet their own
criteria); a. stays here: it flies on outside the tube, past the breach at which the simulator ends a
UAV, so it is no simulator scenario."""

from __future__ import annotations

import math

import numpy as np
import pytest

from corridor_safe import FlightObservation, SafePolicy, ScriptedActor
from corridor_safe.core.controllers import FullThrustController
from corridor_safe.core.geometry import Cylinder, Route
from corridor_safe.core.kinematics import clip_norm, integrate, positions_in_step
from corridor_safe.runtime.scenarios import HANDOVER_LANES, SCENARIOS, fly_scenario, named_scenario
from corridor_safe.shields import STATUSES, CBFShield
from tests.safety.helpers import inside

Z = np.array([0.0, 0.0, 1.0])
TAUS = np.linspace(0.0, 1.0, 51)
A_MAX, V_MAX, BODY = 0.3, 1.5, 0.2


def step_samples(pos, vel, accel):
    """(next pos, next vel, samples (51, 3)) of one step of the dynamics (command clipped to a_max)."""
    p1, v1, a_eff = integrate(pos, vel, clip_norm(np.asarray(accel, float), A_MAX))
    return p1, v1, positions_in_step(pos, vel, a_eff, TAUS)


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
def fly_handover(major: float, lane: str):
    """The shipped scenario ``handover_R{major}_{lane}`` (1 cm before the cylinder's end plane at 1.5 m/s
    along the tangent) under full thrust along the centre-line tangent (the adversarial nominal), each step
    checked with the independent geometry: (steps with the centre outside, steps with the body outside,
    shield statuses, the scenario's result)."""
    out = {"centre": 0, "body": 0}
    statuses = set()

    def check(env, step):
        route = env.routes[0]
        for m in np.flatnonzero(step.flying):
            *_, samples = step_samples(step.pos[m], step.vel[m], step.accel[m])
            out["centre"] += int(not inside(route, samples).all())
            out["body"] += int(not inside(route, samples, BODY).all())
            statuses.add(STATUSES[step.shielded.status[0, m]])

    scenario = named_scenario(f"handover_R{major:g}_{lane}")
    result = fly_scenario(scenario, FullThrustController(), on_step=check)
    return out["centre"], out["body"], sorted(statuses), result


@pytest.mark.parametrize("lane", list(HANDOVER_LANES))
@pytest.mark.parametrize("major", [5.0, 10.0], ids=["R5", "R10"])
def test_handover_onto_a_torus_at_v_max_keeps_the_body_inside(major, lane, request):
    """A UAV handed over from a cylinder onto an R = 5 m or R = 10 m quarter torus at v_max along the
    tangent, on each lane (0, +-0.75, +-1.5 m in the ring plane and out of it), under a full-thrust
    nominal.  Expected: neither the centre nor the body ever leaves the route (a scenario marked as a
    known failure is a strict xfail: it must keep failing until fixed)."""
    known = named_scenario(f"handover_R{major:g}_{lane}").known_failure
    if known is not None:
        request.applymarker(pytest.mark.xfail(strict=True, reason=known))
    centre_out, body_out, statuses, result = fly_handover(major, lane)
    assert (centre_out, body_out) == (0, 0) and result.passed, dict(
        centre_out_steps=centre_out, body_out_steps=body_out, statuses=statuses, result=result
    )


def test_no_named_scenario_is_a_known_failure():
    assert [s.name for s in SCENARIOS if s.known_failure] == []


# --------------------------------------------------------------------------- c. head-on
def along_velocity(vel):
    speed = np.linalg.norm(vel, axis=-1, keepdims=True)
    return np.where(speed > 1e-9, vel / np.maximum(speed, 1e-9) * A_MAX, 0.0)


def nearest_pair_distance(name: str, controller):
    """(closest in-step distance of the two UAVs of scenario ``name``, 50 samples a step, while both fly;
    the scenario's result)."""
    nearest = [math.inf]

    def check(env, step):
        if step.flying[:2].all():
            (_, _, s0), (_, _, s1) = (step_samples(step.pos[m], step.vel[m], step.accel[m]) for m in (0, 1))
            nearest[0] = min(nearest[0], float(np.linalg.norm(s0 - s1, axis=1).min()))

    result = fly_scenario(named_scenario(name), controller, on_step=check)
    return nearest[0], result


@pytest.mark.parametrize("name", ["head_on_5.99m_on_axis", "head_on_5.99m_offset_5cm"])
def test_head_on_from_sensing_range_in_one_batch(name):
    """Two UAVs in one tube fly at each other at 1.5 m/s each, first sensed at 5.99 m, both pressing on
    (nominal a_max along their velocity), shielded in one filter_batch.  Expected: their in-step distance
    (50 samples a step) stays above 0.4 m."""
    nearest, result = nearest_pair_distance(name, lambda env: along_velocity(env.vel))
    assert nearest > 0.4 and result.passed, (nearest, result)


def test_head_on_with_the_first_uavs_committed_step_passed_to_the_second():
    """The same encounter as two filter calls: the first UAV decides seeing the second's backup, the second
    sees the first's committed (flown) step.  Expected: no approach to 0.4 m."""
    env, shield = named_scenario("head_on_5.99m_offset_5cm").build(), CBFShield()
    route, pos, vel = env.routes[0], env.pos[0].copy(), env.vel[0].copy()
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
    leader, follower = (0, 1) if leader_first else (1, 0)

    def brake_and_push(env):
        nominal = np.zeros_like(env.pos)
        nominal[0, leader] = -along_velocity(env.vel[0, leader])
        nominal[0, follower] = [0, 0, A_MAX]
        return nominal

    name = f"follower_1m_{'leader' if leader_first else 'follower'}_decides_first"
    nearest, result = nearest_pair_distance(name, brake_and_push)
    assert nearest > 0.4 and result.passed, (nearest, result)
