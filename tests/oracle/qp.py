"""The shield's QP, its closed-form solution and its cvxpy statement.

    minimise  |a - a_nom|^2 + w sigma^2
    s.t.      g_i . a <= h_i            (hard rows)
              g_i . a - sigma <= h_i    (soft rows: mobile non-cooperative objects; one shared slack)
              sigma >= 0

``a`` is the acceleration (m/s^2, global frame).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from corridor_safe.shields.qp import QPProblem, QPSolution

MAX_CANDIDATE_ROWS = 12  # rows the closed form combines into active sets
INITIAL_POOL_ROWS = 6  # of them, the rows the nominal violates most
SEARCH_STEPS = 6  # local-search steps after the enumeration
CLOSED_FORM_TOL = 1e-9  # m/s^2: the largest row residual accepted at a KKT point
REGULAR_DET = 1e-9  # a Gram block with determinant at most this has no unique multipliers


def _solve_symmetric(gram: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """Solve gram mu = rhs for a symmetric 1x1, 2x2 or 3x3 block by its adjugate (cofactors), or None
    when its determinant is at most REGULAR_DET."""
    k = len(rhs)
    if k == 1:
        det = gram[0, 0]
        return rhs / det if det > REGULAR_DET else None
    if k == 2:
        a, b, d = gram[0, 0], gram[1, 1], gram[0, 1]
        det = a * b - d * d
        if not det > REGULAR_DET:
            return None
        return np.array([b * rhs[0] - d * rhs[1], a * rhs[1] - d * rhs[0]]) / det
    a, b, c = gram[0, 0], gram[1, 1], gram[2, 2]
    d, e, f = gram[0, 1], gram[0, 2], gram[1, 2]
    c11, c12, c13 = b * c - f * f, e * f - d * c, d * f - b * e
    c22, c23, c33 = a * c - e * e, d * e - a * f, a * b - d * d
    det = a * c11 + d * c12 + e * c13
    if not det > REGULAR_DET:
        return None
    r1, r2, r3 = rhs
    return (
        np.array(
            [c11 * r1 + c12 * r2 + c13 * r3, c12 * r1 + c22 * r2 + c23 * r3, c13 * r1 + c23 * r2 + c33 * r3]
        )
        / det
    )


@dataclass
class _Candidate:
    """Rows ``members`` taken as equalities: multipliers ``mu``, every row's residual A x - b."""

    members: tuple[int, ...]
    mu: np.ndarray
    residual: np.ndarray

    @property
    def largest(self) -> float:
        return float(self.residual.max())

    @property
    def most_violated(self) -> int:
        return int(np.argmax(self.residual))


def _dual_feasible_candidates(rows, weighted, excess, pool, k):
    """Every k-subset of ``pool`` (in itertools.combinations order) whose Gram block is regular and whose
    multipliers are non-negative."""
    for positions in itertools.combinations(range(len(pool)), k):
        members = tuple(int(pool[p]) for p in positions)
        cross = rows @ weighted[list(members)].T  # (rows, k): a_r . W^-1 a_m
        mu = _solve_symmetric(cross[list(members)], excess[list(members)])
        if mu is None or not (mu >= 0.0).all():
            continue
        yield _Candidate(members, mu, excess - cross @ mu)


def solve_closed_form(problem: QPProblem, tol: float = CLOSED_FORM_TOL) -> QPSolution | None:
    """The exact optimum when at most three rows bind at it, or None.

    Over x = (a, sigma) (x = a without soft rows) the rows are A x <= b (soft rows carry -sigma, and
    -sigma <= 0 is one more row) and the objective is (x - x0)' W (x - x0), x0 = (a_nom, 0),
    W = diag(1, 1, 1, w).  For a set S of rows taken as equalities the minimiser is x = x0 - W^-1 A_S' mu
    with (A_S W^-1 A_S') mu = A_S x0 - b_S.  If mu >= 0 and every row holds to ``tol``, x is the KKT point
    of the strictly convex problem: its optimum, however S was found.

    The search: sets of 1, 2 and 3 rows from a pool that starts with the rows the nominal violates (in
    index order; the INITIAL_POOL_ROWS it violates most, most first, when there are more), gains the
    sigma row before the 2-sets when there are soft rows, and after each size the rows the dual-feasible
    candidates violate by more than ``tol`` (largest violation first), MAX_CANDIDATE_ROWS in all.  Then
    up to SEARCH_STEPS local-search steps: the row most violated by the least violating dual-feasible
    candidate so far (the first of equals) joins that candidate's set, and the subsets of the union
    containing the new row are tried.  The first candidate meeting the KKT conditions, in that order, is
    the answer.
    """
    with_slack = bool(problem.soft.any())
    n = len(problem.h)
    if with_slack:
        rows = np.zeros((n + 1, 4))
        rows[:n, :3] = problem.g
        rows[:n, 3] = np.where(problem.soft, -1.0, 0.0)
        rows[n, 3] = -1.0
        x0 = np.append(problem.a_nominal, 0.0)
        bounds = np.append(problem.h, 0.0)
        weighted = rows * np.array([1.0, 1.0, 1.0, 1.0 / problem.slack_weight])
    else:
        rows = weighted = problem.g
        x0, bounds = problem.a_nominal, problem.h
    excess = rows @ x0 - bounds
    violated = np.flatnonzero(excess > 0.0)
    if len(violated) == 0:
        return QPSolution(True, problem.a_nominal.copy(), 0.0, "closed_form")

    def answer(candidate: _Candidate) -> QPSolution:
        x = x0 - candidate.mu @ weighted[list(candidate.members)]
        return QPSolution(True, x[:3], max(float(x[3]), 0.0) if with_slack else 0.0, "closed_form")

    best: _Candidate | None = None  # the least violating dual-feasible candidate so far

    def better(candidate: _Candidate) -> bool:
        return best is None or candidate.largest < best.largest

    pool = list(violated)
    if len(pool) > INITIAL_POOL_ROWS:  # the most violated rows: the likeliest to bind
        pool = list(violated[np.argsort(-excess[violated], kind="stable")][:INITIAL_POOL_ROWS])
    for k in (1, 2, 3):
        if k == 2 and with_slack and n not in pool:
            pool.append(n)
        if len(pool) < k:
            break
        row_worst = np.full(len(excess), -np.inf)  # each row's largest residual over the candidates
        for candidate in _dual_feasible_candidates(rows, weighted, excess, pool, k):
            if candidate.largest <= tol:
                return answer(candidate)
            if better(candidate):
                best = candidate
            row_worst = np.maximum(row_worst, candidate.residual)
        row_worst[pool] = -np.inf
        extra = np.flatnonzero(row_worst > tol)
        pool = (pool + list(extra[np.argsort(-row_worst[extra], kind="stable")]))[:MAX_CANDIDATE_ROWS]
    for _ in range(SEARCH_STEPS):
        if best is None:
            return None
        new_row = best.most_violated
        union = [*best.members, new_row]
        best = None
        for k in range(1, min(3, len(union)) + 1):
            for candidate in _dual_feasible_candidates(rows, weighted, excess, union, k):
                if new_row not in candidate.members:
                    continue
                if candidate.largest <= tol:
                    return answer(candidate)
                if better(candidate):
                    best = candidate
    return None


def solve_spec(problem: QPProblem) -> QPSolution:
    """The QP written out in cvxpy (Clarabel): the specification the other solvers are held to."""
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
    qp = cp.Problem(objective, constraints)
    try:
        qp.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        return QPSolution(False, np.zeros(3), 0.0, f"solver error: {exc}")
    ok = qp.status == cp.OPTIMAL
    return QPSolution(
        ok, np.array(a.value) if ok else np.zeros(3), float(sigma.value) if ok else 0.0, qp.status
    )
