"""Scenario parameters (paper Table II and section V-A) in one frozen dataclass.

All values are SI: metres, seconds, m/s, m/s^2.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

__all__ = ["Scenario", "DEFAULT_SCENARIO"]


@dataclass(frozen=True)
class Scenario:
    dt: float = 1.0  # s, control period
    v_max: float = 1.5  # m/s, speed bound (velocity clipped keeping its direction)
    a_max: float = 0.3  # m/s^2, acceleration bound (a ball)
    body_radius: float = 0.2  # m, UAV and NCFO sphere radius; collision at centre distance <= 0.4 m
    tube_radius: float = 2.0  # m, corridor tube radius
    sensing_radius: float = 6.0  # m
    t_max: int = 500  # steps per episode
    cylinder_min_length: float = 5.0  # m, l_min
    cylinder_length_span: float = 15.0  # m, delta_l (l ~ U(l_min, l_min + delta_l * zeta))
    torus_major_radius_range: tuple[float, float] = (5.0, 10.0)  # m
    release_spacing: float = 0.6  # m, hexagonal grid pitch on the first start plane
    release_radius: float = 2.0  # m, spots within this distance of the start-plane centre
    static_ncfos: int = 4
    mobile_ncfos: int = 3
    ncfo_speed_range: tuple[float, float] = (0.5, 2.0)  # m/s
    ncfo_waypoint_spread: float = 4.0  # m, waypoints lie within this distance of a centre-line point
    # Rewards (paper section IV).
    reward_arrival: float = 160.0
    reward_corridor_end: float = 40.0
    reward_breach: float = -140.0
    reward_collision: float = -80.0
    reward_step: float = -0.2
    reward_liability: float = -10.0

    @property
    def collision_distance(self) -> float:
        """Centre distance at or below which two bodies collide (m)."""
        return 2.0 * self.body_radius

    def with_(self, **changes) -> Scenario:
        return replace(self, **changes)


DEFAULT_SCENARIO = Scenario()
