"""One-step invariance of the shield's safe set, property-based: zero failures over >= 10,000 samples."""

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from corridor_safe.shields import CBFShield
from tests.oracle import LINEAR_BRAKING
from tests.safety.helpers import NOMINALS, nominal, random_safe_state, step_checks

SHIELD = CBFShield(LINEAR_BRAKING)


def shielded_step(state, kind, rng):
    a_nom = nominal(kind, state, rng)
    res = SHIELD.filter(
        state["pos"],
        state["vel"],
        a_nom,
        state["route"],
        state["corridor"],
        state["obj_pos"],
        state["obj_vel"],
        state["coop"],
        np.zeros(len(state["coop"]), bool),
    )
    # Each cooperative neighbour runs the same shield on what it senses (this UAV and the others).
    obj_accel = np.zeros_like(state["obj_vel"])
    for j in np.flatnonzero(state["coop"]):
        others = [i for i in range(len(state["coop"])) if i != j]
        o_pos = np.vstack([state["pos"][None], state["obj_pos"][others]])
        o_vel = np.vstack([state["vel"][None], state["obj_vel"][others]])
        o_coop = np.concatenate([[True], state["coop"][others]])
        r = SHIELD.filter(
            state["obj_pos"][j],
            state["obj_vel"][j],
            nominal("random", state, rng),
            state["route"],
            state["corridor"],
            o_pos,
            o_vel,
            o_coop,
            np.zeros(len(o_coop), bool),
        )
        obj_accel[j] = r.accel
    return res, obj_accel


def neighbours_safe(state) -> bool:
    """Every cooperative neighbour in its own safe set w.r.t. what it senses (this UAV and the others): the
    pair rows hold each UAV to its half only when both start safe (shields/cbf.py)."""
    for j in np.flatnonzero(state["coop"]):
        others = [i for i in range(len(state["coop"])) if i != j]
        o_pos = np.vstack([state["pos"][None], state["obj_pos"][others]])
        o_vel = np.vstack([state["vel"][None], state["obj_vel"][others]])
        o_coop = np.concatenate([[True], state["coop"][others]])
        if not SHIELD.state_is_safe(
            state["obj_pos"][j],
            state["obj_vel"][j],
            state["ra"],
            0,
            state["corridor"],
            o_pos,
            o_vel,
            o_coop,
            np.zeros(len(o_coop), bool),
        ):
            return False
    return True


@pytest.mark.parametrize("max_objects", [0, 3], ids=["alone", "with_neighbours_and_static_objects"])
@settings(
    max_examples=5000,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(NOMINALS))
def test_one_step_invariance(max_objects, seed, kind):
    """5,000 examples per case, 10,000 in all: a safe state whose cooperative neighbours are safe too has a
    safe shielded successor."""
    rng = np.random.default_rng(seed)
    state = random_safe_state(SHIELD, rng, max_objects=max_objects)
    assume(neighbours_safe(state))
    res, obj_accel = shielded_step(state, kind, rng)
    problems = step_checks(SHIELD, state, res.accel, obj_accel)
    assert not problems, (res.status, problems)


def test_a_neighbour_outside_its_safe_set_voids_the_pair_guarantee():
    """Found by the test above before it required safe neighbours (seed 45711): this UAV is safe, its
    cooperative neighbour is not (w.r.t. a static object it senses), so the neighbour's QP relaxes its object
    rows and does not hold its half of the pair row: the pair ends 0.439 m apart, under D = 0.45 m (the
    successor is outside the safe set), though not in collision."""
    rng = np.random.default_rng(45711)
    state = random_safe_state(SHIELD, rng, max_objects=3)
    assert not neighbours_safe(state)
    res, obj_accel = shielded_step(state, "random", rng)
    problems = step_checks(SHIELD, state, res.accel, obj_accel)
    assert problems == ["successor outside the safe set"]


@settings(max_examples=2000, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(NOMINALS))
def test_an_object_first_sensed_after_a_step_is_clear_of_the_new_stop_segment(seed, kind):
    """The sensing horizon: a static object just beyond the sensing radius (unseen by the shield) in any
    direction, most often ahead; after one shielded step it is sensed, and the new state must already be
    in the safe set with respect to it (its relative stop segment at least D away)."""
    rng = np.random.default_rng(seed)
    state = random_safe_state(SHIELD, rng, max_objects=0)
    cfg = SHIELD.config
    pos, vel = state["pos"], state["vel"]
    ahead = vel / max(np.linalg.norm(vel), 1e-9) if rng.uniform() < 0.7 else rng.normal(size=3)
    ahead = ahead + rng.normal(scale=0.2, size=3)
    ahead /= max(np.linalg.norm(ahead), 1e-9)
    obstacle = pos + ahead * (cfg.scenario.sensing_radius + 1e-6)
    res, _ = shielded_step(state, kind, rng)  # no objects sensed yet
    p1 = pos + vel * cfg.scenario.dt + 0.5 * res.accel * cfg.scenario.dt**2
    v1 = vel + res.accel * cfg.scenario.dt
    sensed = np.linalg.norm(obstacle - p1) <= cfg.scenario.sensing_radius
    rel_start, rel_end = p1 - obstacle, p1 - obstacle + cfg.t_stop * v1
    w = rel_end - rel_start
    t = np.clip(-(rel_start @ w) / max(w @ w, 1e-300), 0.0, 1.0)
    clearance = float(np.linalg.norm(rel_start + t * w))
    assert not sensed or clearance >= cfg.collision_distance - 1e-9, (clearance, res.status)
