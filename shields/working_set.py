"""Bounded solver cost for problems with many rows: the shield's QP solved on a working set of its rows.

A UAV among thousands of sensed objects has thousands of object rows that some |a| <= a_max could violate
(the C core drops only those none can: see ``cs_build_problem``), yet the optimum of the 4-variable QP
(``a`` and the shared slack ``sigma``; :mod:`corridor_safe.shields.qp`) is fixed by a handful of them.
:func:`solve_on_working_set` solves the QP on a subset ``W`` of the rows, then checks the answer against
**every** row and adds the rows it violates, until none is violated:

* exact: the QP restricted to ``W`` is a relaxation of the full QP (same strictly convex objective, fewer
  constraints), so an optimum of the relaxation that satisfies every row is the optimum of the full QP,
  and an infeasible relaxation proves the full QP infeasible.  No row is dropped from the answer's test:
  the shield's acceptance (every row holding to ``accept_tol``, then the re-check on the true next state)
  runs on the full problem as before;
* bounded: at most :data:`MAX_ROUNDS` solves of at most :data:`ROWS_PER_ROUND` rows per round added;
  when the bound is reached before every row holds, the result is a failed solve (status
  ``"working_set_limit"``), which the shield handles as any failed solve (linear braking from a safe
  state, else the relaxed rows, else the bounded emergency brake);
* invisible for small problems: up to :data:`WHOLE_PROBLEM_ROWS` rows (about 40 sensed objects; 20 objects
  give at most 48 rows on recorded flights) the whole problem goes to the solver, exactly as before.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .qp import QPProblem, QPSolution

__all__ = ["WHOLE_PROBLEM_ROWS", "ROWS_PER_ROUND", "MAX_ROUNDS", "row_violations", "solve_on_working_set"]

WHOLE_PROBLEM_ROWS = 128  # problems up to this many rows are solved whole
ROWS_PER_ROUND = 48  # rows in the first working set, and at most this many added per round
MAX_ROUNDS = 8  # solves per problem at most (so at most 384 rows in the last one)


def row_violations(problem: QPProblem, a: np.ndarray, sigma: float) -> np.ndarray:
    """(n,) violation of each row at (a, sigma), m/s^2 (<= 0: the row holds)."""
    return problem.g @ a - np.where(problem.soft, sigma, 0.0) - problem.h


def _subproblem(problem: QPProblem, rows: np.ndarray) -> QPProblem:
    return QPProblem(
        problem.a_nominal, problem.g[rows], problem.h[rows], problem.soft[rows], problem.slack_weight
    )


def _most_violated(violation: np.ndarray, count: int) -> np.ndarray:
    """Indices of the ``count`` largest entries (all of them when fewer), in index order."""
    if len(violation) <= count:
        return np.arange(len(violation))
    return np.sort(np.argpartition(violation, -count)[-count:])


def solve_on_working_set(problem: QPProblem, solve: Callable[[QPProblem], QPSolution]) -> QPSolution:
    """``solve(problem)`` for a problem of up to :data:`WHOLE_PROBLEM_ROWS` rows, else the same optimum by
    working-set rounds (module docstring).  The first working set is the rows the nominal command violates
    most; each round adds the rows the last answer violates most (only rows outside the working set, by
    any positive amount)."""
    n = len(problem.h)
    if n <= WHOLE_PROBLEM_ROWS:
        return solve(problem)
    in_set = np.zeros(n, bool)
    in_set[_most_violated(row_violations(problem, problem.a_nominal, 0.0), ROWS_PER_ROUND)] = True
    for _ in range(MAX_ROUNDS):
        sol = solve(_subproblem(problem, np.flatnonzero(in_set)))
        if not sol.ok:  # the relaxation infeasible (so is the full problem) or the solver out of iterations
            return sol
        violation = np.where(in_set, -np.inf, row_violations(problem, sol.a, sol.sigma))
        outside = int(np.count_nonzero(violation > 0.0))
        if outside == 0:
            return sol
        in_set[_most_violated(violation, min(outside, ROWS_PER_ROUND))] = True
    return QPSolution(False, sol.a, sol.sigma, "working_set_limit")
