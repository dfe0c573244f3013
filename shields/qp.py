"""The shield's QP and its solvers.

    minimise  |a - a_nom|^2 + w sigma^2
    s.t.      G_hard a <= h_hard,   G_soft a - sigma <= h_soft,   sigma >= 0

``a`` is the acceleration (3), ``sigma`` one slack shared by the soft (mobile-NCFO) rows.
``solve_closed_form`` is the exact optimum for the common case that at most three rows bind (it proves
itself by the KKT conditions, else returns None).  ``OsqpQP`` sets OSQP up once with a fixed sparsity
pattern (every row pre-allocated, unused rows with infinite bounds) and then only calls ``update`` and
``solve`` with a warm start; ``solve_spec`` states the very same problem in cvxpy (the readable
specification tests compare against); ``solve_qpsolvers`` runs it through qpsolvers.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import os
import sys
from dataclasses import dataclass

import numpy as np

__all__ = [
    "QPProblem",
    "QPSolution",
    "solve_closed_form",
    "OsqpQP",
    "solve_spec",
    "solve_qpsolvers",
    "c_stdout_silenced",
]


RHO_INITIAL = (
    0.1  # OSQP's ADMM step size at the start of every solve (OSQP's default; it adapts within a solve)
)


@dataclass
class QPProblem:
    a_nominal: np.ndarray  # (3,)
    g: np.ndarray  # (n, 3)
    h: np.ndarray  # (n,)
    soft: np.ndarray  # (n,) bool
    slack_weight: float

    def violation(self, a: np.ndarray, sigma: float = 0.0) -> float:
        """Largest row violation of (a, sigma) (<= 0 when every row holds)."""
        lhs = self.g @ a - np.where(self.soft, sigma, 0.0)
        return float((lhs - self.h).max(initial=-np.inf))


@dataclass
class QPSolution:
    ok: bool
    a: np.ndarray
    sigma: float
    status: str


MAX_CANDIDATE_ROWS = 12  # rows the closed form combines into active sets (more go to the solver)
INITIAL_POOL_ROWS = 6  # of them, rows violated by the nominal (the rest: rows its candidates violate)
SEARCH_STEPS = 6  # local-search steps after the enumeration (each adds the most violated row)
CLOSED_FORM_TOL = 1e-9  # largest residual of a row the closed form accepts at its optimum


@functools.cache
def _subsets(n: int, k: int) -> np.ndarray:
    """All k-subsets of range(n) as columns of a (k, C(n, k)) index array."""
    return np.array(list(itertools.combinations(range(n), k)), dtype=np.intp).reshape(-1, k).T


def _multipliers(gram: np.ndarray, excess: np.ndarray, sets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve (A_S W^-1 A_S') mu = excess_S for every set S (columns of ``sets``, 1 to 3 rows) with the
    explicit inverse of the symmetric k x k Gram block.  Returns mu (k, P) and the sets whose rows are
    independent enough for unique multipliers (determinant > 1e-9; the Gram rows are about unit)."""
    if len(sets) == 1:
        (i,) = sets
        det = gram[i, i]
        regular = det > 1e-9
        return (excess[i] / np.where(regular, det, 1.0))[None], regular
    if len(sets) == 2:
        i, j = sets
        a, b, d = gram[i, i], gram[j, j], gram[i, j]
        det = a * b - d * d
        regular = det > 1e-9
        mu = np.array([b * excess[i] - d * excess[j], a * excess[j] - d * excess[i]]) / np.where(
            regular, det, 1.0
        )
        return mu, regular
    i, j, k = sets
    a, b, c = gram[i, i], gram[j, j], gram[k, k]
    d, e, f = gram[i, j], gram[i, k], gram[j, k]
    c11, c12, c13 = b * c - f * f, e * f - d * c, d * f - b * e  # cofactors (symmetric)
    c22, c23, c33 = a * c - e * e, d * e - a * f, a * b - d * d
    det = a * c11 + d * c12 + e * c13
    regular = det > 1e-9
    r1, r2, r3 = excess[i], excess[j], excess[k]
    mu = np.array(
        [c11 * r1 + c12 * r2 + c13 * r3, c12 * r1 + c22 * r2 + c23 * r3, c13 * r1 + c23 * r2 + c33 * r3]
    ) / np.where(regular, det, 1.0)
    return mu, regular


def _candidates(rows, weighted, excess, pool, k):
    """Every k-subset S of the rows ``pool`` taken as equalities: multipliers mu (k, P), dual feasibility
    (independent rows, mu >= 0) (P,), the row residuals A x - b of each candidate x (rows, P), and the
    subsets as row indices (k, P)."""
    sets = _subsets(len(pool), k)  # (k, P), positions in the pool
    cross = rows @ weighted[pool].T  # (rows, c): a_r . W^-1 a_p
    mu, feasible = _multipliers(cross[pool], excess[pool], sets)
    slack = excess[:, None] - cross[:, sets[0]] * mu[0]  # (rows, P): A x - b
    for s in range(1, k):
        slack -= cross[:, sets[s]] * mu[s]
    feasible &= (mu >= 0.0).all(axis=0)  # (a single row the nominal satisfies, in the search, has mu < 0)
    return mu, feasible, slack, pool[sets]


def solve_closed_form(
    problem: QPProblem, max_active: int = 3, tol: float = CLOSED_FORM_TOL
) -> QPSolution | None:
    """The exact optimum when at most ``max_active`` (<= 3) rows bind at it, or None.

    Over x = (a, sigma) the rows are A x <= b (soft rows carry -sigma, and -sigma <= 0 is one more row;
    without soft rows x = a) and the objective is (x - x0)' W (x - x0), x0 = (a_nom, 0), W = diag(1, 1, 1, w).
    For a set S of rows taken as equalities the minimiser is x = x0 - W^-1 A_S' mu with
    (A_S W^-1 A_S') mu = A_S x0 - b_S.  If mu >= 0 and x satisfies every row, x is a KKT point of the full
    problem, hence its unique optimum (the objective is strictly convex): the check proves the answer,
    however S was guessed.  Sets of 1, 2, 3 rows are tried in turn, drawn from the ``INITIAL_POOL_ROWS``
    rows the nominal violates most and, for larger sets, the rows the previous size's candidates violate
    (at most ``MAX_CANDIDATE_ROWS`` in all).  Then, for at most ``SEARCH_STEPS`` steps, a local search:
    the row that the best dual-feasible candidate so far (the least violating) violates most joins its
    set, and the subsets of that union which keep the new row are tried.
    ``tol`` (m/s^2) absorbs rounding on the rows that pass through the candidate; the shield's rows are
    tightened by far more.
    """
    with_slack = bool(problem.soft.any())
    if with_slack:
        n = len(problem.h)
        rows = np.empty((n + 1, 4))
        rows[:n, :3] = problem.g
        rows[:n, 3] = np.where(problem.soft, -1.0, 0.0)
        rows[n] = (0.0, 0.0, 0.0, -1.0)
        x0 = np.concatenate([problem.a_nominal, [0.0]])
        bounds = np.concatenate([problem.h, [0.0]])
        weighted = rows * np.array([1.0, 1.0, 1.0, 1.0 / problem.slack_weight])  # rows of A W^-1
    else:
        rows = weighted = problem.g
        x0, bounds = problem.a_nominal, problem.h
    excess = rows @ x0 - bounds
    pool = np.flatnonzero(excess > 0.0)
    if len(pool) == 0:
        return QPSolution(True, problem.a_nominal.copy(), 0.0, "closed_form")

    def answer(mu, members):
        x = x0 - mu @ weighted[members]
        return QPSolution(True, x[:3], max(float(x[3]), 0.0) if with_slack else 0.0, "closed_form")

    max_active = min(max_active, 3)
    no_candidate = (np.inf, None, None)  # (largest residual, rows of the set, the row it violates most)

    def least_violating(best, feasible, slack, largest, members, allowed=True):
        """The better of ``best`` and the least violating dual-feasible candidate (among ``allowed``);
        ``largest``: each candidate's largest residual."""
        worst = np.where(feasible & allowed, largest, np.inf)
        c = int(np.argmin(worst))
        return (worst[c], members[:, c], int(np.argmax(slack[:, c]))) if worst[c] < best[0] else best

    best = no_candidate
    if len(pool) > INITIAL_POOL_ROWS:  # the most violated rows first: they are the likeliest to bind
        pool = pool[np.argsort(-excess[pool])[:INITIAL_POOL_ROWS]]
    for k in range(1, max_active + 1):
        if k == 2 and with_slack and n not in pool:
            pool = np.concatenate([pool, [n]])  # with soft rows active, sigma >= 0 may bind too
        if len(pool) < k:
            break
        mu, feasible, slack, members = _candidates(rows, weighted, excess, pool, k)
        largest = slack.max(axis=0)
        kkt = np.flatnonzero(feasible & (largest <= tol))
        if len(kkt):
            return answer(mu[:, kkt[0]], members[:, kkt[0]])
        best = least_violating(best, feasible, slack, largest, members)
        # Grow the pool with the rows that the dual-feasible candidates violate, most violated first.
        worst = np.where(feasible, slack, -np.inf).max(axis=1)
        worst[pool] = -np.inf
        extra = np.flatnonzero(worst > tol)
        pool = np.concatenate([pool, extra[np.argsort(-worst[extra])]])[:MAX_CANDIDATE_ROWS]
    for _ in range(SEARCH_STEPS):
        if best[1] is None:
            return None
        union, new_row = np.append(best[1], best[2]), best[2]
        best = no_candidate
        for k in range(1, min(max_active, len(union)) + 1):
            mu, feasible, slack, members = _candidates(rows, weighted, excess, union, k)
            with_new = (members == new_row).any(axis=0)
            largest = slack.max(axis=0)
            kkt = np.flatnonzero(feasible & with_new & (largest <= tol))
            if len(kkt):
                return answer(mu[:, kkt[0]], members[:, kkt[0]])
            best = least_violating(best, feasible, slack, largest, members, with_new)
    return None


@contextlib.contextmanager
def c_stdout_silenced():
    """Redirect the process's C-level stdout (fd 1) to /dev/null (OSQP prints from C while polishing)."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


class OsqpQP:
    """OSQP, set up once for up to ``max_rows`` rows, then ``update`` + ``solve`` warm-started at the nominal.

    Polishing is off: OSQP 1.x prints "Polishing not needed" to stdout, and with eps 1e-6 on unit-norm rows
    they hold to a few 1e-7 anyway (measured).  The caller checks every row after the solve; ``solve(polish=True)`` re-solves with
    polishing under a C-level stdout redirect for the rare case that check fails.
    """

    def __init__(self, max_rows: int, eps: float, slack_weight: float):
        import osqp
        import scipy.sparse as sp

        self._osqp = osqp
        self.max_rows = max_rows
        self.n = max_rows + 1  # + the sigma >= 0 row
        p = sp.csc_matrix(np.diag([2.0, 2.0, 2.0, 2.0 * slack_weight]))
        # Fixed pattern: every row has entries in all four columns (explicit zeros where unused).
        self._dense = np.zeros((self.n, 4))
        self._dense[-1, 3] = 1.0
        a = sp.csc_matrix(np.ones((self.n, 4)))  # all entries stored, column-major
        self._rows_of_data = a.indices.copy()
        self._cols_of_data = np.repeat(np.arange(4), self.n)
        a.data[:] = self._dense[self._rows_of_data, self._cols_of_data]
        self._l = np.full(self.n, -np.inf)
        self._u = np.full(self.n, np.inf)
        self._l[-1], self._u[-1] = 0.0, np.inf
        # A fixed rho-adaptation interval: OSQP's default (0) times it from the set-up time, so iterates -
        # and answers - would depend on the machine's load.  Every 25 iterations also converges faster on
        # the shield's problems (the 48 of 2,000 bench views at 20 objects that reach OSQP: mean iterations
        # of the solved ones 556 -> 372, worst 4000 -> 675).  Infeasibility is declared at 1e-3 (OSQP:
        # 1e-4): that verdict only sends the UAV down the fallback order (braking backup or relaxation),
        # and it comes after 109 instead of 179 iterations on average.
        self._settings = dict(
            rho=RHO_INITIAL,
            verbose=False,
            polishing=False,
            warm_starting=True,
            eps_abs=eps,
            eps_rel=eps,
            eps_prim_inf=1e-3,
            adaptive_rho_interval=25,
            max_iter=4000,
        )
        self.model = osqp.OSQP()
        self.model.setup(p, np.zeros(4), a, self._l, self._u, **self._settings)
        self._polishing = False

    def solve(self, problem: QPProblem, polish: bool = False) -> QPSolution:
        m = len(problem.h)
        if m > self.max_rows:
            raise ValueError(f"{m} rows exceed the {self.max_rows} pre-allocated")
        dense = self._dense
        dense[:m, :3] = problem.g
        dense[:m, 3] = np.where(problem.soft, -1.0, 0.0)
        dense[m:-1] = 0.0
        u = self._u
        u[:m] = problem.h
        u[m:-1] = np.inf
        q = np.concatenate([-2.0 * problem.a_nominal, [0.0]])
        self.model.update(q=q, Ax=dense[self._rows_of_data, self._cols_of_data], l=self._l, u=u)
        # Warm start from the nominal command and the initial rho, never from the previous call's (another
        # UAV's) solution or adapted rho: the answer must depend on this problem alone (same inputs, same
        # command to rounding, in any order; tested).
        self.model.warm_start(x=np.concatenate([problem.a_nominal, [0.0]]), y=np.zeros(self.n))
        self.model.update_settings(rho=RHO_INITIAL)
        if polish != self._polishing:
            self.model.update_settings(polishing=polish)
            self._polishing = polish
        if polish:
            with c_stdout_silenced():
                res = self.model.solve(raise_error=False)
        else:
            res = self.model.solve(raise_error=False)
        ok = res.info.status_val == self._osqp.SolverStatus.OSQP_SOLVED and res.x is not None
        x = res.x if ok else np.zeros(4)
        return QPSolution(ok, np.array(x[:3]), max(float(x[3]), 0.0), str(res.info.status))


def solve_spec(problem: QPProblem) -> QPSolution:
    """The specification: the same QP written out in cvxpy (Clarabel), for tests and comparisons."""
    import cvxpy as cp

    a = cp.Variable(3)
    sigma = cp.Variable(nonneg=True)
    hard, soft = ~problem.soft, problem.soft
    constraints = []
    if hard.any():
        constraints.append(problem.g[hard] @ a <= problem.h[hard])
    if soft.any():
        constraints.append(problem.g[soft] @ a - sigma <= problem.h[soft])
    objective = cp.Minimize(cp.sum_squares(a - problem.a_nominal) + problem.slack_weight * cp.square(sigma))
    prob = cp.Problem(objective, constraints)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        return QPSolution(False, np.zeros(3), 0.0, f"solver error: {exc}")
    ok = prob.status == cp.OPTIMAL
    return QPSolution(
        ok, np.array(a.value) if ok else np.zeros(3), float(sigma.value) if ok else 0.0, prob.status
    )


def solve_qpsolvers(problem: QPProblem, solver: str) -> QPSolution:
    """The same QP through qpsolvers (daqp, quadprog, osqp, ...): a fresh problem each call.  Nothing is
    written to stderr: the matrices are handed over sparse to the solvers that take them sparse (no
    conversion warning), and a solver's warning about an unsolved problem is dropped - that outcome is
    the ``infeasible or failed`` status of the result, which the shield's fallback order handles."""
    import warnings

    from qpsolvers import dense_solvers, solve_qp

    g = np.concatenate([np.c_[problem.g, np.where(problem.soft, -1.0, 0.0)], [[0.0, 0.0, 0.0, -1.0]]])
    h = np.concatenate([problem.h, [0.0]])
    p = np.diag([2.0, 2.0, 2.0, 2.0 * problem.slack_weight])
    q = np.concatenate([-2.0 * problem.a_nominal, [0.0]])
    if solver not in dense_solvers:
        from scipy import sparse

        p, g = sparse.csc_matrix(p), sparse.csc_matrix(g)
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message=r".*(terminated with status|exited with status|returned exit flag)"
        )
        x = solve_qp(p, q, g, h, solver=solver)
    if x is None:
        return QPSolution(False, np.zeros(3), 0.0, "infeasible or failed")
    return QPSolution(True, np.asarray(x[:3]), max(float(x[3]), 0.0), "solved")
