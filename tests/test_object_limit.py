"""The shipped policy sees at most the manifest's ``object_capacity`` nearest sensed objects (its
``object_limit``); the shield still gets every sensed object; below the limit nothing changes."""

from __future__ import annotations

import json

import numpy as np

from corridor_safe import FlightObservation, SafePolicy
from corridor_safe.core.geometry import Route
from corridor_safe.runtime.flight import encode_flight
from corridor_safe.runtime.onnx_actor import OnnxActor
from corridor_safe.runtime.shipped import ASSETS_DIR, MANIFEST, shipped_models

LIMIT = int(json.loads((ASSETS_DIR / MANIFEST).read_text())["metadata"]["object_capacity"])
ROUTE = Route.generate("ctc", 1.0, np.random.default_rng(0))
SHIPPED = SafePolicy.default()


def observation(count: int, seed: int = 0) -> FlightObservation:
    """A UAV on ROUTE with ``count`` objects 1.5 to 5.5 m away (all sensed), at rest, non-cooperative."""
    rng = np.random.default_rng(seed)
    point, tangent = ROUTE[0].point_at(0.5 * ROUTE[0].centerline_length)
    direction = rng.normal(size=(count, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    offsets = direction * rng.uniform(1.5, 5.5, size=(count, 1))
    return FlightObservation(
        point, tangent, ROUTE, 0, point + offsets, np.zeros((count, 3)), np.zeros(count, bool)
    )


def unlimited(precision: str = "int8") -> SafePolicy:
    actor = OnnxActor(shipped_models()[precision][0])
    actor.object_limit = None
    return SafePolicy(actor, SHIPPED.shield)


def test_the_manifest_sets_the_shipped_limit():
    assert LIMIT > 0
    assert SHIPPED.actor.object_limit == LIMIT and SHIPPED.object_limit == LIMIT
    assert OnnxActor(shipped_models()["fp32"][0]).object_limit == LIMIT  # however the file is loaded


def test_beyond_the_limit_the_model_gets_the_nearest_and_the_shield_every_object():
    action = SHIPPED.act(observation(3 * LIMIT))
    assert action.objects_sensed == 3 * LIMIT and action.objects_to_model == LIMIT
    assert np.isfinite(action.accel).all()


def test_the_actor_keeps_the_nearest_tokens_of_a_longer_input():
    encoded = encode_flight(observation(LIMIT + 9, seed=1))  # every sensed object, nearest first
    nearest = type(encoded)(
        encoded.self_state,
        encoded.corridors,
        encoded.corridor_valid,
        encoded.objects[:LIMIT],
        encoded.object_valid[:LIMIT],
    )
    actor = SHIPPED.actor
    np.testing.assert_array_equal(actor.beta_action(encoded), actor.beta_action(nearest))


def test_at_or_below_the_limit_the_commands_are_unchanged():
    reference = unlimited()
    for count in (0, 5, LIMIT):
        obs = observation(count, seed=count)
        ours, theirs = SHIPPED.act(obs), reference.act(obs)
        np.testing.assert_array_equal(ours.nominal, theirs.nominal)
        np.testing.assert_array_equal(ours.accel, theirs.accel)
        assert ours.objects_to_model == theirs.objects_to_model == count
