"""Tests of the PettingZoo parallel facade :mod:`corridor_safe.core.parallel`."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from pettingzoo.test import parallel_api_test, parallel_seed_test

from corridor_safe.core.env import CorridorEnv
from corridor_safe.core.parallel import CorridorParallelEnv, parallel_env
from corridor_safe.core.scenario import DEFAULT_SCENARIO

SMALL = dict(num_uavs=4)
SHORT = dict(num_uavs=4, scenario=DEFAULT_SCENARIO.with_(t_max=40))


def run_episode(
    env: CorridorParallelEnv, seed: int, action_seed: int, forward: bool = False, max_steps: int = 1000
):
    """Play one episode with random actions from a local RNG; returns the per-step records.

    ``forward`` keeps theta near 0 (u1 in [0.4, 0.6]) so the UAVs fly on along the corridor for longer.
    """
    rng = np.random.default_rng(action_seed)
    low, high = (np.array([0.0, 0.4, 0.0]), np.array([1.0, 0.6, 1.0])) if forward else (0.0, 1.0)
    obs, infos = env.reset(seed=seed)
    records = [(obs, infos)]
    for _ in range(max_steps):
        if not env.agents:
            break
        actions = {a: rng.uniform(low, high, size=3).astype(np.float32) for a in env.agents}
        records.append(env.step(actions))
    return records


def test_parallel_api():
    parallel_api_test(parallel_env(**SMALL), num_cycles=200)


def test_parallel_api_with_truncation():
    parallel_api_test(parallel_env(**SHORT), num_cycles=100)


def test_parallel_seed():
    parallel_seed_test(lambda: parallel_env(**SMALL), num_cycles=100)


def test_metadata_and_agents():
    env = parallel_env(**SMALL)
    assert env.metadata["name"] == "corridor_safe_v0"
    assert env.render_mode is None
    assert env.possible_agents == ["uav_0", "uav_1", "uav_2", "uav_3"]
    # K = other UAVs + every NCFO (default scenario: 4 static + 3 mobile).
    assert env.object_capacity == 3 + DEFAULT_SCENARIO.static_ncfos + DEFAULT_SCENARIO.mobile_ncfos


def test_agents_shrink_and_possible_agents_fixed():
    env = parallel_env(**SHORT)
    possible = list(env.possible_agents)
    obs, infos = env.reset(seed=3)
    assert env.agents == possible and set(obs) == set(infos) == set(possible)
    rng = np.random.default_rng(0)
    done_ever: set[str] = set()
    while env.agents:
        before = list(env.agents)
        actions = {a: rng.uniform(size=3) for a in before}
        obs, rew, term, trunc, infos = env.step(actions)
        for d in (obs, rew, term, trunc, infos):
            assert set(d) == set(before)
        assert all(isinstance(r, float) for r in rew.values())
        finished = {a for a in before if term[a] or trunc[a]}
        assert set(env.agents) == set(before) - finished
        assert not (set(env.agents) & done_ever)
        for a in finished:
            assert infos[a]["status"] != "flying"
            assert not (term[a] and trunc[a])
        for a in before:
            assert env.observation_space(a).contains(obs[a])
        done_ever |= finished
        assert env.possible_agents == possible
    assert done_ever == set(possible)
    assert env.step({}) == ({}, {}, {}, {}, {})


def test_truncation_at_t_max():
    env = parallel_env(**SHORT)
    env.reset(seed=0)
    steps = 0
    while env.agents:
        _, _, term, trunc, infos = env.step({})  # zero acceleration: the UAVs hover on the start plane
        steps += 1
    assert steps == 40
    assert all(trunc.values()) and not any(term.values())
    assert all(info["status"] == "timed_out" for info in infos.values())


@pytest.mark.parametrize("forward", [False, True])
def test_same_seed_same_episode(forward):
    a = run_episode(parallel_env(**SMALL), seed=11, action_seed=5, forward=forward)
    b = run_episode(parallel_env(**SMALL), seed=11, action_seed=5, forward=forward)
    assert len(a) == len(b) > 1
    for ra, rb in zip(a, b):
        assert data_equivalence(ra, rb)
    # Re-using the same env also reproduces the episode.
    env = parallel_env(**SMALL)
    run_episode(env, seed=2, action_seed=1)
    c = run_episode(env, seed=11, action_seed=5, forward=forward)
    assert len(c) == len(a) and all(data_equivalence(ra, rc) for ra, rc in zip(a, c))


def test_unseeded_reset_continues_seeded_stream():
    env1, env2 = parallel_env(**SMALL), parallel_env(**SMALL)
    env1.reset(seed=7)
    env2.reset(seed=7)
    o1, _ = env1.reset()
    o2, _ = env2.reset()
    assert data_equivalence(o1, o2)
    o0, _ = parallel_env(**SMALL).reset(seed=7)
    assert not data_equivalence(o0, o1)  # a new episode, not a replay


def test_reset_matches_core():
    obs, _ = parallel_env(**SMALL).reset(seed=4)
    core = CorridorEnv(num_envs=1, num_uavs=4, object_capacity=10)
    enc = core.reset(seed=4)
    for i, agent in enumerate(["uav_0", "uav_1", "uav_2", "uav_3"]):
        np.testing.assert_array_equal(obs[agent]["self_state"], enc.self_state[0, i])
        np.testing.assert_array_equal(obs[agent]["objects"], enc.objects[0, i])


def test_observation_dtypes():
    env = parallel_env(**SMALL)
    obs, _ = env.reset(seed=0)
    o = obs["uav_0"]
    assert o["self_state"].dtype == np.float32 and o["objects"].dtype == np.float32
    assert o["corridor_valid"].dtype == np.int8 and o["object_valid"].dtype == np.int8
    assert o["objects"].shape == (env.object_capacity, 10)


@pytest.mark.parametrize(
    "bad", [np.zeros(2), np.zeros((3, 1)), np.zeros(4), [0.5, np.nan, 0.5], [np.inf, 0.5, 0.5], "abc"]
)
def test_bad_action_raises(bad):
    env = parallel_env(**SMALL)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="uav_2"):
        env.step({"uav_0": np.full(3, 0.5), "uav_2": bad})


def test_unknown_agent_raises():
    env = parallel_env(**SMALL)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="uav_9"):
        env.step({"uav_9": np.full(3, 0.5)})


def test_missing_agents_get_zero_acceleration():
    env = parallel_env(**SMALL)
    env.reset(seed=0)
    env.step({"uav_0": np.array([1.0, 0.5, 0.5])})
    vel = env.core.vel[0]
    assert np.all(vel[1:] == 0.0)
    assert np.linalg.norm(vel[0]) > 0.0


def test_spaces_cached():
    env = parallel_env(**SMALL)
    for a in env.possible_agents:
        assert env.observation_space(a) is env.observation_space(a)
        assert env.action_space(a) is env.action_space(a)
    assert env.action_space("uav_0") is not env.action_space("uav_1")
    space = env.action_space("uav_0")
    assert space.shape == (3,) and space.dtype == np.float32
    assert np.all(space.low == 0.0) and np.all(space.high == 1.0)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(num_uavs=(2, 4)),
        dict(num_uavs=2.0),
        dict(num_uavs=4, num_envs=2),
        dict(num_uavs=4, autoreset=True),
        dict(num_uavs=4, object_capacity=3),
    ],
)
def test_bad_kwargs_raise(kwargs):
    with pytest.raises(ValueError):
        parallel_env(**kwargs)
