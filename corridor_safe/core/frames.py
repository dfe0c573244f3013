"""The global frame of corridor_safe and its conversion to and from NED (the frame PX4 and MAVSDK speak).

Convention
----------
The **global frame** is an Earth-fixed, right-handed Cartesian frame in metres, **ENU**: x east, y north,
z up, its origin a local reference point chosen by the caller.  Every global quantity of the package -
positions (m), velocities (m/s), accelerations (m/s^2), the corridors' anchors, orientations and end
centres - is in it.  Accelerations are **kinematic**: the second derivative of the position, gravity
excluded.  The simulator's double integrator (:func:`corridor_safe.core.kinematics.integrate`) has no
gravity term, so a commanded ``a = 0`` holds the velocity; the autopilot adds the thrust that carries the
UAV's weight.  This is what PX4 and ArduPilot expect of an acceleration setpoint in
``SET_POSITION_TARGET_LOCAL_NED``.

Nothing in the simulator, the shield or the policy singles out a direction: corridor frames come from the
corridors' own geometry, generated routes start in a uniformly random 3D direction (the paper's
"horizontal lanes" are a name, not a constraint), and the shield's acceleration polytope is symmetric
under swapping axes and flipping signs.  So a route, states and objects all given in NED produce the NED
form of the same commands (``tests/test_frames.py`` checks this); mixing frames does not.  The conversion
below is a proper rotation (det +1) that only swaps and negates components, so it is exact in floating
point and its own inverse.

``enu_to_ned`` / ``ned_to_enu`` apply to positions, velocities and accelerations alike: the two frames
share their origin, so points and free vectors transform the same way.
"""

from __future__ import annotations

import numpy as np

from .geometry import Cylinder, Route, Torus

__all__ = ["ENU_TO_NED", "enu_to_ned", "ned_to_enu", "route_enu_to_ned", "route_ned_to_enu"]

ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""The rotation matrix v_ned = ENU_TO_NED @ v_enu (symmetric, its own inverse, det +1)."""
ENU_TO_NED.setflags(write=False)


def _swap_and_flip(vectors, name: str) -> np.ndarray:
    v = np.asarray(vectors, dtype=float)
    if v.ndim == 0 or v.shape[-1] != 3:
        raise ValueError(f"{name} takes 3-vectors (..., 3), got shape {v.shape}")
    out = v[..., [1, 0, 2]]  # (a copy)
    out[..., 2] = -out[..., 2]
    return out


def enu_to_ned(vectors) -> np.ndarray:
    """ENU (x east, y north, z up) -> NED (x north, y east, z down): positions (m), velocities (m/s) or
    accelerations (m/s^2), any shape (..., 3); exact (a component swap and a sign flip)."""
    return _swap_and_flip(vectors, "enu_to_ned")


def ned_to_enu(vectors) -> np.ndarray:
    """NED (x north, y east, z down) -> ENU (x east, y north, z up): positions (m), velocities (m/s) or
    accelerations (m/s^2), any shape (..., 3); exact, and the inverse of :func:`enu_to_ned`."""
    return _swap_and_flip(vectors, "ned_to_enu")


def _convert_route(route: Route, convert) -> Route:
    corridors = []
    for c in route.corridors:
        if isinstance(c, Cylinder):
            roll = convert(c.frame.rotation[:, 0])
            corridors.append(Cylinder(convert(c.anchor), convert(c.orientation), c.length, c.radius, roll))
        else:
            corridors.append(
                Torus(convert(c.anchor), convert(c.orientation), c.radius, convert(c.end_center), c.angle)
            )
    return Route(corridors)


def route_enu_to_ned(route: Route) -> Route:
    """The same route with every anchor, orientation, end centre and cylinder roll converted to NED."""
    return _convert_route(route, enu_to_ned)


def route_ned_to_enu(route: Route) -> Route:
    """The same route with every anchor, orientation, end centre and cylinder roll converted to ENU."""
    return _convert_route(route, ned_to_enu)
