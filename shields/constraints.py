"""The shield's settings (:class:`ShieldConfig`) and which sensed objects count as mobile.

Both safe sets are the C shield core's (shields/core/corridor_shield.c, documented in its header): the
braking path (default; its argument in shields/core/SAFE_SET.md) and the linear-braking rows (their
argument at the top of corridor_shield.c, their readable numpy specification in tests/oracle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from corridor_safe.core.geometry import GEOMETRY_TOL
from corridor_safe.core.kinematics import norm3
from corridor_safe.core.scenario import DEFAULT_SCENARIO, Scenario

from . import _core

__all__ = [
    "ShieldConfig",
    "mobile_flags",
    "check_control_period",
    "CONTROL_PERIOD",
    "SAFE_SETS",
    "CLOSED_FORM_TOL",
    "MAX_CANDIDATE_ROWS",
    "INITIAL_POOL_ROWS",
]

SAFE_SETS = ("linear_braking", "braking_path")  # the core's enum cs_safe_set, in order
CONTROL_PERIOD = 1.0  # s: the dt the shield's rows are exact for and the policy was trained at

MAX_CANDIDATE_ROWS = 12  # rows the closed form combines into active sets (more go to the solver)
INITIAL_POOL_ROWS = 6  # of them, rows violated by the nominal (the rest: rows its candidates violate)
SEARCH_STEPS = 6  # local-search steps of the closed form after the enumeration
CLOSED_FORM_TOL = 1e-9  # m/s^2: largest residual of a row the closed form accepts at its optimum
IN_STEP_SAMPLES = 9  # positions per step (both ends) at which the re-check tests the route and distances

_CHECKS = {  # field: (test, what it must be)
    "wall_margin": (lambda v, c: 0.0 <= v < c.scenario.tube_radius, "in [0, tube_radius)"),
    "collision_margin": (lambda v, c: 0.0 <= v < math.inf, "finite and >= 0"),
    "sensing_margin": (lambda v, c: 0.0 <= v < math.inf, "finite and >= 0"),
    "accel_faces": (lambda v, c: v in (14, 26), "14 or 26"),
    "tube_facets": (
        lambda v, c: 3 <= v <= _core.MAX_TUBE_FACETS,
        f"an integer in [3, {_core.MAX_TUBE_FACETS}]",
    ),
    "ring_facet_deg": (
        lambda v, c: _core.MIN_RING_FACET_DEG <= v < 90.0,
        f"in [{_core.MIN_RING_FACET_DEG}, 90) degrees",
    ),
    "slack_weight": (lambda v, c: 0.0 < v < math.inf, "finite and > 0"),
    "eps": (lambda v, c: 0.0 < v < math.inf, "finite and > 0"),
    "accept_tol": (lambda v, c: 0.0 <= v < math.inf, "finite and >= 0"),
    "path_spacing": (
        lambda v, c: 0.0 < v < c.scenario.tube_radius - c.wall_margin - c.scenario.body_radius,
        "in (0, tube_radius - wall_margin - body_radius)",
    ),
    "blend_steps": (lambda v, c: 0 <= v <= 60, "an integer in [0, 60]"),
    "backup_turn_share": (lambda v, c: 0.0 <= v <= 0.9, "in [0, 0.9]"),
}
_INTEGERS = ("accel_faces", "tube_facets", "blend_steps")
_SPEED_OF_THE_SAFE_SET = (
    "the speed of the safe set v_cap (v_max, or less under the sensing guarantee when the margins leave "
    "little of the sensing radius) must exceed a_max dt and reach a_max"
)


@dataclass(frozen=True)
class ShieldConfig:
    """Parameters of :class:`corridor_safe.shields.CBFShield` (SI units).  Every field is validated (a
    ValueError names the field); the derived values come from the C core's ``cs_shield_init``.  The
    braking path keeps ``scenario.body_radius + wall_margin`` from the walls and uses ``path_spacing``,
    ``blend_steps`` and ``backup_turn_share``; the QP fields (accel_faces, tube_facets, ring_facet_deg,
    slack_weight, eps, accept_tol, sensing_guarantee's speed cap v_cap and kappa, t_stop) are the
    linear-braking set's (the braking path's sensing reach needs no speed cap)."""

    scenario: Scenario = DEFAULT_SCENARIO
    wall_margin: float = 0.1  # m kept from the tube wall
    collision_margin: float = 0.05  # m added to the 0.4 m collision distance
    sensing_guarantee: bool = True  # cap speed so stop segment + D fits in the sensing radius
    sensing_margin: float = 0.1  # m of the sensing radius not relied upon
    accel_faces: int = 14  # inner polytope of the |a| <= a_max ball (14 or 26 faces)
    tube_facets: int = 16  # inscribed polygon of the tube cross-section
    ring_facet_deg: float = 7.5  # half-spacing (deg) of the angular facets bounding a torus ring
    slack_weight: float = 100.0  # cost of the slack on soft rows (1e4 stalls OSQP; same optimum)
    eps: float = 1e-6  # OSQP absolute and relative tolerance (rows are unit-normalised)
    accept_tol: float = 1e-6  # rows must hold to this (m/s^2) after the solve
    safe_set: str = "braking_path"  # "braking_path" or "linear_braking" (SAFE_SETS)
    path_spacing: float = 0.05  # m, certified sample spacing of the braking path's route test
    blend_steps: int = 6  # bisection steps of the blend toward braking (braking path)
    backup_turn_share: float = 0.0  # of a_max, the most the backup spends turning along a torus (0: straight)
    # Derived (filled in __post_init__ by the C core).
    accel_normals: np.ndarray = field(init=False, repr=False)  # (faces, 3) unit normals, N a <= accel_offset
    accel_offset: float = field(init=False)  # m/s^2, the polytope's inradius h_a
    kappa: float = field(init=False)  # 1/s, braking gain of the backup B(v) = -kappa v
    t_stop: float = field(init=False)  # s, T_b: linear braking stops at p + T_b v
    v_cap: float = field(init=False)  # m/s, speed bound of the safe set

    def __post_init__(self):
        if not isinstance(self.scenario, Scenario):
            raise ValueError(f"scenario must be a Scenario, got {type(self.scenario).__name__}")
        check_control_period(self.scenario)
        if self.safe_set not in SAFE_SETS:
            raise ValueError(f"safe_set must be one of {SAFE_SETS}, got {self.safe_set!r}")
        if not self.scenario.body_radius + self.wall_margin < self.scenario.tube_radius:
            raise ValueError(
                f"wall_margin must leave room for the body: body_radius {self.scenario.body_radius} + "
                f"wall_margin {self.wall_margin!r} must be below tube_radius {self.scenario.tube_radius}"
            )
        if not isinstance(self.sensing_guarantee, bool | np.bool_):
            raise ValueError(f"sensing_guarantee must be a bool, got {self.sensing_guarantee!r}")
        for name, (test, must) in _CHECKS.items():
            value = getattr(self, name)
            integer = isinstance(value, int | np.integer) and not isinstance(value, bool)
            if name in _INTEGERS and not integer:
                raise ValueError(f"{name} must be {must}, got {value!r}")
            if (
                not isinstance(value, int | float | np.number)
                or isinstance(value, bool)
                or not test(value, self)
            ):
                raise ValueError(f"{name} must be {must}, got {value!r}")
        try:
            derived = _core.Shield(**self.core_settings()).derived
        except ValueError as exc:  # settings of the scenario, or a combination (e.g. margins > sensing)
            if " v_max " in str(exc) or " sensing_margin " in str(exc):
                raise ValueError(f"ShieldConfig: {exc}: {_SPEED_OF_THE_SAFE_SET}") from None
            raise ValueError(f"ShieldConfig: {exc}") from None
        object.__setattr__(self, "accel_normals", np.array(derived["accel_normals"]))
        self.accel_normals.flags.writeable = False
        for name in ("accel_offset", "kappa", "t_stop", "v_cap"):
            object.__setattr__(self, name, derived[name])

    def core_settings(self) -> dict:
        """The fields of the C core's ``cs_settings``, by name."""
        s = self.scenario
        return dict(
            dt=s.dt,
            a_max=s.a_max,
            v_max=s.v_max,
            collision_distance=s.collision_distance,
            sensing_radius=s.sensing_radius,
            tube_radius=s.tube_radius,
            wall_margin=self.wall_margin,
            collision_margin=self.collision_margin,
            sensing_guarantee=bool(self.sensing_guarantee),
            sensing_margin=self.sensing_margin,
            accel_faces=int(self.accel_faces),
            tube_facets=int(self.tube_facets),
            ring_facet_deg=self.ring_facet_deg,
            slack_weight=self.slack_weight,
            accept_tol=self.accept_tol,
            geometry_tol=GEOMETRY_TOL,
            max_candidate_rows=MAX_CANDIDATE_ROWS,
            initial_pool_rows=INITIAL_POOL_ROWS,
            search_steps=SEARCH_STEPS,
            closed_form_tol=CLOSED_FORM_TOL,
            in_step_samples=IN_STEP_SAMPLES,
            safe_set=SAFE_SETS.index(self.safe_set),
            body_radius=s.body_radius,
            path_spacing=self.path_spacing,
            blend_steps=int(self.blend_steps),
            backup_turn_share=self.backup_turn_share,
        )

    @property
    def collision_distance(self) -> float:
        """D (m): the scenario's collision distance plus the margin, kept by the rows and the safe set."""
        return self.scenario.collision_distance + self.collision_margin

    @property
    def tube_inner_radius(self) -> float:
        """m: the tube radius the rows keep to (the scenario's minus the wall margin)."""
        return self.scenario.tube_radius - self.wall_margin


def check_control_period(scenario: Scenario) -> None:
    """ValueError naming ``dt`` unless ``scenario.dt`` is :data:`CONTROL_PERIOD` (1 s): the rows hold for
    one step of the discrete dynamics at that period only, and the policy was trained at it."""
    if scenario.dt != CONTROL_PERIOD:
        raise ValueError(
            f"scenario.dt must be {CONTROL_PERIOD} s, the control period the shield's rows are exact for "
            f"and the policy was trained at; got {scenario.dt!r}. Call act() once per {CONTROL_PERIOD} s "
            "and re-send its acceleration in between when the autopilot needs a faster setpoint stream "
            "(README: Control rate)"
        )


def mobile_flags(obj_vel: np.ndarray, cooperative: np.ndarray) -> np.ndarray:
    """Which sensed objects get the soft rows of moving non-cooperative objects: not cooperative and
    moving (|v| > 1e-9 m/s); the others are cooperative UAVs or static objects.  Any leading shape:
    obj_vel (..., 3), cooperative broadcasting against (...)."""
    return ~np.asarray(cooperative, bool) & (norm3(np.asarray(obj_vel, float)) > 1e-9)
