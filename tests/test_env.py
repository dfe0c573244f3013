import math

import numpy as np
import pytest

from corridor_safe import CorridorEnv
from corridor_safe.core.controllers import RandomController, ScriptedController
from corridor_safe.core.env import (
    ARRIVED,
    BREACHED,
    COLLIDED_NCFO,
    COLLIDED_UAV,
    FLYING,
    TIMED_OUT,
    release_spots,
)
from corridor_safe.core.geometry import Cylinder, Route, Torus
from corridor_safe.core.kinematics import integrate, policy_action_to_local_accel
from corridor_safe.core.scenario import DEFAULT_SCENARIO as S
from corridor_safe.runtime.evaluation import (
    NcfoHits,
    classify_ncfo_hits,
    evaluate_setting,
    ncfo_in_step_distances,
    run_batch,
)
from corridor_safe.shields import CBFShield

Z = np.array([0.0, 0.0, 1.0])


def straight_route(length=10.5):
    return Route([Cylinder([0, 0, length / 2], Z, length)])  # start plane z = 0, end plane z = length


def hand_env(n_uavs, n_ncfos=0, check="in_step", corridors=1):
    return CorridorEnv(
        num_envs=1,
        num_uavs=n_uavs,
        static_ncfos=n_ncfos,
        mobile_ncfos=0,
        patterns=("c" * corridors,),
        incident_check=check,
    )


def run(env, accel_fn, steps):
    results = []
    for _ in range(steps):
        results.append(env.step(accel_fn(env)))
        if results[-1].episode_done[0]:
            break
    return results


def zero(env):
    return np.zeros(env.pos.shape)


def test_release_grid_has_37_spots_0p6_apart_within_2m():
    spots = release_spots()
    assert spots.shape == (37, 2)
    assert np.all(np.linalg.norm(spots, axis=1) <= 2.0 + 1e-9)
    d = np.linalg.norm(spots[:, None] - spots[None], axis=-1) + np.eye(37) * 9
    assert d.min() == pytest.approx(0.6)


def test_straight_flight_arrives_at_the_predicted_step():
    env = hand_env(1)
    env.load_episode(0, straight_route(10.5), [[0.5, 0, 0]], [[0, 0, 1.0]])
    res = run(env, zero, 50)
    # Constant 1 m/s: z(t) = t passes the end plane z = 10.5 during step 11.
    assert len(res) == 11
    assert res[-1].event[0, 0] == ARRIVED and res[-1].terminated[0, 0]
    assert res[-1].reward[0, 0] == pytest.approx(S.reward_arrival + S.reward_step)
    assert all(r.reward[0, 0] == pytest.approx(S.reward_step) for r in res[:-1])
    assert res[-1].outcomes[0].travel_time[0] == pytest.approx(11.0)


def test_driven_outward_breaches_at_the_predicted_step():
    for check in ("in_step", "endpoint"):
        env = hand_env(1, check=check)
        env.load_episode(0, straight_route(30), [[0, 0, 5.0]])
        res = run(env, lambda e: np.tile([[[S.a_max, 0, 0]]], (1, 1, 1)), 20)
        # r(t) = 0.15 t^2 reaches the 2 m wall at t = 3.65 s: step 4.
        assert len(res) == 4
        assert res[-1].event[0, 0] == BREACHED
        assert res[-1].reward[0, 0] == pytest.approx(S.reward_breach + S.reward_step)


def test_backing_out_of_the_start_plane_is_a_breach():
    env = hand_env(1)
    env.load_episode(0, straight_route(), [[0, 0, 0.0]])
    res = run(env, lambda e: np.array([[[0, 0, -0.1]]]), 5)
    assert res[0].event[0, 0] == BREACHED


def test_crossing_between_step_ends_is_caught_in_step_only():
    situation = ([[-0.75, 0, 5], [0.75, 0, 5]], [[1.5, 0, 0], [-1.5, 0, 0]])
    env = hand_env(2)
    env.load_episode(0, straight_route(30), *situation)
    r = env.step(zero(env))
    assert list(r.event[0]) == [COLLIDED_UAV, COLLIDED_UAV]
    assert r.reward[0] == pytest.approx([S.reward_collision + S.reward_step] * 2)
    env = hand_env(2, check="endpoint")
    env.load_episode(0, straight_route(30), *situation)
    r = env.step(zero(env))
    assert list(r.event[0]) == [FLYING, FLYING]  # the paper's step-end rule misses it


def test_ncfo_collision_in_step_and_liability_penalty():
    env = hand_env(2, n_ncfos=1)
    # UAV 0 flies through an NCFO crossing its path; UAV 1 watches from 3 m away.
    env.load_episode(
        0,
        straight_route(30),
        [[0, 0, 5], [1.5, 0, 2.5]],
        [[0, 0, 1.5], [0, 0, 0]],
        ncfo_pos=[[0, -0.9, 5.75]],
        ncfo_vel=[[0, 1.8, 0]],
    )
    r = env.step(zero(env))
    assert r.event[0, 0] == COLLIDED_NCFO
    assert r.reward[0, 0] == pytest.approx(S.reward_collision + S.reward_step)
    assert r.event[0, 1] == FLYING
    assert r.reward[0, 1] == pytest.approx(S.reward_liability + S.reward_step)


def test_corridor_end_reward_and_handover():
    c = Cylinder([0, 0, 2.5], Z, 5.0)
    t = Torus([6, 0, 5], [0, 1, 0], 2.0, [6, 0, 11], math.pi / 2)
    route = Route([c, t])
    env = hand_env(1, corridors=2)
    env.load_episode(0, route, [[0, 0, 4.5]], [[0, 0, 1.0]])
    r = env.step(zero(env))
    assert env.corridor[0, 0] == 1
    assert r.reward[0, 0] == pytest.approx(S.reward_corridor_end + S.reward_step)


def test_speed_never_exceeds_v_max_and_truncation_is_separate():
    env = CorridorEnv(num_envs=8, num_uavs=6, patterns=("cttcttc",), static_ncfos=0, mobile_ncfos=0)
    env.reset(seed=3)
    ctrl = ScriptedController()
    rng = np.random.default_rng(0)
    steps = 0
    while env.flying.any() and steps < 600:
        a = ctrl(env) + rng.normal(scale=0.5, size=env.pos.shape)
        r = env.step(a)
        assert np.all(np.linalg.norm(env.vel, axis=-1) <= S.v_max + 1e-12)
        assert not np.any(r.terminated & r.truncated)
        steps += 1
    # A UAV that never moves is truncated at T_max, not terminated.
    env = hand_env(1)
    env.load_episode(0, straight_route(), [[0, 0, 1.0]])
    res = run(env, zero, 600)
    assert len(res) == S.t_max
    assert res[-1].truncated[0, 0] and not res[-1].terminated[0, 0]
    assert env.status[0, 0] == TIMED_OUT


def test_same_seed_same_episode_bit_for_bit_and_independent_of_batching():
    def trace(env, steps=60):
        ctrl = RandomController(seed=1)
        obs = [env.reset(seed=11)]
        for _ in range(steps):
            obs.append(env.step(ctrl(env) * 0.2).observation)
        return env.pos.copy(), env.status.copy(), obs

    kw = dict(num_envs=4, num_uavs=(4, 12), patterns=("ttctt", "tcttc", "cttct"), zeta=0.5)
    p1, s1, o1 = trace(CorridorEnv(**kw))
    p2, s2, o2 = trace(CorridorEnv(**kw))
    assert np.array_equal(p1, p2) and np.array_equal(s1, s2)
    for a, b in zip(o1, o2):
        for k in a.as_dict():
            assert np.array_equal(a.as_dict()[k], b.as_dict()[k])
    # Explicit episode seeds: an episode is the same alone or in a batch.
    seeds = [5, 6, 7]
    big = CorridorEnv(num_envs=3, num_uavs=12)
    big.reset(episode_seeds=seeds)
    small = CorridorEnv(num_envs=1, num_uavs=12)
    small.reset(episode_seeds=[6])
    assert np.array_equal(big.pos[1], small.pos[0])
    assert np.array_equal(big.ncfo_pos[1], small.ncfo_pos[0])
    ctrl = ScriptedController()
    for _ in range(40):
        big.step(ctrl(big))
        small.step(ctrl(small))
    assert np.array_equal(big.pos[1], small.pos[0])


def test_reset_places_uavs_on_free_spots_and_ncfos_in_or_near_corridors():
    env = CorridorEnv(num_envs=16, num_uavs=(4, 12), patterns=("ttctt", "cttcttc"))
    env.reset(seed=0)
    for e in range(16):
        n = int((env.status[e] == FLYING).sum())
        assert 4 <= n <= 12
        first = env.routes[e][0]
        p = env.pos[e, :n]
        assert np.all(first.contains(p))
        np.testing.assert_allclose(first.start_plane_distance(p), 1e-3, atol=1e-9)
        d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(n) * 9
        assert d.min() >= 0.6 - 1e-9
        route = env.routes[e]
        static = env.ncfo_pos[e, ~env.ncfo_mobile]
        assert all(any(c.contains(x) for c in route) for x in static)
        speeds = np.linalg.norm(env.ncfo_vel[e, env.ncfo_mobile], axis=-1)
        assert np.all((speeds >= 0.5) & (speeds <= 2.0))


def test_action_mapping_uses_all_three_components():
    u = np.array([[1.0, 0.5, 0.0], [1.0, 0.75, 0.0], [1.0, 0.75, 0.5], [0.5, 1.0, 0.3]])
    a = policy_action_to_local_accel(u)
    np.testing.assert_allclose(a[0], [0, 0, 0.3], atol=1e-12)  # theta = 0: +z
    np.testing.assert_allclose(a[1], [0.3, 0, 0], atol=1e-12)  # theta = pi/2, phi = 0: +x
    np.testing.assert_allclose(a[2], [0, 0.3, 0], atol=1e-12)  # phi = pi/2: +y
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), [0.3, 0.3, 0.3, 0.15], atol=1e-12)


def test_step_rejects_bad_accelerations():
    env = hand_env(1)
    env.load_episode(0, straight_route(), [[0, 0, 1.0]])
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((1, 2, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.full((1, 1, 3), np.nan))


def test_scripted_controller_flies_cttcttc_with_12_uavs():
    record = evaluate_setting(
        ScriptedController, "cttcttc", 12, episodes=50, seed=2026, static_ncfos=0, mobile_ncfos=0
    )
    assert record["arrival_rate"] >= 0.95, record


def test_an_ncfo_hit_is_attributed_to_the_ncfo_the_simulator_moved_into_the_uav():
    # A mobile NCFO ahead of the UAV reaches its waypoint within the step, so the simulator moves it only
    # 0.3 m (at 0.3 m/s over the step) and the UAV, at 1.5 m/s, runs into it.  At its constant 1.8 m/s it
    # would have stayed 0.9 m ahead, and a static object 0.6 m from the UAV's path would look closest.
    env = CorridorEnv(num_envs=1, num_uavs=1, static_ncfos=1, mobile_ncfos=1, patterns=("c",))
    env.load_episode(
        0,
        straight_route(30),
        [[0, 0, 5]],
        [[0, 0, 1.5]],
        ncfo_pos=[[0.6, 0, 5.75], [0, 0, 5.9]],
        ncfo_vel=[[0, 0, 0], [0, 0, 1.8]],
    )
    env.ncfo_waypoints[0, 1] = [0, 0, 6.2]
    assert np.allclose(env.ncfo_step_displacement()[0], [[0, 0, 0], [0, 0, 0.3]])
    before = (
        env.pos.copy(),
        env.vel.copy(),
        env.ncfo_pos.copy(),
        env.ncfo_step_displacement(),
        env.ncfo_vel.copy(),
    )
    accel = zero(env)
    result = env.step(accel)
    assert result.event[0, 0] == COLLIDED_NCFO
    distances = ncfo_in_step_distances(env, *before[:2], accel, *before[2:4], 0, 0)
    assert distances[1] <= S.collision_distance < distances[0]
    hits = NcfoHits()
    classify_ncfo_hits(
        env, *before[:2], accel, *before[2:], result.event, np.zeros((1, 1, 2), np.int64), hits
    )
    assert (hits.static, hits.mobile_avoidable + hits.mobile_unavoidable + hits.mobile_fast) == (0, 1)


def test_run_batch_reports_every_step_to_its_hook():
    steps = []
    outcomes, _, hits = run_batch(
        ScriptedController,
        [7, 8],
        CBFShield(),
        on_step=lambda env, step: steps.append((step, step.hits.static, env.flying.copy())),
        patterns=("ct",),
        num_uavs=3,
        static_ncfos=1,
        mobile_ncfos=1,
    )
    # One record per step until the longer episode ends, each with the state before the step, the
    # shielded command that was flown, and the hits counted so far.
    assert len(steps) == max(o.steps for o in outcomes)
    for (step, _, flying), (after, _, _) in zip(steps, steps[1:]):
        assert np.array_equal(step.accel, step.shielded.accel)
        pos_next, vel_next, _ = integrate(step.pos, step.vel, step.accel, S)
        assert np.allclose(after.pos[flying], pos_next[flying]) and np.allclose(
            after.vel[flying], vel_next[flying]
        )
    assert any(flying.any() for _, _, flying in steps[:-1])
    static = [s for _, s, _ in steps]
    assert static == sorted(static) and static[-1] == hits.static
