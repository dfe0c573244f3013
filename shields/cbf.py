"""Decentralised CBF-QP safety shield: one small QP per UAV per step (see :mod:`.constraints`).

Order of decisions for one UAV (every result carries its ``status``):

1. ``recovery``: the UAV is already outside its corridor - a bounded acceleration back toward the centre
   line, flagged.
2. ``nominal``: the policy's acceleration satisfies every row - flown unchanged.
3. ``solved_closed_form``: at most three rows bind and the closed-form KKT point of
   :func:`.qp.solve_closed_form` satisfies every row with non-negative multipliers - exact, no solver call
   (``closed_form=False`` skips it).
   ``solved``: the QP solution, accepted only with OSQP's *solved* status, every row holding to
   ``accept_tol`` and a re-check of the true next state (in-step samples inside the route, in-step
   distances, speed and acceleration balls); ``solved_polished``: the same after a polished re-solve
   (C-level stdout silenced).  Mobile-NCFO rows are soft from the start (one slack).
4. ``backup_braking``: when no QP answer is accepted but the state is in the safe set (checked on the
   true geometry, not on the rows): linear braking a = -kappa v, which keeps it there.
5. ``relaxed``: the state is already outside the safe set (an NCFO cut in, or it was handed over too
   fast): the QP again with every object row soft and the corridor rows hard - an evasive manoeuvre that
   never leaves the corridor.  ``backup_emergency``: even that fails - the strongest braking along -v.
   Never the unfiltered command.

Steps 1 (the route check only), 2 and 3's closed form, with the re-check, run compiled
(``shields/_fast.c``) when the extension is built; every other outcome comes from the numpy code here.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field

import numpy as np

from corridor_safe.core.geometry import GEOMETRY_TOL, Route, RouteArrays, local_metrics, rotate_into
from corridor_safe.core.kinematics import clip_norm, norm3, segment_min_distance, time_powers

from .constraints import (
    CorridorShapes,
    ShieldConfig,
    corridor_rows,
    mobile_flags,
    object_rows,
    segment_closest_to_origin,
    stop_segment,
)
from .qp import (
    CLOSED_FORM_TOL,
    INITIAL_POOL_ROWS,
    MAX_CANDIDATE_ROWS,
    SEARCH_STEPS,
    OsqpQP,
    QPProblem,
    QPSolution,
    solve_closed_form,
    solve_qpsolvers,
    solve_spec,
)

try:  # the common path compiled (shields/_fast.c); without it the numpy code below does everything
    from . import _fast
except ImportError:  # pragma: no cover - a build without a C compiler
    _fast = None

COMPILED = _fast is not None

__all__ = ["CBFShield", "ShieldResult", "BatchShieldResult", "STATUSES", "COMPILED"]


OSQP_ROWS_AT_CONSTRUCTION = (32, 64, 128)  # 20 sensed objects make ~48 rows; 128 covers ~60 objects
IN_STEP_SAMPLES = 9  # positions per step at which the re-check tests the route and the distances

STATUSES = (
    "nominal",
    "solved_closed_form",
    "solved",
    "solved_polished",
    "relaxed",
    "backup_braking",
    "backup_emergency",
    "recovery",
)
BACKUP_STATUSES = ("backup_braking", "backup_emergency")


@dataclass
class ShieldResult:
    """Outcome for one UAV.  Accelerations in the global frame, m/s^2."""

    accel: np.ndarray
    nominal: np.ndarray
    intervened: bool
    slack: float
    status: str
    state_safe: bool  # the current state was in the shield's safe set
    rows: int  # constraint rows after pruning
    solve_us: float  # time inside the QP solver(s) for this call, microseconds

    @property
    def backup(self) -> bool:
        return self.status in BACKUP_STATUSES


@dataclass
class BatchShieldResult:
    accel: np.ndarray  # (E, M, 3)
    intervened: np.ndarray  # (E, M) bool
    backup: np.ndarray  # (E, M) bool
    slack: np.ndarray  # (E, M)
    status: np.ndarray  # (E, M) index into STATUSES (-1 for UAVs not flying)
    solve_us: float = 0.0
    counts: dict = field(default_factory=dict)


def compiled_config(config: ShieldConfig, step_powers: np.ndarray) -> np.ndarray:
    """The configuration vector of the compiled path (the ``C_*`` slots of _fast.c, in order)."""
    s = config.scenario
    header = [
        s.dt,
        s.a_max,
        s.v_max,
        config.v_cap,
        config.kappa,
        config.t_stop,
        config.accel_offset,
        config.collision_distance,
        s.collision_distance,
        config.accept_tol,
        config.slack_weight,
        GEOMETRY_TOL,
        MAX_CANDIDATE_ROWS,
        INITIAL_POOL_ROWS,
        SEARCH_STEPS,
        CLOSED_FORM_TOL,
        len(step_powers),
        len(config.accel_normals),
    ]
    return np.concatenate([header, config.accel_normals.ravel(), step_powers.ravel()])


class CBFShield:
    """Filter a nominal acceleration into a safe one.  ``backend``: "osqp" (default), "cvxpy" (the
    specification) or any qpsolvers solver name ("daqp", "quadprog", ...).  ``closed_form``: try the exact
    optimum with at most three binding rows before the solver (never with the cvxpy specification).
    ``compiled``: run the common path (route check, rows, nominal test, closed form, re-check) in C when
    the extension is built; everything it does not answer, and ``compiled=False``, runs the numpy code."""

    def __init__(
        self,
        config: ShieldConfig | None = None,
        backend: str = "osqp",
        closed_form: bool = True,
        compiled: bool = True,
    ):
        self.config = config or ShieldConfig()
        self.backend = backend
        self.closed_form = closed_form and backend != "cvxpy"
        self.compiled = compiled and COMPILED and self.closed_form
        self.deferred = 0  # calls the compiled path handed to the numpy code
        self._osqp: dict[int, OsqpQP] = {}  # by row capacity: OSQP's cost grows with pre-allocated rows
        self._route_cache: dict[int, tuple[Route, RouteArrays]] = {}
        self._shapes = CorridorShapes(self.config)
        self._solver_s = 0.0  # time spent inside the QP solver(s) during the current filter call
        # [1, t, t^2/2] at the in-step sample times: samples = powers @ motion rows (kinematics.sample_motion)
        self._step_powers = time_powers(np.linspace(0.0, 1.0, IN_STEP_SAMPLES), self.config.scenario.dt)
        self._compiled_config = compiled_config(self.config, self._step_powers)
        if backend == "osqp":  # before flight, not at the first deferred problem: the first set-up in a
            for rows in OSQP_ROWS_AT_CONSTRUCTION:  # process imports osqp and scipy (~0.3 s measured)
                self._osqp_for(rows)

    # ------------------------------------------------------------------ problem
    def build_problem(
        self,
        pos,
        vel,
        accel_nominal,
        ra: RouteArrays,
        env: int,
        corridor: int,
        obj_pos,
        obj_vel,
        cooperative,
        mobile,
    ) -> tuple[QPProblem, np.ndarray]:
        """The pruned QP for one UAV, and the mask of its object rows (softened when relaxing)."""
        c = self.config
        g, h, _ = corridor_rows(pos, vel, ra, env, corridor, c, self._shapes)
        n_corridor = len(h)
        soft = np.zeros(n_corridor, bool)
        if len(obj_pos):
            g_obj, h_obj, soft_obj = object_rows(pos, vel, obj_pos, obj_vel, cooperative, mobile, c)
            g, h = np.concatenate([g, g_obj]), np.concatenate([h, h_obj])
            soft = np.concatenate([soft, soft_obj])
        # Unit rows: residuals and tolerances in m/s^2 of acceleration.  A row that no |a| <= a_max can
        # violate cannot bind, and is dropped.
        norms = np.sqrt((g * g).sum(1))
        keep = np.flatnonzero(norms * c.scenario.a_max > h)
        inv = 1.0 / norms[keep]
        g, h, soft = g[keep] * inv[:, None], h[keep] * inv, soft[keep]
        is_object = keep >= n_corridor
        # The input bounds first: the acceleration polytope's unit rows, and the speed row.
        speed = c.speed_row(vel)
        if speed is not None:
            dt = c.scenario.dt
            g, h = np.concatenate([speed[0][None] / dt, g]), np.concatenate([[speed[1] / dt], h])
            soft, is_object = np.concatenate([[False], soft]), np.concatenate([[False], is_object])
        n_accel = len(c.accel_normals)
        g, h = np.concatenate([c.accel_normals, g]), np.concatenate([np.full(n_accel, c.accel_offset), h])
        soft = np.concatenate([np.zeros(n_accel, bool), soft])
        is_object = np.concatenate([np.zeros(n_accel, bool), is_object])
        # Rows are tightened by twice the acceptance tolerance, so a solution accepted within it still
        # satisfies the untightened rows exactly.
        problem = QPProblem(
            np.asarray(accel_nominal, dtype=float), g, h - 2.0 * c.accept_tol, soft, c.slack_weight
        )
        return problem, is_object

    def _solve(self, problem: QPProblem, polish: bool = False) -> QPSolution:
        t0 = time.perf_counter()
        try:
            return self._solve_backend(problem, polish)
        finally:
            self._solver_s += time.perf_counter() - t0

    def _osqp_for(self, rows: int) -> OsqpQP:
        """The OSQP instance pre-allocated for ``rows`` rows: capacities 32, 64, 128, ... (set up on first
        use beyond OSQP_ROWS_AT_CONSTRUCTION)."""
        capacity = 32
        while capacity < rows:
            capacity *= 2
        qp = self._osqp.get(capacity)
        if qp is None:
            qp = self._osqp[capacity] = OsqpQP(capacity, self.config.eps, self.config.slack_weight)
        return qp

    def _solve_backend(self, problem: QPProblem, polish: bool) -> QPSolution:
        if self.backend == "osqp":
            return self._osqp_for(len(problem.h)).solve(problem, polish=polish)
        if self.backend == "cvxpy":
            return solve_spec(problem)
        return solve_qpsolvers(problem, self.backend)

    def solve_accepted(self, problem: QPProblem) -> tuple[QPSolution | None, bool]:
        """Solve; accept only a *solved* status with every row holding to ``accept_tol``, re-solving once
        with polishing (OSQP) when a solved first answer misses.  Returns (solution or None, polished).  With
        ``closed_form`` the exact optimum with at most three binding rows is returned when it exists
        (``status`` "closed_form")."""
        tol = self.config.accept_tol
        if self.closed_form:
            t0 = time.perf_counter()
            sol = solve_closed_form(problem)
            self._solver_s += time.perf_counter() - t0
            if sol is not None:
                return sol, False
        for polish in (False, True) if self.backend == "osqp" else (False,):
            sol = self._solve(problem, polish=polish)
            if sol.ok and problem.violation(sol.a, sol.sigma) <= tol:
                return sol, polish
            if not sol.ok:  # infeasible or out of iterations: OSQP polishes only a solved problem, so a
                break  # re-solve with polishing (same warm start, same rho) would end the same way
        return None, False

    # ------------------------------------------------------------------ one UAV
    def filter(
        self,
        pos,
        vel,
        accel_nominal,
        route: Route,
        corridor: int,
        obj_pos=None,
        obj_vel=None,
        cooperative=None,
        mobile=None,
    ) -> ShieldResult:
        """Shield one UAV.  Global frame: pos (3,) m, vel (3,) m/s, accel_nominal (3,) m/s^2; ``route`` and
        the index of the current ``corridor``; sensed objects obj_pos, obj_vel (K, 3) flagged
        ``cooperative`` (UAVs running this shield) or ``mobile`` (moving non-cooperative objects)."""
        ra = self._route_arrays(route)
        k = 0 if obj_pos is None else len(obj_pos)
        as_float = functools.partial(np.ascontiguousarray, dtype=float)
        as_bool = functools.partial(np.ascontiguousarray, dtype=bool)
        obj_pos = np.zeros((0, 3)) if obj_pos is None else as_float(obj_pos).reshape(k, 3)
        obj_vel = np.zeros((k, 3)) if obj_vel is None else as_float(obj_vel).reshape(k, 3)
        cooperative = np.zeros(k, bool) if cooperative is None else as_bool(cooperative).reshape(k)
        mobile = np.zeros(k, bool) if mobile is None else as_bool(mobile).reshape(k)
        return self._filter_one(
            as_float(pos),
            as_float(vel),
            as_float(accel_nominal),
            ra,
            0,
            int(corridor),
            obj_pos,
            obj_vel,
            cooperative,
            mobile,
        )

    def _route_arrays(self, route: Route) -> RouteArrays:
        cached = self._route_cache.get(id(route))
        if cached is None or cached[0] is not route:
            if len(self._route_cache) > 64:
                self._route_cache.clear()
            cached = (route, RouteArrays.stack([route]))
            self._route_cache[id(route)] = cached
        return cached[1]

    def _filter_one(self, pos, vel, a_nom, ra, env, corridor, obj_pos, obj_vel, cooperative, mobile):
        if self.compiled:
            last = int(ra.n_corridors[env]) - 1
            shapes = tuple(
                self._shapes(ra, env, k).packed for k in range(corridor, min(corridor + 3, last) + 1)
            )
            code, ax, ay, az, sigma, rows, solve_us = _fast.filter(
                self._compiled_config,
                shapes,
                corridor + 3 >= last,
                pos,
                vel,
                a_nom,
                obj_pos,
                obj_vel,
                cooperative,
                mobile,
            )
            if code == 0:
                return ShieldResult(a_nom.copy(), a_nom, False, 0.0, "nominal", True, rows, 0.0)
            if code == 1:
                return ShieldResult(
                    np.array((ax, ay, az)), a_nom, True, sigma, "solved_closed_form", True, rows, solve_us
                )
            self.deferred += 1
        return self._filter_numpy(pos, vel, a_nom, ra, env, corridor, obj_pos, obj_vel, cooperative, mobile)

    def _filter_numpy(self, pos, vel, a_nom, ra, env, corridor, obj_pos, obj_vel, cooperative, mobile):
        c = self.config
        if not self._inside_route(pos[None], ra, env, corridor)[0]:
            return ShieldResult(
                self._recovery(pos, vel, ra, env, corridor), a_nom, True, 0.0, "recovery", False, 0, 0.0
            )
        problem, is_object = self.build_problem(
            pos, vel, a_nom, ra, env, corridor, obj_pos, obj_vel, cooperative, mobile
        )
        rows = len(problem.h)
        if problem.violation(a_nom) <= 0.0:
            return ShieldResult(a_nom.copy(), a_nom, False, 0.0, "nominal", True, rows, 0.0)
        self._solver_s = 0.0
        sol, polished = self.solve_accepted(problem)
        if sol is not None and self._recheck(
            pos, vel, sol.a, ra, env, corridor, obj_pos, obj_vel, cooperative
        ):
            status = (
                "solved_closed_form"
                if sol.status == "closed_form"
                else "solved_polished"
                if polished
                else "solved"
            )
            return ShieldResult(sol.a, a_nom, True, sol.sigma, status, True, rows, self._solver_s * 1e6)
        if self.state_is_safe(pos, vel, ra, env, corridor, obj_pos, obj_vel, cooperative, mobile):
            return ShieldResult(
                -c.kappa * vel, a_nom, True, 0.0, "backup_braking", True, rows, self._solver_s * 1e6
            )
        # Already outside the safe set: the best escape that keeps the corridor rows, re-checked against
        # the route and the balls only (the predicted objects are what it escapes from).
        relaxed = QPProblem(
            problem.a_nominal, problem.g, problem.h, problem.soft | is_object, problem.slack_weight
        )
        sol, _ = self.solve_accepted(relaxed)
        us = self._solver_s * 1e6
        if sol is not None and self._recheck(
            pos, vel, sol.a, ra, env, corridor, obj_pos[:0], obj_vel[:0], cooperative[:0]
        ):
            return ShieldResult(sol.a, a_nom, True, sol.sigma, "relaxed", False, rows, us)
        speed = float(np.linalg.norm(vel))
        brake = -vel / speed * min(c.accel_offset, speed / c.scenario.dt) if speed > 0.0 else np.zeros(3)
        return ShieldResult(brake, a_nom, True, 0.0, "backup_emergency", False, rows, us)

    # ------------------------------------------------------------------ checks and backups
    def state_is_safe(self, pos, vel, ra, env, corridor, obj_pos, obj_vel, cooperative, mobile) -> bool:
        """The safe set on the true geometry: |v| <= v_cap, the stop segment inside the route, and the
        relative stop segment to every static object and cooperative UAV at least D from it."""
        c = self.config
        if np.linalg.norm(vel) > c.v_cap + 1e-9:
            return False
        start, end = stop_segment(pos, vel, c)
        n = max(9, int(np.ceil(np.linalg.norm(end - start) / 0.1)) + 1)
        points = start + np.linspace(0.0, 1.0, n)[:, None] * (end - start)
        if not np.all(self._inside_route(points, ra, env, corridor)):
            return False
        guarded = ~mobile
        if guarded.any():
            rel_p = pos - obj_pos[guarded]
            rel_v = vel - np.where(cooperative[guarded, None], obj_vel[guarded], 0.0)
            closest = segment_closest_to_origin(rel_p, rel_p + c.t_stop * rel_v)
            if np.min(np.linalg.norm(closest, axis=1)) < c.collision_distance - 1e-9:
                return False
        return True

    def _inside_route(self, points, ra: RouteArrays, env: int, corridor: int) -> np.ndarray:
        """Points (n, 3) inside corridor ``corridor`` or one of the three after it, or past the final end
        plane inside the straight extension of the last tube (arrived); points behind the current start
        plane are outside."""
        inside = np.zeros(len(points), bool)
        last = int(ra.n_corridors[env]) - 1
        for k in range(corridor, min(corridor + 4, last + 1)):
            progress, span, wall = self._shapes(ra, env, k).span_and_wall(points)
            inside |= (
                (wall >= -GEOMETRY_TOL) & (progress >= -GEOMETRY_TOL) & (progress <= span + GEOMETRY_TOL)
            )
            if inside.all():
                return inside
        if corridor + 3 >= last:
            shape = self._shapes(ra, env, last)
            rel = points - shape.end_center
            along = rel @ shape.end_tangent
            lateral = norm3(rel - along[:, None] * shape.end_tangent)
            inside |= (along > 0.0) & (lateral <= shape.tube_radius)
        return inside

    def _recheck(self, pos, vel, a, ra, env, corridor, obj_pos, obj_vel, cooperative) -> bool:
        """The true next state: |a| and |v+| balls, in-step samples inside the route, in-step distances."""
        s = self.config.scenario
        v_next = vel + a * s.dt
        if math.sqrt(a @ a) > s.a_max + 1e-9 or math.sqrt(v_next @ v_next) > s.v_max + 1e-9:
            return False
        samples = self._step_powers @ np.array([pos, vel, a])  # (kinematics.motion_rows)
        if not self._inside_route(samples[1:], ra, env, corridor).all():
            return False
        if len(obj_pos):
            # Relative motion rows (K, 3, 3): cooperative UAVs brake at least as hard as their backup
            # (a = -kappa v); other objects keep their velocity.
            rel = np.empty((len(obj_pos), 3, 3))
            rel[:, 0] = pos - obj_pos
            rel[:, 1] = vel - obj_vel
            rel[:, 2] = a + self.config.kappa * obj_vel * cooperative[:, None]
            if segment_min_distance(self._step_powers @ rel).min() <= s.collision_distance:
                return False
        return True

    def _recovery(self, pos, vel, ra, env, corridor) -> np.ndarray:
        """Back toward the closest centre-line point of the current corridor, damping velocity."""
        rot = ra.rotation[env, corridor]
        local = rotate_into(pos - ra.origin[env, corridor], rot)
        m = local_metrics(
            local,
            ra.kind[env, corridor],
            ra.length[env, corridor],
            ra.major_radius[env, corridor],
            ra.angle[env, corridor],
            ra.tube_radius[env, corridor],
        )
        toward = rot @ (m.closest_point - local)
        return clip_norm(0.3 * toward - 0.8 * vel, self.config.accel_offset)

    # ------------------------------------------------------------------ many UAVs
    def filter_batch(self, env, accel_nominal: np.ndarray) -> BatchShieldResult:
        """Shield every flying UAV of every environment of a CorridorEnv (global frame, (E, M, 3)).

        Each UAV uses only what it senses: objects within the sensing radius, flagged cooperative (UAVs)
        or mobile (non-cooperative objects with non-zero velocity).
        """
        index, valid, body_pos, body_vel, is_uav = env.sensed()
        out = np.array(accel_nominal, dtype=float)
        e_n, m_n = env.flying.shape
        intervened = np.zeros((e_n, m_n), bool)
        backup = np.zeros((e_n, m_n), bool)
        slack = np.zeros((e_n, m_n))
        status = np.full((e_n, m_n), -1, np.int8)
        solve_us = 0.0
        for e, m in zip(*np.nonzero(env.flying)):
            idx = index[e, m][valid[e, m]]
            obj_pos, obj_vel = body_pos[e, idx], body_vel[e, idx]
            coop = is_uav[idx]
            r = self._filter_one(
                env.pos[e, m],
                env.vel[e, m],
                out[e, m],
                env.route_arrays,
                e,
                int(env.corridor[e, m]),
                obj_pos,
                obj_vel,
                coop,
                mobile_flags(obj_vel, coop),
            )
            out[e, m] = r.accel
            intervened[e, m], backup[e, m], slack[e, m] = r.intervened, r.backup, r.slack
            status[e, m] = STATUSES.index(r.status)
            solve_us += r.solve_us
        counts = {name: int((status == i).sum()) for i, name in enumerate(STATUSES)}
        return BatchShieldResult(out, intervened, backup, slack, status, solve_us, counts)
