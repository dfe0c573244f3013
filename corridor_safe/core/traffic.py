"""What a shield reads of a batch of flights: :class:`TrafficState` (arrays only, no simulator)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import RouteArrays

__all__ = ["TrafficState"]


@dataclass(frozen=True)
class TrafficState:
    """E environments of M UAV slots and J non-cooperative flying objects (NCFOs), global frame, SI units.

    pos, vel:        (E, M, 3) UAV positions (m) and velocities (m/s).
    corridor:        (E, M) int64, each UAV's current corridor (index into its route).
    flying:          (E, M) bool, the UAVs to shield (the others are ignored).
    route_arrays:    the routes of the E environments (:class:`RouteArrays`).
    body_pos, body_vel: (E, M + J, 3) every body, UAVs first then NCFOs (m, m/s).
    body_is_uav:     (M + J,) bool, which bodies are UAVs (cooperative: they run the same shield).
    sensed_index:    (E, M, K) int64, per UAV the bodies it senses (indices into the bodies), nearest first.
    sensed_valid:    (E, M, K) bool, which of those K slots hold a sensed body.
    """

    pos: np.ndarray
    vel: np.ndarray
    corridor: np.ndarray
    flying: np.ndarray
    route_arrays: RouteArrays
    body_pos: np.ndarray
    body_vel: np.ndarray
    body_is_uav: np.ndarray
    sensed_index: np.ndarray
    sensed_valid: np.ndarray
