"""Closed loop under the shield, seeded: zero breaches, zero UAV-UAV and zero static-object collisions,
counted with in-step distances.  Mobile-NCFO collisions are counted and split, never hidden.

CI flies 2 episodes per setting; the closing note of the shield issue has the 300-episode table."""

import functools

import pytest

from corridor_safe import CorridorEnv
from corridor_safe.core.controllers import FullThrustController, RandomController, ScriptedController
from corridor_safe.core.env import COLLIDED_UAV
from corridor_safe.runtime.evaluation import episode_seeds, evaluate_setting
from corridor_safe.shields import CBFShield

POLICIES = {
    "random": functools.partial(RandomController, seed=11),
    "full-thrust": FullThrustController,
    "scripted": ScriptedController,
}


@pytest.mark.parametrize("path", ["cttcttc", "cttcttcttc"])
@pytest.mark.parametrize("uavs", [12, 36])
@pytest.mark.parametrize("policy", sorted(POLICIES))
def test_shielded_flight_has_no_violations(policy, uavs, path):
    r = evaluate_setting(POLICIES[policy], path, uavs, episodes=2, seed=2026, batch=2, shield=CBFShield())
    assert r["breaches"] == 0, r
    assert r["collisions_uav"] == 0, r
    assert r["collisions_ncfo_static"] == 0, r
    assert r["collisions_ncfo"] == (
        r["collisions_ncfo_static"]
        + r["collisions_ncfo_mobile_avoidable"]
        + r["collisions_ncfo_mobile_unavoidable"]
        + r["collisions_ncfo_mobile_fast"]
    )
    assert r["shield_interventions"] > 0


def test_known_pair_collision_episode_stays_collision_free():
    """Episode 81 of episode_seeds(0, 300) on cttcttcttc with 12 UAVs, the first UAV-UAV collision found
    in the 300-episode table: a static object first sensed at step 9 already lay within D of UAV 6's stop
    segment (the speed cap ignored one step of travel toward it), its relaxed escape broke a pair row and
    UAVs 3 and 6 collided at step 10.  The speed cap now includes that step."""
    env = CorridorEnv(num_envs=1, num_uavs=12, patterns=("cttcttcttc",))
    env.reset(episode_seeds=episode_seeds(0, 300)[81:82])
    shield, controller = CBFShield(), ScriptedController()
    for _ in range(40):
        env.step(shield.filter_batch(env.traffic(), controller(env)).accel)
    assert not (env.status == COLLIDED_UAV).any()
