"""The shield's decision order for one UAV, written for reading (global frame, SI units).

1. ``recovery``: the UAV is outside its route - a bounded acceleration back toward the centre line.
2. ``nominal``: the nominal acceleration satisfies every row - flown unchanged.  A nominal with a NaN or
   infinity satisfies none and leaves nothing to solve or relax: ``backup_braking`` in the safe set, else
   ``backup_emergency`` (no rows built: 0 rows).  A NaN or infinity in the state is no case here (the
   shield raises ShieldInputError).
3. ``solved_closed_form``: the closed form (:func:`.qp.solve_closed_form`) answers and the true next
   state passes the re-check; else ``solved`` / ``solved_polished``: the QP solver's answer (a polished
   re-solve when the first misses a row), every row holding to ``accept_tol``, re-checked.
4. ``backup_braking``: no answer accepted but the state is in the safe set: ``a = -kappa v``.
5. ``relaxed``: outside the safe set - the QP again with every object row soft (corridor rows hard),
   re-checked against the route and the balls only; ``backup_emergency`` when even that fails: the
   strongest braking along -v.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from corridor_safe.core.geometry import GEOMETRY_TOL, Route
from corridor_safe.shields import ShieldConfig
from corridor_safe.shields.qp import OsqpQP

from .qp import QPProblem, QPSolution, solve_closed_form, solve_spec
from .rows import (
    CorridorShape,
    corridor_rows,
    object_rows,
    route_shapes,
    segment_closest_to_origin,
    speed_row,
    stop_segment,
)

IN_STEP_SAMPLES = 9  # positions per step (both ends included) at which the re-check tests the route
ROUTE_LOOKAHEAD = 3  # corridors after the current one a point may lie in
RECOVERY_GAINS = (0.3, 0.8)  # 1/s^2 toward the centre line, 1/s against the velocity


@dataclass
class OracleProblem:
    """The pruned QP of one UAV, and which of its rows come from sensed objects."""

    qp: QPProblem
    is_object: np.ndarray  # (n,) bool


@dataclass
class OracleResult:
    """The shield's answer for one UAV: acceleration (m/s^2, global), slack, status, pruned rows, and
    whether the command is an iterative QP solver's answer (OSQP or cvxpy: exact only to the solver's
    tolerance) rather than a closed-form or rule-based one."""

    accel: np.ndarray
    slack: float
    status: str
    rows: int
    from_solver: bool = False


@dataclass
class OracleCase:
    """One UAV's inputs (global frame, SI units): sensed objects (K, 3) flagged ``cooperative`` (UAVs
    running this shield) or ``mobile`` (moving non-cooperative objects; soft rows)."""

    route: Route
    corridor: int
    pos: np.ndarray
    vel: np.ndarray
    accel_nominal: np.ndarray
    obj_pos: np.ndarray
    obj_vel: np.ndarray
    cooperative: np.ndarray
    mobile: np.ndarray

    @classmethod
    def of(
        cls,
        route,
        corridor,
        pos,
        vel,
        accel_nominal,
        obj_pos=None,
        obj_vel=None,
        cooperative=None,
        mobile=None,
    ):
        """A case with arrays normalised (no objects when ``obj_pos`` is None)."""
        k = 0 if obj_pos is None else len(obj_pos)
        as_float = lambda v, shape: np.zeros(shape) if v is None else np.array(v, float).reshape(shape)  # noqa: E731
        as_bool = lambda v: np.zeros(k, bool) if v is None else np.array(v, bool).reshape(k)  # noqa: E731
        return cls(
            route,
            int(corridor),
            as_float(pos, 3),
            as_float(vel, 3),
            as_float(accel_nominal, 3),
            as_float(obj_pos, (k, 3)),
            as_float(obj_vel, (k, 3)),
            as_bool(cooperative),
            as_bool(mobile),
        )


LINEAR_BRAKING = ShieldConfig(safe_set="linear_braking")  # the settings the oracle specifies, by default


class OracleShield:
    """The readable reference of the shield's linear-braking safe set (``ShieldConfig(safe_set=
    "linear_braking")``, :data:`LINEAR_BRAKING`).  ``backend``: "osqp" (production's solver set-up) or
    "cvxpy" (the specification; the closed form is then not tried)."""

    def __init__(self, config: ShieldConfig | None = None, backend: str = "osqp"):
        self.config = config or LINEAR_BRAKING
        if self.config.safe_set != "linear_braking":
            raise ValueError(
                f"the oracle specifies the linear-braking safe set, got {self.config.safe_set!r}"
            )
        self.backend = backend
        t = np.linspace(0.0, 1.0, IN_STEP_SAMPLES) * self.config.scenario.dt
        self.step_powers = np.stack(
            [np.ones_like(t), t, 0.5 * t * t], axis=-1
        )  # p(t) = [1, t, t^2/2] @ [p, v, a]
        self._osqp: dict[int, OsqpQP] = {}
        self._shapes: dict[int, tuple[Route, list[CorridorShape]]] = {}

    def shapes(self, route: Route) -> list[CorridorShape]:
        cached = self._shapes.get(id(route))
        if cached is None or cached[0] is not route:
            cached = self._shapes[id(route)] = (route, route_shapes(route, self.config))
        return cached[1]

    # ------------------------------------------------------------------ the problem
    def build_problem(self, case: OracleCase) -> OracleProblem:
        """Rows in order: the acceleration polytope (accel_faces unit rows, bound accel_offset), the speed
        row when it is not redundant (divided by dt), then the corridor rows and the object rows, each
        made unit and kept only when some |a| <= a_max violates it (|g| a_max > h).  Every bound is
        tightened by 2 accept_tol, so an answer accepted within accept_tol holds the untightened rows."""
        c = self.config
        g, h = corridor_rows(case.pos, case.vel, self.shapes(case.route), case.corridor, c)
        soft = np.zeros(len(h), bool)
        is_object = np.zeros(len(h), bool)
        if len(case.obj_pos):
            g_obj, h_obj, soft_obj = object_rows(
                case.pos, case.vel, case.obj_pos, case.obj_vel, case.cooperative, case.mobile, c
            )
            g, h = np.concatenate([g, g_obj]), np.concatenate([h, h_obj])
            soft = np.concatenate([soft, soft_obj])
            is_object = np.concatenate([is_object, np.ones(len(h_obj), bool)])
        norms = np.linalg.norm(g, axis=1)
        keep = norms * c.scenario.a_max > h
        g, h = g[keep] / norms[keep, None], h[keep] / norms[keep]
        soft, is_object = soft[keep], is_object[keep]
        first_g, first_h = [c.accel_normals], [np.full(len(c.accel_normals), c.accel_offset)]
        speed = speed_row(case.vel, c)
        if speed is not None:
            dt = c.scenario.dt
            first_g.append(speed[0][None] / dt)
            first_h.append([speed[1] / dt])
        n_first = sum(len(x) for x in first_h)
        qp = QPProblem(
            case.accel_nominal.copy(),
            np.concatenate([*first_g, g]),
            np.concatenate([*first_h, h]) - 2.0 * c.accept_tol,
            np.concatenate([np.zeros(n_first, bool), soft]),
            c.slack_weight,
        )
        return OracleProblem(qp, np.concatenate([np.zeros(n_first, bool), is_object]))

    # ------------------------------------------------------------------ the decision order
    def filter(self, case: OracleCase) -> OracleResult:
        c = self.config
        if not self.inside_route(case.pos[None], case.route, case.corridor)[0]:
            return OracleResult(self.recovery(case), 0.0, "recovery", 0)
        if not np.isfinite(case.accel_nominal).all():
            if self.state_is_safe(case):
                return OracleResult(-c.kappa * case.vel, 0.0, "backup_braking", 0)
            return OracleResult(self.emergency_brake(case.vel), 0.0, "backup_emergency", 0)
        problem = self.build_problem(case)
        qp, rows = problem.qp, len(problem.qp.h)
        if qp.violation(case.accel_nominal) <= 0.0:
            return OracleResult(case.accel_nominal.copy(), 0.0, "nominal", rows)
        solution, status = self.solve_accepted(qp)
        if solution is not None and self.recheck(case, solution.a):
            return OracleResult(solution.a, solution.sigma, status, rows, status != "solved_closed_form")
        if self.state_is_safe(case):
            return OracleResult(-c.kappa * case.vel, 0.0, "backup_braking", rows)
        relaxed = QPProblem(qp.a_nominal, qp.g, qp.h, qp.soft | problem.is_object, qp.slack_weight)
        solution, how = self.solve_accepted(relaxed)
        if solution is not None and self.recheck(case, solution.a, with_objects=False):
            return OracleResult(solution.a, solution.sigma, "relaxed", rows, how != "solved_closed_form")
        return OracleResult(self.emergency_brake(case.vel), 0.0, "backup_emergency", rows)

    def emergency_brake(self, vel: np.ndarray) -> np.ndarray:
        """The strongest braking along -v (m/s^2): -v / |v| min(accel_offset, |v| / dt), 0 at rest."""
        c, speed = self.config, float(np.linalg.norm(vel))
        return -vel / speed * min(c.accel_offset, speed / c.scenario.dt) if speed > 0.0 else np.zeros(3)

    def solve_accepted(self, qp: QPProblem) -> tuple[QPSolution | None, str]:
        """(solution, status) or (None, ""): the closed form first (not with cvxpy), then the solver,
        accepted only when solved with every row holding to accept_tol (OSQP: once more with polishing
        when a solved answer misses)."""
        if self.backend != "cvxpy":
            solution = solve_closed_form(qp)
            if solution is not None:
                return solution, "solved_closed_form"
        for polish in (False, True) if self.backend == "osqp" else (False,):
            solution = (
                self.osqp_for(len(qp.h)).solve(qp, polish=polish)
                if self.backend == "osqp"
                else solve_spec(qp)
            )
            if solution.ok and qp.violation(solution.a, solution.sigma) <= self.config.accept_tol:
                return solution, "solved_polished" if polish else "solved"
            if not solution.ok:
                break
        return None, ""

    def osqp_for(self, rows: int) -> OsqpQP:
        """OSQP set up for 32, 64, 128, ... rows, the smallest capacity that holds ``rows``."""
        capacity = 32
        while capacity < rows:
            capacity *= 2
        if capacity not in self._osqp:
            self._osqp[capacity] = OsqpQP(capacity, self.config.eps, self.config.slack_weight)
        return self._osqp[capacity]

    # ------------------------------------------------------------------ checks and backups
    def inside_route(self, points: np.ndarray, route: Route, corridor: int) -> np.ndarray:
        """Points (n, 3) inside the current corridor or one of the ROUTE_LOOKAHEAD after it (within
        GEOMETRY_TOL), or - when the last corridor is among those - past the route's final end plane
        inside the straight extension of its tube."""
        shapes = self.shapes(route)
        last = len(shapes) - 1
        inside = np.zeros(len(points), bool)
        for shape in shapes[corridor : corridor + ROUTE_LOOKAHEAD + 1]:
            progress, span, wall = shape.span_and_wall(points)
            inside |= (
                (wall >= -GEOMETRY_TOL) & (progress >= -GEOMETRY_TOL) & (progress <= span + GEOMETRY_TOL)
            )
        if corridor + ROUTE_LOOKAHEAD >= last:
            end = shapes[last]
            rel = points - end.end_center
            along = rel @ end.end_tangent
            lateral = np.linalg.norm(rel - along[:, None] * end.end_tangent, axis=1)
            inside |= (along > 0.0) & (lateral <= end.tube_radius)
        return inside

    def state_is_safe(self, case: OracleCase) -> bool:
        """The safe set on the true geometry: |v| <= v_cap, the stop segment inside the route (sampled at
        most 0.1 m apart, at least 9 points), and the relative stop segment to every static object and
        cooperative UAV at least the shield's collision distance from it (to 1e-9)."""
        c = self.config
        if np.linalg.norm(case.vel) > c.v_cap + 1e-9:
            return False
        start, end = stop_segment(case.pos, case.vel, c)
        n = max(9, int(np.ceil(np.linalg.norm(end - start) / 0.1)) + 1)
        points = start + np.linspace(0.0, 1.0, n)[:, None] * (end - start)
        if not self.inside_route(points, case.route, case.corridor).all():
            return False
        guarded = ~case.mobile
        if guarded.any():
            rel_p = case.pos - case.obj_pos[guarded]
            rel_v = case.vel - np.where(case.cooperative[guarded, None], case.obj_vel[guarded], 0.0)
            closest = segment_closest_to_origin(rel_p, rel_p + c.t_stop * rel_v)
            if np.linalg.norm(closest, axis=1).min() < c.collision_distance - 1e-9:
                return False
        return True

    def recheck(self, case: OracleCase, a: np.ndarray, with_objects: bool = True) -> bool:
        """The true next state under ``a``: |a| <= a_max and |v+| <= v_max (to 1e-9), the in-step samples
        after the first inside the route, and (``with_objects``) every sampled in-step chord of the relative
        motion farther than the simulator's collision distance from each object (cooperative UAVs assumed
        to brake, a = -kappa v; other objects to keep their velocity)."""
        s = self.config.scenario
        v_next = case.vel + a * s.dt
        if math.sqrt(a @ a) > s.a_max + 1e-9 or math.sqrt(v_next @ v_next) > s.v_max + 1e-9:
            return False
        samples = self.step_powers @ np.array([case.pos, case.vel, a])
        if not self.inside_route(samples[1:], case.route, case.corridor).all():
            return False
        if with_objects and len(case.obj_pos):
            rel = np.empty((len(case.obj_pos), 3, 3))  # motion rows [p, v, a] relative to each object
            rel[:, 0] = case.pos - case.obj_pos
            rel[:, 1] = case.vel - case.obj_vel
            rel[:, 2] = a + self.config.kappa * case.obj_vel * case.cooperative[:, None]
            samples = self.step_powers @ rel  # (K, S, 3)
            start, end = samples[:, :-1], samples[:, 1:]
            if np.linalg.norm(segment_closest_to_origin(start, end), axis=-1).min() <= s.collision_distance:
                return False
        return True

    def recovery(self, case: OracleCase) -> np.ndarray:
        """Toward the closest centre-line point of the current corridor, damping the velocity, clipped to
        the polytope's inradius: clip(0.3 (closest - p) - 0.8 v, accel_offset)."""
        shape = self.shapes(case.route)[case.corridor]
        to_centre, damping = RECOVERY_GAINS
        a = to_centre * (shape.closest_centerline_point(case.pos) - case.pos) - damping * case.vel
        norm = float(np.linalg.norm(a))
        limit = self.config.accel_offset
        return a * (limit / norm) if norm > limit else a
