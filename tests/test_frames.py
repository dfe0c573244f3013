"""The global frame is ENU (x east, y north, z up, gravity excluded); enu_to_ned / ned_to_enu convert
positions, velocities and accelerations exactly, and the whole pipeline is the same in NED."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from corridor_safe import FlightObservation, Route, SafePolicy
from corridor_safe.core.frames import ENU_TO_NED, enu_to_ned, ned_to_enu, route_enu_to_ned, route_ned_to_enu
from corridor_safe.core.kinematics import integrate

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
vectors = st.integers(0, 3).flatmap(
    lambda ndim: arrays(np.float64, st.tuples(*[st.integers(1, 3)] * ndim, st.just(3)), elements=finite)
)


def test_axes_east_north_up_map_to_north_east_down():
    east, north, up = np.eye(3)
    np.testing.assert_array_equal(enu_to_ned(east), [0.0, 1.0, 0.0])  # east is NED's y
    np.testing.assert_array_equal(enu_to_ned(north), [1.0, 0.0, 0.0])  # north is NED's x
    np.testing.assert_array_equal(enu_to_ned(up), [0.0, 0.0, -1.0])  # up is minus NED's z (down)
    np.testing.assert_array_equal(ned_to_enu([0.0, 0.0, 1.0]), -up)


@given(vectors)
def test_conversions_are_exact_inverse_involutions(v):
    ned = enu_to_ned(v)
    assert ned.shape == v.shape
    np.testing.assert_array_equal(ned_to_enu(ned), v)  # bit for bit (component swap, sign flip)
    np.testing.assert_array_equal(enu_to_ned(ned), v)  # the map is its own inverse
    np.testing.assert_array_equal(ned, v @ ENU_TO_NED.T)


@given(arrays(np.float64, (2, 3), elements=st.floats(-1e6, 1e6)))
def test_conversion_is_a_proper_rotation(pair):
    assert np.linalg.det(ENU_TO_NED) == 1.0
    a, b = pair
    # Lengths, dot products and cross products (the handedness) are kept.
    assert np.linalg.norm(enu_to_ned(a)) == pytest.approx(np.linalg.norm(a), rel=1e-15, abs=0.0)
    assert enu_to_ned(a) @ enu_to_ned(b) == pytest.approx(a @ b, rel=1e-12, abs=1e-12 * (1 + a @ a + b @ b))
    np.testing.assert_allclose(
        enu_to_ned(np.cross(a, b)), np.cross(enu_to_ned(a), enu_to_ned(b)), rtol=1e-12, atol=1e-6
    )


def test_positions_velocities_and_accelerations_convert_alike():
    """One step of the dynamics in NED is the NED of the step in ENU: the frames share their origin, and
    accelerations exclude gravity (a = 0 keeps the velocity, whichever way is up)."""
    rng = np.random.default_rng(3)
    pos, vel, accel = rng.normal(scale=0.5, size=(3, 5, 3))
    pos_enu, vel_enu, _ = integrate(pos, vel, accel)
    pos_ned, vel_ned, _ = integrate(enu_to_ned(pos), enu_to_ned(vel), enu_to_ned(accel))
    np.testing.assert_allclose(pos_ned, enu_to_ned(pos_enu), atol=1e-12)
    np.testing.assert_allclose(vel_ned, enu_to_ned(vel_enu), atol=1e-12)
    _, coasting, _ = integrate(pos, vel, np.zeros_like(vel))
    np.testing.assert_array_equal(coasting, vel)  # no gravity term: zero acceleration coasts


@pytest.mark.parametrize("shape", [(), (2,), (3, 4)])
def test_rejects_arrays_that_are_not_3_vectors(shape):
    with pytest.raises(ValueError, match="3-vectors"):
        enu_to_ned(np.zeros(shape + (2,)) if shape else 1.0)


def test_route_round_trip_and_the_policy_is_the_same_in_ned():
    """A route, state and objects all in NED give the NED of the ENU command and status."""
    rng = np.random.default_rng(11)
    route = Route.generate("cttcttc", 1.0, rng)
    ned_route = route_enu_to_ned(route)
    back = route_ned_to_enu(ned_route)
    for a, b in zip(route.corridors, back.corridors):
        np.testing.assert_array_equal(a.anchor, b.anchor)
        np.testing.assert_allclose(a.frame.rotation, b.frame.rotation, atol=1e-15)
    policy = SafePolicy.scripted()
    checked = 0
    for s in np.linspace(0.5, route.total_length - 1.0, 25):
        point, tangent = route.point_at(s)
        k = int(np.searchsorted(route.starts, s, side="right") - 1)
        velocity = 1.4 * tangent + rng.normal(scale=0.2, size=3)
        objects = point + rng.normal(scale=1.0, size=(3, 3))
        objects_velocity = rng.normal(scale=0.5, size=(3, 3))
        coop = np.array([True, False, False])
        enu = policy.act(FlightObservation(point, velocity, route, k, objects, objects_velocity, coop))
        ned = policy.act(
            FlightObservation(
                enu_to_ned(point),
                enu_to_ned(velocity),
                ned_route,
                k,
                enu_to_ned(objects),
                enu_to_ned(objects_velocity),
                coop,
            )
        )
        assert ned.status == enu.status
        np.testing.assert_allclose(ned.accel, enu_to_ned(enu.accel), atol=1e-9)
        checked += enu.status != "nominal"
    assert checked > 0  # some calls the shield changed, not only nominal ones
