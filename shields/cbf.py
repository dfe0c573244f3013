"""The decentralised safety shield: one decision per UAV per step, made by the C core.

Two safe sets (:class:`~corridor_safe.shields.ShieldConfig` ``safe_set``; the argument for the default is
shields/core/SAFE_SET.md):

``"braking_path"`` (default): a command is flown only when its path - one step at it, then the backup
(braking along -v at a_max) to rest - keeps the body inside the walls, static objects and cooperative UAVs'
own paths 0.45 m away at every instant, and stays within the sensed region.  The C core decides every UAV
(``cs_filter``): ``nominal`` (the nominal, as the dynamics fly it) -> ``blended`` (the smallest blend found
toward the backup, then toward the centre line, whose path passes) -> ``backup_braking`` (the state is in
the safe set: its backup path passes) -> outside the safe set ``relaxed`` (an escape that keeps the wall no
nearer and the objects clear, else the least harmful candidate) or ``backup_emergency``; ``recovery``
outside the corridor (the least harmful way back).  UAVs commit to ``ShieldResult.committed``;
:meth:`CBFShield.filter_batch` lets the UAVs of an environment decide in index order, each seeing the steps
committed before it (one UAV at a time: ``filter(..., committed=...)``).

``"linear_braking"``: rows g . a <= h keep the next position and the stop point of linear braking
a = -kappa v inside a convex subset of the route and away from sensed objects, at |v| <= v_cap.  Order:
``recovery`` (outside the corridor: a bounded acceleration back) -> ``nominal`` (every row holds) ->
``solved_closed_form`` (at most three rows bind: the KKT point, exact) -> ``solved`` / ``solved_polished``
(OSQP, or a qpsolvers backend, on the rows the core hands back; accepted only when every row holds to
``accept_tol`` and the core re-checks the true next state) -> ``backup_braking`` (linear braking, the state
still safe) -> ``relaxed`` (object rows soft, corridor rows hard) -> ``backup_emergency`` (the strongest
braking along -v).

Never the unfiltered command.  ``intervened`` (:class:`ShieldResult`, :class:`BatchShieldResult`) has one
definition for every status: the command flown differs from the nominal by more than
INTERVENTION_THRESHOLD, |a_flown - a_nominal| > 0.01 m/s^2 (:func:`intervened`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from corridor_safe.core.geometry import PARAM_END, Route, RouteArrays
from corridor_safe.core.kinematics import fail_safe_braking, linear_braking
from corridor_safe.core.traffic import TrafficState

from . import _core
from .constraints import ShieldConfig, mobile_flags
from .qp import OsqpQP, QPProblem, QPSolution, solve_qpsolvers
from .working_set import solve_on_working_set

__all__ = [
    "CBFShield",
    "ShieldResult",
    "BatchShieldResult",
    "STATUSES",
    "BACKUP_STATUSES",
    "INTERVENTION_THRESHOLD",
    "correction",
    "intervened",
    "pack_routes",
]


OSQP_ROWS_AT_CONSTRUCTION = (32, 64, 128)  # 20 sensed objects make ~48 rows; 128 covers ~60 objects

STATUSES = (
    "nominal",
    "solved_closed_form",
    "solved",
    "solved_polished",
    "relaxed",
    "backup_braking",
    "backup_emergency",
    "recovery",
    "blended",
)
BACKUP_STATUSES = ("backup_braking", "backup_emergency")
INTERVENTION_THRESHOLD = 0.01  # m/s^2 (3 % of a_max): a command changed by more is an intervention


def correction(accel, nominal) -> np.ndarray:
    """|a_flown - a_nominal| in m/s^2: the Euclidean norm, over the last axis, of the difference of two
    global-frame accelerations (any leading shape; NaN where the nominal is not finite)."""
    difference = np.asarray(accel, dtype=float) - np.asarray(nominal, dtype=float)
    if difference.shape == (3,):  # one UAV: the norm's sum of squares, in its order, in Python floats
        x, y, z = difference.tolist()
        return np.float64(math.sqrt(x * x + y * y + z * z))
    return np.linalg.norm(difference, axis=-1)


def intervened(accel, nominal) -> np.ndarray:
    """Whether the command flown, ``accel``, differs from ``nominal`` by more than INTERVENTION_THRESHOLD
    (:func:`correction`; a non-finite nominal, replaced by braking, counts).  Bool, the leading shape."""
    return _beyond_threshold(correction(accel, nominal))


def _beyond_threshold(change: np.ndarray) -> np.ndarray:
    """change (m/s^2) > INTERVENTION_THRESHOLD, NaN included."""
    return ~(change <= INTERVENTION_THRESHOLD)


_STATUS_OF_OUTCOME = {
    _core.NOMINAL: STATUSES.index("nominal"),
    _core.CLOSED_FORM: STATUSES.index("solved_closed_form"),
    _core.RECOVERY: STATUSES.index("recovery"),
    _core.BLENDED: STATUSES.index("blended"),
    _core.BRAKING: STATUSES.index("backup_braking"),
    _core.BRAKING_UNSAFE: STATUSES.index("backup_emergency"),
    _core.RECOVERING: STATUSES.index("relaxed"),
}
_BRAKING_PATH_OUTCOMES = {  # outcome: (status, state_safe)
    _core.BLENDED: ("blended", True),
    _core.BRAKING: ("backup_braking", True),
    _core.BRAKING_UNSAFE: ("backup_emergency", False),
    _core.RECOVERING: ("relaxed", False),
}
# the core's outcomes that _filter_packed finishes (a solver, or a brake), UAV by UAV
_OUTCOMES_FINISHED_HERE = (_core.NEEDS_SOLVER, _core.CLOSED_FORM_REJECTED, _core.NOMINAL_NOT_FINITE)


@dataclass
class ShieldResult:
    """Outcome for one UAV.  Accelerations in the global frame, m/s^2."""

    accel: np.ndarray
    nominal: np.ndarray
    slack: float
    status: str
    # False when the current state was found outside the safe set; checked only where no QP answer was
    # accepted (backup_braking, relaxed, backup_emergency) and False for recovery; otherwise True unchecked
    state_safe: bool
    rows: int  # constraint rows after pruning
    solve_us: float  # time inside the QP solver(s) (closed form included) for this call, microseconds
    # the step the dynamics fly for ``accel`` (braking path: a nominal beyond the a_max ball or v_max is
    # clipped as corridor_safe.core.kinematics.integrate clips it): the command this UAV commits to, which
    # the UAVs deciding after it pass as ``committed``; None where it is ``accel`` itself
    flown: np.ndarray | None = None

    @property
    def committed(self) -> np.ndarray:
        """The step this UAV commits to (m/s^2): ``flown``, else ``accel``."""
        return self.accel if self.flown is None else self.flown

    @property
    def correction(self) -> float:
        """|accel - nominal|, m/s^2 (:func:`correction`)."""
        return float(correction(self.accel, self.nominal))

    @property
    def intervened(self) -> bool:
        """|accel - nominal| > INTERVENTION_THRESHOLD (:func:`intervened`)."""
        return bool(intervened(self.accel, self.nominal))

    @property
    def backup(self) -> bool:
        return self.status in BACKUP_STATUSES


@dataclass
class BatchShieldResult:
    """Outcome for every UAV of a batch; accelerations in the global frame, m/s^2.  UAVs not flying have
    status -1 and correction 0."""

    accel: np.ndarray  # (E, M, 3)
    correction: np.ndarray  # (E, M) |accel - nominal| (:func:`correction`), m/s^2
    backup: np.ndarray  # (E, M) bool
    slack: np.ndarray  # (E, M)
    status: np.ndarray  # (E, M) index into STATUSES (-1 for UAVs not flying)
    solve_us: float = 0.0
    counts: dict = field(default_factory=dict)

    @property
    def intervened(self) -> np.ndarray:
        """(E, M) bool: correction > INTERVENTION_THRESHOLD (:func:`intervened`)."""
        return _beyond_threshold(self.correction)


def pack_routes(ra: RouteArrays) -> np.ndarray:
    """The routes as the core's binding reads them: (E, K, 20) float64, per corridor kind, origin (3),
    rotation (9, row-major, columns = local axes), length, major radius, angle, tube radius, end centre (3)
    (global frame, m and rad).  Rows past a route's n_corridors are padding."""
    e, k = ra.kind.shape
    return np.concatenate(
        [
            ra.kind[..., None].astype(float),
            ra.origin,
            ra.rotation.reshape(e, k, 9),
            ra.length[..., None],
            ra.major_radius[..., None],
            ra.angle[..., None],
            ra.tube_radius[..., None],
            ra.params[..., PARAM_END],
        ],
        axis=-1,
    )


def _route_of(ra: RouteArrays, env: int) -> np.ndarray:
    """Environment ``env``'s packed route (n_corridors, 20), contiguous."""
    return np.ascontiguousarray(pack_routes(ra)[env, : int(ra.n_corridors[env])])


def _objects(k: int, obj_pos, obj_vel, cooperative, mobile):
    """Sensed objects as contiguous arrays: pos, vel (k, 3) float64, cooperative, mobile (k,) bool."""
    as_float = np.ascontiguousarray
    pos = np.zeros((0, 3)) if obj_pos is None else as_float(obj_pos, dtype=float).reshape(k, 3)
    vel = np.zeros((k, 3)) if obj_vel is None else as_float(obj_vel, dtype=float).reshape(k, 3)
    coop = np.zeros(k, bool) if cooperative is None else as_float(cooperative, dtype=bool).reshape(k)
    mob = mobile_flags(vel, coop) if mobile is None else as_float(mobile, dtype=bool).reshape(k)
    return pos, vel, coop, mob


class CBFShield:
    """Filter a nominal acceleration into a safe one.  ``backend``: "osqp" (default) or any qpsolvers
    solver name ("daqp", "quadprog", ...) for the problems the closed form declines.  ``closed_form``: try
    the exact optimum with at most three binding rows before the solver."""

    def __init__(self, config: ShieldConfig | None = None, backend: str = "osqp", closed_form: bool = True):
        self.config = config or ShieldConfig()
        self.backend = backend
        self.closed_form = closed_form
        if backend != "osqp":
            import qpsolvers

            if backend not in qpsolvers.available_solvers:
                raise ValueError(
                    f"backend must be 'osqp' or an installed qpsolvers solver {qpsolvers.available_solvers}, "
                    f"got {backend!r}"
                )
        self._core = _core.Shield(**self.config.core_settings())
        self._osqp: dict[int, OsqpQP] = {}  # by row capacity: OSQP's cost grows with pre-allocated rows
        self._route_cache: dict[int, tuple[Route, np.ndarray]] = {}
        self._solver_s = 0.0  # time spent inside the QP solver(s) during the current filter call
        if backend == "osqp":  # set up before flight, not at the first problem the closed form declines:
            for rows in OSQP_ROWS_AT_CONSTRUCTION:  # the first set-up in a process imports osqp and scipy
                self._osqp_for(rows)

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
        committed=None,
    ) -> ShieldResult:
        """Shield one UAV.  Global frame: pos (3,) m, vel (3,) m/s, accel_nominal (3,) m/s^2; ``route`` and
        the index of the current ``corridor``; sensed objects obj_pos, obj_vel (K, 3) flagged
        ``cooperative`` (UAVs running this shield) or ``mobile`` (moving non-cooperative objects; by
        default :func:`mobile_flags`).  ``committed`` (K, 3) m/s^2, braking path only: the commands the
        cooperative objects have committed to for this step (a NaN row: not decided yet; None: none) - see
        :mod:`corridor_safe.shields` for the order in which UAVs decide.  A nominal with a NaN or infinity is
        never flown: it brakes
        (``backup_braking``, outside the safe set ``backup_emergency``; ``recovery`` outside the route); a
        NaN or infinity in the state raises :class:`~corridor_safe.core.errors.ShieldInputError`."""
        k = 0 if obj_pos is None else len(obj_pos)
        as_float = np.ascontiguousarray
        return self._filter_packed(
            as_float(pos, dtype=float),
            as_float(vel, dtype=float),
            as_float(accel_nominal, dtype=float),
            self._packed_route(route),
            int(corridor),
            *_objects(k, obj_pos, obj_vel, cooperative, mobile),
            None if committed is None else as_float(committed, dtype=float).reshape(k, 3),
        )

    def _packed_route(self, route: Route) -> np.ndarray:
        cached = self._route_cache.get(id(route))
        if cached is None or cached[0] is not route:
            if len(self._route_cache) > 64:
                self._route_cache.clear()
            cached = (route, _route_of(RouteArrays.stack([route]), 0))
            self._route_cache[id(route)] = cached
        return cached[1]

    def _filter_packed(
        self, pos, vel, a_nom, route, corridor, obj_pos, obj_vel, coop, mobile, committed=None
    ) -> ShieldResult:
        outcome, ax, ay, az, sigma, rows, closed_form_us, problem, flown, _ = self._core.filter(
            route, corridor, pos, vel, a_nom, obj_pos, obj_vel, coop, mobile, self.closed_form, committed
        )
        if outcome in _BRAKING_PATH_OUTCOMES:
            status, safe = _BRAKING_PATH_OUTCOMES[outcome]
            return ShieldResult(np.array((ax, ay, az)), a_nom, 0.0, status, safe, rows, 0.0, np.array(flown))
        if outcome == _core.NOMINAL:
            braking_path = self.config.safe_set == "braking_path"
            return ShieldResult(
                a_nom.copy(),
                a_nom,
                0.0,
                "nominal",
                True,
                rows,
                0.0,
                np.array(flown) if braking_path else None,
            )
        if outcome == _core.CLOSED_FORM:
            accel = np.array((ax, ay, az))
            return ShieldResult(accel, a_nom, sigma, "solved_closed_form", True, rows, closed_form_us)
        if outcome == _core.RECOVERY:
            return ShieldResult(np.array((ax, ay, az)), a_nom, 0.0, "recovery", False, 0, 0.0)
        if outcome == _core.NOMINAL_NOT_FINITE:  # a NaN or infinity: nothing to filter or relax, so brake
            if self._core.state_safe(route, corridor, pos, vel, obj_pos, obj_vel, coop, mobile):
                brake = linear_braking(vel, self.config.kappa)
                return ShieldResult(brake, a_nom, 0.0, "backup_braking", True, 0, 0.0)
            brake = fail_safe_braking(vel, self.config.accel_offset, self.config.scenario.dt)
            return ShieldResult(brake, a_nom, 0.0, "backup_emergency", False, 0, 0.0)
        g, h, soft, is_object = problem
        qp = QPProblem(
            a_nom,
            np.frombuffer(g).reshape(-1, 3),
            np.frombuffer(h),
            np.frombuffer(soft, bool),
            self.config.slack_weight,
            np.frombuffer(is_object, bool),
        )
        self._solver_s = closed_form_us * 1e-6
        if outcome == _core.NEEDS_SOLVER:
            sol, polished = self._solver_accepted(qp)
            if sol is not None and self._core.recheck(
                route, corridor, pos, vel, sol.a, obj_pos, obj_vel, coop
            ):
                status = "solved_polished" if polished else "solved"
                return ShieldResult(sol.a, a_nom, sol.sigma, status, True, rows, self._solver_s * 1e6)
        # (outcome CLOSED_FORM_REJECTED: the exact optimum failed the re-check; no solver would do better)
        if self._core.state_safe(route, corridor, pos, vel, obj_pos, obj_vel, coop, mobile):
            brake = linear_braking(vel, self.config.kappa)
            return ShieldResult(brake, a_nom, 0.0, "backup_braking", True, rows, self._solver_s * 1e6)
        # Already outside the safe set: the best escape that keeps the corridor rows, re-checked against
        # the route and the balls only (the predicted objects are what it escapes from).
        relaxed = QPProblem(qp.a_nominal, qp.g, qp.h, qp.soft | qp.is_object, qp.slack_weight, qp.is_object)
        sol, _ = self.solve_accepted(relaxed)
        no_objects = obj_pos[:0], obj_vel[:0], coop[:0]
        us = self._solver_s * 1e6
        if sol is not None and self._core.recheck(route, corridor, pos, vel, sol.a, *no_objects):
            return ShieldResult(sol.a, a_nom, sol.sigma, "relaxed", False, rows, us)
        brake = fail_safe_braking(vel, self.config.accel_offset, self.config.scenario.dt)
        return ShieldResult(brake, a_nom, 0.0, "backup_emergency", False, rows, us)

    # ------------------------------------------------------------------ the QP
    def build_problem(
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
    ) -> tuple[QPProblem, np.ndarray]:
        """The pruned, unit-normalised, tightened QP of one UAV (arguments as :meth:`filter`), and the mask
        of its object rows (softened when relaxing)."""
        k = 0 if obj_pos is None else len(obj_pos)
        a_nom = np.ascontiguousarray(accel_nominal, dtype=float)
        g, h, soft, is_object = self._core.build_problem(
            self._packed_route(route),
            int(corridor),
            np.ascontiguousarray(pos, dtype=float),
            np.ascontiguousarray(vel, dtype=float),
            a_nom,
            *_objects(k, obj_pos, obj_vel, cooperative, mobile),
        )
        problem = QPProblem(
            a_nom,
            np.frombuffer(g).reshape(-1, 3),
            np.frombuffer(h),
            np.frombuffer(soft, bool),
            self.config.slack_weight,
            np.frombuffer(is_object, bool),
        )
        return problem, problem.is_object

    def solve_closed_form(self, problem: QPProblem) -> QPSolution | None:
        """The C core's exact optimum when at most three rows bind at it (proved by the KKT conditions),
        else None (status "closed_form")."""
        found = self._core.closed_form(
            np.ascontiguousarray(problem.g, dtype=float),
            np.ascontiguousarray(problem.h, dtype=float),
            np.ascontiguousarray(problem.soft, dtype=bool),
            np.ascontiguousarray(problem.a_nominal, dtype=float),
            None if problem.is_object is None else np.ascontiguousarray(problem.is_object, dtype=bool),
        )
        if found is None:
            return None
        return QPSolution(True, np.array(found[:3]), found[3], "closed_form")

    def solve_accepted(self, problem: QPProblem) -> tuple[QPSolution | None, bool]:
        """The closed form (with ``closed_form``), else the solver: see :meth:`_solver_accepted`.  Returns
        (solution or None, polished)."""
        if self.closed_form:
            t0 = time.perf_counter()
            sol = self.solve_closed_form(problem)
            self._solver_s += time.perf_counter() - t0
            if sol is not None:
                return sol, False
        return self._solver_accepted(problem)

    def _solver_accepted(self, problem: QPProblem) -> tuple[QPSolution | None, bool]:
        """Solve; accept only a *solved* status with every row holding to ``accept_tol``, re-solving once
        with polishing (OSQP) when a solved first answer misses."""
        tol = self.config.accept_tol
        for polish in (False, True) if self.backend == "osqp" else (False,):
            t0 = time.perf_counter()
            try:
                sol = self.solve(problem, polish)
            finally:
                self._solver_s += time.perf_counter() - t0
            if sol.ok and problem.violation(sol.a, sol.sigma) <= tol:
                return sol, polish
            if not sol.ok:  # infeasible or out of iterations: OSQP polishes only a solved problem, so a
                break  # re-solve with polishing (same warm start, same rho) would end the same way
        return None, False

    def solve(self, problem: QPProblem, polish: bool = False) -> QPSolution:
        """One solve of ``problem`` by the backend (OSQP: with polishing when ``polish``), unchecked.  A
        problem of many rows is solved on a working set of them (the same optimum at a bounded cost:
        :func:`~corridor_safe.shields.working_set.solve_on_working_set`)."""
        if self.backend == "osqp":
            return solve_on_working_set(problem, lambda p: self._osqp_for(len(p.h)).solve(p, polish=polish))
        return solve_on_working_set(problem, lambda p: solve_qpsolvers(p, self.backend))

    @property
    def osqp_capacities(self) -> tuple[int, ...]:
        """Row capacities of the OSQP instances set up so far (ascending)."""
        return tuple(sorted(self._osqp))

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

    # ------------------------------------------------------------------ checks
    def state_is_safe(
        self, pos, vel, ra: RouteArrays, env: int, corridor: int, obj_pos, obj_vel, cooperative, mobile
    ) -> bool:
        """Whether the state is in the safe set, on the true geometry (``cs_state_safe``).  Braking path:
        the backup's own path passes ``cs_path_safe`` (moving non-cooperative objects aside).  Linear
        braking: |v| <= v_cap, the stop segment inside the route, and the relative stop segment to every
        static object and cooperative UAV at least D from it.  Route ``env`` of ``ra``; objects as in
        :meth:`filter`."""
        k = len(obj_pos)
        return self._core.state_safe(
            _route_of(ra, env),
            int(corridor),
            np.ascontiguousarray(pos, dtype=float),
            np.ascontiguousarray(vel, dtype=float),
            *_objects(k, obj_pos, obj_vel, cooperative, mobile),
        )

    def inside_route(self, points, ra: RouteArrays, env: int, corridor: int) -> np.ndarray:
        """(n,) bool: global points (n, 3) inside corridor ``corridor`` of route ``env`` or one of the three
        after it, or past the final end plane inside the straight extension of the last tube (arrived)."""
        points = np.ascontiguousarray(points, dtype=float).reshape(-1, 3)
        inside = np.zeros(len(points), bool)
        self._core.inside_route(_route_of(ra, env), int(corridor), points, inside)
        return inside

    # ------------------------------------------------------------------ many UAVs
    def filter_batch(self, traffic: TrafficState, accel_nominal: np.ndarray) -> BatchShieldResult:
        """Shield every flying UAV of every environment (global frame, accel_nominal (E, M, 3) m/s^2) in
        one call into the core; the few problems its closed form declines are solved here, UAV by UAV.

        Each UAV uses only what it senses (``traffic.sensed_*``): objects flagged cooperative (UAVs) or
        mobile (non-cooperative objects with non-zero velocity).
        """
        t = traffic
        a_nom = np.ascontiguousarray(accel_nominal, dtype=float)
        out = a_nom.copy()
        e_n, m_n = t.flying.shape
        outcome = np.full((e_n, m_n), -1, np.int8)
        slack = np.zeros((e_n, m_n))
        rows = np.zeros((e_n, m_n), np.int64)
        routes = pack_routes(t.route_arrays)
        body_pos = np.ascontiguousarray(t.body_pos, dtype=float)
        body_vel = np.ascontiguousarray(t.body_vel, dtype=float)
        body_uav = np.ascontiguousarray(t.body_is_uav, dtype=bool)
        body_mobile = np.ascontiguousarray(mobile_flags(body_vel, body_uav))
        index = np.ascontiguousarray(t.sensed_index, dtype=np.int64)
        valid = np.ascontiguousarray(t.sensed_valid, dtype=bool)
        pos = np.ascontiguousarray(t.pos, dtype=float)
        vel = np.ascontiguousarray(t.vel, dtype=float)
        corridor = np.ascontiguousarray(t.corridor, dtype=np.int64)
        solve_us = self._core.filter_batch(
            routes,
            np.ascontiguousarray(t.route_arrays.n_corridors, dtype=np.int64),
            pos,
            vel,
            a_nom,
            corridor,
            np.ascontiguousarray(t.flying, dtype=bool),
            index,
            valid,
            body_pos,
            body_vel,
            body_uav,
            body_mobile,
            self.closed_form,
            out,
            outcome,
            slack,
            rows,
        )
        status = np.full((e_n, m_n), -1, np.int8)
        for code, index_of_status in _STATUS_OF_OUTCOME.items():
            status[outcome == code] = index_of_status
        backup = np.zeros((e_n, m_n), bool)
        for e, m in zip(*np.nonzero(np.isin(outcome, _OUTCOMES_FINISHED_HERE))):
            idx = index[e, m][valid[e, m]]
            r = self._filter_packed(
                pos[e, m],
                vel[e, m],
                a_nom[e, m],
                np.ascontiguousarray(routes[e, : int(t.route_arrays.n_corridors[e])]),
                int(corridor[e, m]),
                body_pos[e, idx],
                body_vel[e, idx],
                body_uav[idx],
                body_mobile[e, idx],
            )
            out[e, m] = r.accel
            backup[e, m], slack[e, m] = r.backup, r.slack
            status[e, m] = STATUSES.index(r.status)
            solve_us += r.solve_us
        backup |= np.isin(outcome, (_core.BRAKING, _core.BRAKING_UNSAFE))
        counts = {name: int((status == i).sum()) for i, name in enumerate(STATUSES)}
        delta = np.where(outcome >= 0, correction(out, a_nom), 0.0)
        return BatchShieldResult(out, delta, backup, slack, status, solve_us, counts)
