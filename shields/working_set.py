"""Bounded solver cost for problems with many object rows: the shield's QP solved on a working set.

A UAV among thousands of sensed objects has thousands of object rows that some |a| <= a_max could violate
(the C core drops only those none can: see ``cs_build_problem``), yet the optimum of the 4-variable QP
(``a`` and the shared slack ``sigma``; :mod:`corridor_safe.shields.qp`) is fixed by a handful of them.
:func:`solve_on_working_set` solves the QP on a working set ``W`` (every row that is not an object row,
plus some object rows), then checks the answer against **every** row and adds the object rows it violates,
until none is violated:

* exact: the QP restricted to ``W`` is a relaxation of the full QP (same strictly convex objective, fewer
  constraints), so an optimum of the relaxation that satisfies every row is the optimum of the full QP,
  and an infeasible relaxation proves the full QP infeasible.  No row is dropped from the answer's test:
  the shield's acceptance (every row holding to ``accept_tol``, then the re-check on the true next state)
  runs on the full problem as before;
* bounded: at most :data:`MAX_ROUNDS` solves, each adding at most :data:`ROWS_PER_ROUND` object rows; when
  the bound is reached before every row holds, the result is a failed solve (status
  ``"working_set_limit"``), which the shield handles as any failed solve (linear braking from a safe
  state, else the relaxed rows, else the bounded emergency brake);
* invisible for ordinary problems: with at most :data:`WHOLE_OBJECT_ROWS` object rows (24 sensed
  objects), or without an ``is_object`` mask, the whole problem goes to the solver, exactly as before;
* small rounds: OSQP's time per solve grows with its rows while its iterations do not fall with more of
  them, so rounds of 12 rows cost less than rounds of 48 (``lab/scripts/bench_object_count.py`` times
  ``act()`` on crowded views).

The C core's closed form (``cs_closed_form``) takes problems with many object rows on a working set by the
same rule.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .qp import QPProblem, QPSolution

__all__ = ["WHOLE_OBJECT_ROWS", "ROWS_PER_ROUND", "MAX_ROUNDS", "row_violations", "solve_on_working_set"]

WHOLE_OBJECT_ROWS = 48  # problems with at most this many object rows are solved whole
ROWS_PER_ROUND = 12  # object rows in the first working set, and at most this many added per round
MAX_ROUNDS = 16  # solves per problem at most (so at most 192 object rows in the last one)


def row_violations(problem: QPProblem, a: np.ndarray, sigma: float) -> np.ndarray:
    """(n,) violation of each row at (a, sigma), m/s^2 (<= 0: the row holds)."""
    return problem.g @ a - np.where(problem.soft, sigma, 0.0) - problem.h


def _subproblem(problem: QPProblem, rows: np.ndarray) -> QPProblem:
    return QPProblem(
        problem.a_nominal,
        problem.g[rows],
        problem.h[rows],
        problem.soft[rows],
        problem.slack_weight,
        None if problem.is_object is None else problem.is_object[rows],
    )


def _add_most_violated(in_set: np.ndarray, violation: np.ndarray, count: int) -> None:
    """Add to ``in_set`` the ``count`` rows of largest ``violation`` (all of them when fewer)."""
    if len(violation) <= count:
        in_set[:] = True
    else:
        in_set[np.argpartition(violation, -count)[-count:]] = True


def solve_on_working_set(problem: QPProblem, solve: Callable[[QPProblem], QPSolution]) -> QPSolution:
    """``solve(problem)`` for a problem of at most :data:`WHOLE_OBJECT_ROWS` object rows (or no
    ``is_object`` mask), else the same optimum by working-set rounds (module docstring).  The first
    working set holds every row but the object rows, and the object rows the nominal command violates
    most; each round adds the object rows outside it that the last answer violates most (by any positive
    amount)."""
    movable = problem.is_object
    if movable is None or np.count_nonzero(movable) <= WHOLE_OBJECT_ROWS:
        return solve(problem)
    objects = np.flatnonzero(movable)
    chosen = np.zeros(len(objects), bool)
    _add_most_violated(chosen, row_violations(problem, problem.a_nominal, 0.0)[objects], ROWS_PER_ROUND)
    for _ in range(MAX_ROUNDS):
        in_set = ~movable
        in_set[objects[chosen]] = True
        sol = solve(_subproblem(problem, np.flatnonzero(in_set)))
        if not sol.ok:  # the relaxation infeasible (so is the full problem) or the solver out of iterations
            return sol
        violation = np.where(chosen, -np.inf, row_violations(problem, sol.a, sol.sigma)[objects])
        outside = int(np.count_nonzero(violation > 0.0))
        if outside == 0:
            return sol
        _add_most_violated(chosen, violation, min(outside, ROWS_PER_ROUND))
    return QPSolution(False, sol.a, sol.sigma, "working_set_limit")
