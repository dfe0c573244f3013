"""SafePolicy runtime: the flight-software view encodes exactly as the simulator does, the actors, the
capacity rule, the loaders' errors, and running without torch."""

import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import corridor_safe
from corridor_safe import CorridorEnv, FlightObservation, ObservationError, SafePolicy, encode_flight
from corridor_safe.core.controllers import ScriptedController
from corridor_safe.core.errors import PolicyFileError, PolicyUnavailableError
from corridor_safe.core.geometry import CYLINDER, TORUS, Route
from corridor_safe.core.kinematics import policy_action_to_local_accel
from corridor_safe.runtime import actors
from corridor_safe.runtime.actors import Actor, BetaActor, ScriptedActor, register_actor_loader
from corridor_safe.runtime.flight import sensed_objects
from corridor_safe.shields import CBFShield

REPO = Path(__file__).resolve().parents[1]


def flight_views(env: CorridorEnv, as_list: bool = False):
    """(e, m, FlightObservation) for every flying UAV: everything else in its environment (other flying
    UAVs, all NCFOs, near or far) as objects, UAVs flagged cooperative."""
    body_pos, body_vel = (
        np.concatenate([env.pos, env.ncfo_pos], 1),
        np.concatenate([env.vel, env.ncfo_vel], 1),
    )
    is_uav = np.arange(body_pos.shape[1]) < env.num_uavs
    for e, m in zip(*np.nonzero(env.flying)):
        keep = np.concatenate([env.flying[e], np.ones(env.n_ncfos, bool)])
        keep[m] = False
        route = list(env.routes[e].corridors) if as_list else env.routes[e]
        yield (
            e,
            m,
            FlightObservation(
                env.pos[e, m].copy(),
                env.vel[e, m].copy(),
                route,
                int(env.corridor[e, m]),
                body_pos[e][keep],
                body_vel[e][keep],
                is_uav[keep],
            ),
        )


def fly(env: CorridorEnv, steps: int):
    ctrl = ScriptedController()
    for _ in range(steps):
        env.step(ctrl(env))


def assert_same_observation(mine, ref, capacity):
    """``mine`` (one UAV, K_own objects) equals the simulator's row ``ref`` (K_batch objects) bit for bit."""
    for key in ("self_state", "corridors", "corridor_valid"):
        a, b = getattr(mine, key), getattr(ref, key)
        assert a.shape == b.shape and a.dtype == b.dtype, key
        np.testing.assert_array_equal(a, b, err_msg=key)
    if capacity is not None:
        assert mine.objects.shape == ref.objects.shape
    k = mine.objects.shape[0]
    np.testing.assert_array_equal(mine.object_valid, ref.object_valid[:k])
    np.testing.assert_array_equal(mine.objects, ref.objects[:k])
    assert not ref.object_valid[k:].any() and not ref.objects[k:].any()  # the batch's padding only


@pytest.mark.parametrize("capacity,seed", [(None, 3), (4, 5)])
def test_encode_flight_equals_the_simulators_observation(capacity, seed):
    env = CorridorEnv(num_envs=2, num_uavs=24, patterns=("cttcttc",), object_capacity=capacity)
    env.reset(seed=seed)
    kinds, beyond_capacity, checked = set(), 0, 0
    for steps in (6, 20, 20):  # mid-flight: first cylinder, then the tori after it
        fly(env, steps)
        obs = env.observe()
        for as_list in (False, True):
            for e, m, fo in flight_views(env, as_list):
                mine = encode_flight(fo, capacity)
                assert_same_observation(mine, obs[e, m], capacity)
                kinds.add(int(env.route_arrays.kind[e, env.corridor[e, m]]))
                beyond_capacity += capacity is not None and len(sensed_objects(fo)) > capacity
                checked += 1
    assert kinds == {CYLINDER, TORUS}, "both corridor kinds must be exercised"
    assert checked > 60
    if capacity is not None:
        assert beyond_capacity > 10, "some UAVs must sense more objects than the model takes"


def test_scripted_actor_flies_what_the_simulators_controller_flies():
    env = CorridorEnv(num_envs=1, num_uavs=16, patterns=("cttcttc",))
    env.reset(seed=11)
    fly(env, 30)
    expected = ScriptedController()(env)
    policy = SafePolicy(ScriptedActor(), shield=None)
    for e, m, fo in flight_views(env):
        action = policy.act(fo)
        np.testing.assert_allclose(action.nominal, expected[e, m], rtol=0, atol=1e-12)
        assert action.status == "no_shield" and action.state_safe is None and not action.intervened


class ConstantBeta(BetaActor):
    """Test actor: the same Beta-domain action whatever it sees (records what it was given)."""

    def __init__(self, u):
        self.u = np.asarray(u, float)
        self.seen = []

    def beta_action(self, encoded):
        self.seen.append(encoded)
        return self.u


def test_beta_actor_maps_and_rotates_like_the_simulator():
    env = CorridorEnv(num_envs=1, num_uavs=8, patterns=("cttcttc",))
    env.reset(seed=2)
    fly(env, 25)
    u = np.array([0.7, 0.2, 0.9])
    expected = env.local_to_global(policy_action_to_local_accel(np.broadcast_to(u, env.pos.shape)))
    actor = ConstantBeta(u)
    policy = SafePolicy(actor, shield=None)
    for e, m, fo in flight_views(env):
        action = policy.act(fo)
        np.testing.assert_allclose(action.nominal, expected[e, m], rtol=0, atol=1e-12)
        assert actor.seen[-1].self_state.shape == (6,)  # unbatched model input
    assert isinstance(actor, Actor) and isinstance(ScriptedActor(), Actor)
    with pytest.raises(TypeError):
        BetaActor()  # the extension point is abstract: nothing pretends to be a learned actor


class ScribblingBeta(ConstantBeta):
    """A careless actor that checks its input against the simulator's observation, then writes over it."""

    def beta_action(self, encoded):
        assert_same_observation(encoded, self.expected, None)
        for value in encoded.as_dict().values():
            value[...] = 0
        return self.u


def test_an_actor_writing_to_its_input_cannot_change_what_the_next_call_encodes():
    # SafePolicy keeps each corridor's encoded tokens between calls; an actor gets copies.
    env = CorridorEnv(num_envs=1, num_uavs=6, patterns=("cttcttc",))
    env.reset(seed=4)
    fly(env, 12)
    simulator = env.observe()
    actor = ScribblingBeta([0.5, 0.5, 0.5])
    policy = SafePolicy(actor, shield=None)
    views = [(e, m, fo) for e, m, fo in flight_views(env)]
    for e, m, fo in views + views:  # the second round meets every cached corridor again
        actor.expected = simulator[e, m]
        policy.act(fo)


class RecordingShield:
    """A real CBFShield that remembers the objects it was given."""

    def __init__(self):
        self.inner = CBFShield()
        self.config = self.inner.config
        self.calls = []

    def filter(self, pos, vel, accel, route, corridor, obj_pos, obj_vel, cooperative, mobile, committed=None):
        self.calls.append((np.array(obj_pos), np.array(cooperative), np.array(mobile)))
        return self.inner.filter(
            pos, vel, accel, route, corridor, obj_pos, obj_vel, cooperative, mobile, committed
        )


def test_capacity_rule_model_gets_the_nearest_shield_gets_every_sensed_object():
    route = Route.generate("c", 1.0, np.random.default_rng(0))
    c = route[0]
    pos, tangent = c.point_at(0.5 * c.length)
    rng = np.random.default_rng(1)
    far = pos + rng.normal(size=(30, 3)) * 40.0
    far = far[np.linalg.norm(far - pos, axis=1) > 6.5]
    near = pos + rng.normal(size=(12, 3))
    near = near[np.linalg.norm(near - pos, axis=1) > 0.6]
    objects = np.concatenate([far, near])
    coop = np.arange(len(objects)) % 2 == 0
    vel = np.where(coop[:, None], tangent * 0.5, 0.0)
    vel[1::4] = [0.3, 0.0, 0.0]  # some moving non-cooperative objects
    fo = FlightObservation(pos, tangent * 1.0, route, 0, objects, vel, coop)
    shield = RecordingShield()
    policy = SafePolicy(ScriptedActor(), shield, object_capacity=3)
    action = policy.act(fo)
    dist = np.linalg.norm(objects - pos, axis=1)
    n_sensed = int((dist <= 6.0).sum())
    assert action.objects_sensed == n_sensed == len(near) and action.objects_to_model == 3
    given, given_coop, given_mobile = shield.calls[-1]
    # Every sensed object once and none from afar: the model's three nearest first, the others in index order.
    nearest = np.argsort(dist, kind="stable")[:3]
    order = np.concatenate([nearest, [i for i in range(len(objects)) if dist[i] <= 6.0 and i not in nearest]])
    np.testing.assert_array_equal(given, objects[order])
    np.testing.assert_array_equal(given_coop, coop[order])
    np.testing.assert_array_equal(given_mobile, ~coop[order] & (np.linalg.norm(vel[order], axis=1) > 0))
    enc = encode_flight(fo, 3)
    assert enc.objects.shape == (3, 10) and enc.object_valid.all()
    np.testing.assert_allclose(enc.objects[:, 9] * 6.0, np.sort(dist)[:3], atol=1e-5)  # the nearest three
    padded = encode_flight(fo, 40)
    assert padded.objects.shape == (40, 10) and padded.object_valid.sum() == n_sensed
    assert not padded.objects[n_sensed:].any()
    assert encode_flight(fo, 0).objects.shape == (0, 10)


def test_validate_returns_a_normalised_copy():
    route = Route.generate("ct", 1.0, np.random.default_rng(3))
    fo = FlightObservation([0, 0, 0], (0.0, 0.0, 1.0), list(route.corridors), np.int64(1), [], [], [])
    v = fo.validate()
    assert isinstance(v.route, Route) and v.corridor_index == 1 and type(v.corridor_index) is int
    assert v.position.dtype == float and v.objects_position.shape == (0, 3)
    assert v.objects_cooperative.dtype == bool and v.objects_cooperative.shape == (0,)
    assert fo.validate().route is v.route  # a list of the same corridors is joined once (memoised)


def test_observation_error_names_field_and_reason():
    err = ObservationError("velocity", "contains NaN")
    assert isinstance(err, ValueError) and err.field == "velocity" and err.reason == "contains NaN"
    assert str(err) == "observation.velocity: contains NaN"
    again = pickle.loads(pickle.dumps(err))
    assert (again.field, again.reason) == (err.field, err.reason)
    assert corridor_safe.ObservationError is ObservationError


def test_load_names_missing_and_unknown_files(tmp_path):
    with pytest.raises(PolicyFileError, match="missing.onnx.*does not exist"):
        SafePolicy.load(tmp_path / "missing.onnx")
    model = tmp_path / "policy.xyz"
    model.write_bytes(b"\x08\x01")
    with pytest.raises(PolicyUnavailableError, match="policy.xyz.*no loader"):
        SafePolicy.load(model)


def test_loader_registry_is_the_extension_point(tmp_path, monkeypatch):
    monkeypatch.setattr(actors, "_LOADERS", {})
    model = tmp_path / "actor.fake"
    model.write_text("0.5 0.5 0.5")
    register_actor_loader(".fake", lambda p: ConstantBeta(np.array(p.read_text().split(), float)))
    policy = SafePolicy.load(model, shield=None)
    assert isinstance(policy.actor, ConstantBeta) and policy.shield is None
    assert isinstance(SafePolicy.load(model).shield, CBFShield)  # shielded unless told otherwise


def test_constructor_arguments_are_checked():
    with pytest.raises(ValueError, match="mode"):
        SafePolicy(ScriptedActor(), mode="lenient")
    with pytest.raises(ValueError, match="object_capacity"):
        SafePolicy(ScriptedActor(), object_capacity=-1)
    with pytest.raises(TypeError, match="actor"):
        SafePolicy(object())
    assert SafePolicy.scripted().shield is not None


NO_TORCH = textwrap.dedent("""
    import importlib.abc, sys
    attempts = []

    class BlockTorch(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "torch" or name.startswith("torch."):
                attempts.append(name)
                raise ImportError("torch is blocked in this test")
            return None

    sys.meta_path.insert(0, BlockTorch())
    import numpy as np
    import corridor_safe
    from corridor_safe import FlightObservation, SafePolicy, ScriptedActor
    from corridor_safe.core.geometry import Route
    from corridor_safe.shields import CBFShield

    route = Route.generate("ctc", 1.0, np.random.default_rng(0))
    point, tangent = route[0].point_at(3.0)
    policy = SafePolicy(ScriptedActor(), CBFShield())
    obs = FlightObservation(point, tangent, route, 0, point + [[0.5, 0.3, 1.5]], [[0.0, 0.0, 0.0]], [False])
    action = policy.act(obs)
    assert np.all(np.isfinite(action.accel)) and np.linalg.norm(action.accel) <= 0.3 + 1e-9
    bad = SafePolicy(ScriptedActor(), CBFShield(), mode="fail_safe").act(
        FlightObservation(point, [np.nan, 0, 0], route, 0))
    assert bad.status == "fault:velocity"
    loaded = [m for m in sys.modules if m == "torch" or m.startswith("torch.")]
    assert not loaded, loaded
    assert not attempts, attempts
    print("NO-TORCH-OK", action.status)
""")


def test_runs_without_torch():
    proc = subprocess.run(
        [sys.executable, "-c", NO_TORCH], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert "NO-TORCH-OK" in proc.stdout
