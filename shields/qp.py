"""The shield's QP and its solvers.

    minimise  |a - a_nom|^2 + w sigma^2
    s.t.      G_hard a <= h_hard,   G_soft a - sigma <= h_soft,   sigma >= 0

``a`` is the acceleration (3), ``sigma`` one slack shared by the soft (mobile-NCFO) rows.
The exact closed form for at most three binding rows is the C core's (``cs_closed_form``); what it
declines goes to a solver here.  ``OsqpQP`` sets OSQP up once with a fixed sparsity pattern (every row
pre-allocated, unused rows with infinite bounds) and then only updates the data and solves, warm-started
at the nominal, with an answer that depends on the problem alone (see :meth:`OsqpQP.solve`);
``solve_qpsolvers`` runs the same problem through qpsolvers.  (The cvxpy statement of the problem, the
readable specification, lives in tests/oracle.)
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass

import numpy as np

__all__ = [
    "QPProblem",
    "QPSolution",
    "OsqpQP",
    "solve_qpsolvers",
    "c_stdout_silenced",
]


MAX_ITERATIONS = 10_000  # OSQP iterations per solve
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
    is_object: np.ndarray | None = None  # (n,) bool: rows of sensed objects (a working set may hold a subset)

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
    they hold to a few 1e-7 anyway (measured).  The caller checks every row after the solve;
    ``solve(polish=True)`` re-solves with polishing under a C-level stdout redirect for the rare case that
    check fails.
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
        # and answers - would depend on the machine's load; every 25 iterations also converges faster on the
        # shield's problems.  Infeasibility is declared at 1e-3 (OSQP: 1e-4): that verdict only sends the
        # UAV down the fallback order (braking backup or relaxation).  The iteration limit leaves room for
        # the slow relaxed problems of crowded states: where ADMM's rho adaptation makes a problem converge
        # in ~4,200 iterations on one rounding of its rows and in fewer on another, a limit at 4,000 turns
        # a rounding difference into a different decision.
        self._settings = dict(
            rho=RHO_INITIAL,
            verbose=False,
            polishing=False,
            warm_starting=True,
            eps_abs=eps,
            eps_rel=eps,
            eps_prim_inf=1e-3,
            adaptive_rho_interval=25,
            max_iter=MAX_ITERATIONS,
        )
        self._p_values = p.data.copy()  # the upper triangle of P, column-major: its diagonal
        self._zero_cost = np.zeros(4)
        self.model = osqp.OSQP()
        self.model.setup(p, self._zero_cost, a, self._l, self._u, **self._settings)
        self._polishing = False

    def solve(self, problem: QPProblem, polish: bool = False) -> QPSolution:
        """Solve ``problem`` (with polishing when ``polish``); the answer is a function of ``problem`` and
        ``polish`` alone, bit for bit, whatever this instance solved before (tested).

        OSQP re-equilibrates the data (Ruiz scaling, and a cost scaling that reads q) on every matrix
        update, after un-scaling what it stores, and it keeps the rho it adapted.  Updated naively, the
        stored P, q, l and u would carry the rounding of earlier problems' scalings and the new scaling
        would read the previous problem's q: answers that differ by ~1e-16 to 1e-13 with the history,
        enough for a seeded episode to diverge.  So every call sets, in this order: q to zero (exact under
        any scaling), P and A to their exact values (the scaling is recomputed from them and q = 0), then
        q, l and u (scaled by that scaling), the warm start (the nominal command, zero duals, never the
        previous UAV's solution) and the initial rho.
        """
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
        self.model.update(q=self._zero_cost)
        self.model.update(Px=self._p_values, Ax=dense[self._rows_of_data, self._cols_of_data])
        self.model.update(q=q, l=self._l, u=u)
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
