import numpy as np

from corridor_safe import CorridorEnv
from corridor_safe.core.controllers import ScriptedController
from corridor_safe.core.geometry import CORRIDOR_PARAMS, TORUS, Cylinder, Route, Torus
from corridor_safe.core.observation import (
    CORRIDOR_TOKENS,
    OBJECT_DIM,
    SELF_DIM,
    encode,
    nearest_first,
    route_corridor_tokens,
    select_sensed,
    sensed_order,
)
from corridor_safe.core.scenario import DEFAULT_SCENARIO as S
from tests.builders import random_rotation


def moved_route(route, rot, shift):
    """The same route after the rigid motion x -> rot @ x + shift."""
    out = []
    for c in route:
        if c.kind == TORUS:
            out.append(
                Torus(
                    rot @ c.anchor + shift, rot @ c.orientation, c.radius, rot @ c.end_center + shift, c.angle
                )
            )
        else:
            out.append(
                Cylinder(
                    rot @ c.anchor + shift,
                    rot @ c.orientation,
                    c.length,
                    c.radius,
                    roll=rot @ c.frame.rotation[:, 0],
                )
            )
    return Route(out)


def test_observations_do_not_depend_on_where_the_route_sits():
    env = CorridorEnv(num_envs=1, num_uavs=8, patterns=("cttcttc",))
    env.reset(seed=4)
    ctrl = ScriptedController()
    for _ in range(35):  # fly into the first torus so corridor tokens and objects are all in play
        env.step(ctrl(env))
    before = env.observe()
    rng = np.random.default_rng(0)
    rot, shift = random_rotation(rng), rng.uniform(-500, 500, 3)
    moved = CorridorEnv(num_envs=1, num_uavs=8, patterns=("cttcttc",))
    moved.reset(seed=4)
    moved.load_episode(
        0,
        moved_route(env.routes[0], rot, shift),
        env.pos[0] @ rot.T + shift,
        env.vel[0] @ rot.T,
        env.ncfo_pos[0] @ rot.T + shift,
        env.ncfo_vel[0] @ rot.T,
    )
    moved.corridor[:] = env.corridor
    moved.status[:] = env.status
    after = moved.observe()
    flying = env.flying[0]
    assert flying.sum() >= 4 and (env.corridor[0, flying] > 0).any()
    for key, a in before.as_dict().items():
        b = after.as_dict()[key]
        if a.dtype == bool:
            assert np.array_equal(a[0, flying], b[0, flying]), key
        else:
            np.testing.assert_allclose(a[0, flying], b[0, flying], atol=2e-5, err_msg=key)


def test_shapes_masks_and_nearest_first_order():
    env = CorridorEnv(num_envs=3, num_uavs=12)
    obs = env.reset(seed=1)
    k = obs.objects.shape[2]
    assert obs.self_state.shape == (3, 12, SELF_DIM)
    assert obs.corridors.shape == (3, 12, CORRIDOR_TOKENS, CORRIDOR_PARAMS)
    assert obs.objects.shape == (3, 12, k, OBJECT_DIM)
    assert obs.self_state.dtype == np.float32 and obs.objects.dtype == np.float32
    # At release: no previous corridor, current/next/next2 present.
    assert not obs.corridor_valid[..., 0].any() and obs.corridor_valid[..., 1:].all()
    assert np.all(obs.corridors[..., 0, :] == 0)
    # Distances (last column) ascend over the valid objects; padding rows are zero.
    dist = obs.objects[..., 9]
    for e in range(3):
        for m in range(12):
            v = obs.object_valid[e, m]
            assert np.all(np.diff(dist[e, m, v]) >= -1e-6)  # float32 rounding of equal distances
            assert np.all(obs.objects[e, m, ~v] == 0)
            assert np.all(dist[e, m, v] <= 1.0 + 1e-6)


def test_capacity_keeps_the_nearest_and_nothing_sensed_is_all_masked():
    rng = np.random.default_rng(2)
    self_pos = np.zeros((1, 3))
    bodies = rng.uniform(-5, 5, (1, 30, 3))
    valid = np.ones((1, 30), bool)
    idx, ok = select_sensed(self_pos, bodies, valid, 6.0, capacity=5)
    d = np.linalg.norm(bodies[0], axis=1)
    sensed = np.flatnonzero(d <= 6.0)
    want = sensed[np.argsort(d[sensed])][:5]
    assert list(idx[0]) == list(want) and ok.all()
    # Far away bodies: nothing sensed, every object slot padding.
    idx, ok = select_sensed(self_pos, bodies + 100.0, valid, 6.0, capacity=4)
    assert idx.shape == (1, 4) and not ok.any()
    # Capacity above the number of bodies pads.
    idx, ok = select_sensed(self_pos, bodies[:, :3], valid[:, :3], 6.0, capacity=8)
    assert idx.shape == (1, 8) and ok[0, 3:].sum() == 0


def test_nearest_first_for_one_uav_equals_its_row_of_a_batch_and_a_stable_sort():
    """SafePolicy ranks one UAV's objects (1-D input, its own fast path); the simulator ranks batches.  Both
    must give the stable order by distance, ties included, for every capacity."""
    rng = np.random.default_rng(11)
    r = S.sensing_radius
    for trial in range(3000):
        b = int(rng.integers(0, 25))
        d2 = rng.choice([1.0, 4.0, 9.0, r * r, 50.0], size=b) if trial % 2 else rng.uniform(0.0, 60.0, b)
        valid = rng.uniform(size=b) < 0.8
        capacity = (None, 0, 3, 40)[trial % 4]
        one = nearest_first(d2, valid, r, capacity)
        batch = nearest_first(np.stack([d2, d2]), np.stack([valid, valid]), r, capacity)
        for a, rows in zip(one, batch):
            assert np.array_equal(a, rows[0]) and np.array_equal(a, rows[1])
        sensed = valid & (d2 <= r * r)
        stable = [i for i in np.argsort(np.where(sensed, d2, np.inf), kind="stable") if sensed[i]]
        assert list(one[0][one[1]]) == stable[: len(one[0])]


def test_sensed_order_sorts_the_nearest_it_is_asked_for_and_leaves_the_rest_in_index_order():
    """SafePolicy sorts only the objects its model sees: the nearest k first in the stable order by distance
    (ties in index order, whichever way a partition splits them), then every other sensed object once, in
    index order - for ties at the k-th distance, for both sort paths, and for k beyond the sensed count."""
    rng = np.random.default_rng(12)
    r = S.sensing_radius
    for trial in range(600):
        b = int(rng.integers(0, 12)) if trial % 3 else int(rng.integers(4090, 4200))
        d2 = rng.choice([1.0, 4.0, 9.0, r * r, 50.0], size=b) if trial % 2 else rng.uniform(0.0, 60.0, b)
        nearest = int(rng.integers(0, b + 3))
        order = sensed_order(d2, r, nearest)
        stable = [i for i in np.argsort(d2, kind="stable") if d2[i] <= r * r]
        k = min(nearest, len(stable))
        assert list(order[:k]) == stable[:k]
        assert list(order[k:]) == sorted(set(stable) - set(stable[:k]))
        assert list(sensed_order(d2, r)) == stable


def test_the_simulators_observation_is_the_encoder_applied_to_the_global_state():
    """CorridorEnv.observe is encode() of each UAV's global-frame state, bit for bit: its current
    corridor's frame and tokens, and its sensed bodies (other flying UAVs and NCFOs) nearest first."""
    env = CorridorEnv(num_envs=2, num_uavs=12, patterns=("cttcttc",), object_capacity=5)
    env.reset(seed=6)
    ctrl = ScriptedController()
    checked, empty_slots = 0, 0
    for steps in (5, 30):
        for _ in range(steps):
            env.step(ctrl(env))
        obs = env.observe()
        origin, rotation = env.current_frames()
        bodies = np.concatenate([env.pos, env.ncfo_pos], axis=1)
        velocities = np.concatenate([env.vel, env.ncfo_vel], axis=1)
        for e, m in zip(*np.nonzero(env.flying)):
            present = np.concatenate([env.flying[e], np.ones(env.n_ncfos, bool)])
            present[m] = False
            index, valid = select_sensed(env.pos[e, m], bodies[e], present, S.sensing_radius, capacity=5)
            offsets = np.where(valid[:, None], bodies[e, index] - env.pos[e, m], 0.0)
            rows = np.where(valid[:, None], np.concatenate([velocities[e, index], np.ones((5, 1))], 1), 0.0)
            tokens, token_valid = route_corridor_tokens(env.route_arrays, e)
            k = env.corridor[e, m]
            mine = encode(
                env.pos[e, m],
                env.vel[e, m],
                origin[e, m],
                rotation[e, m],
                tokens[k],
                token_valid[k],
                offsets,
                rows,
                np.sqrt((offsets**2).sum(-1)),
                valid,
            )
            for key, value in mine.as_dict().items():
                np.testing.assert_array_equal(value, obs.as_dict()[key][e, m], err_msg=key)
            checked += 1
            empty_slots += int((~valid).sum())
    assert checked > 15 and empty_slots > 0
