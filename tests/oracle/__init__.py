"""The readable specification of the safety shield: its rows, its closed-form QP, its cvxpy statement and
its decision order, in numpy.  Production runs the C core (shields/core); this package is what the core
is checked against (golden vectors in tests/core, random states in tests/safety)."""

from .qp import QPProblem, QPSolution, solve_closed_form, solve_spec
from .rows import CorridorShape, corridor_rows, object_rows, route_shapes, speed_row
from .shield import LINEAR_BRAKING, OracleCase, OracleProblem, OracleResult, OracleShield

__all__ = [
    "CorridorShape",
    "LINEAR_BRAKING",
    "OracleCase",
    "OracleProblem",
    "OracleResult",
    "OracleShield",
    "QPProblem",
    "QPSolution",
    "corridor_rows",
    "object_rows",
    "route_shapes",
    "solve_closed_form",
    "solve_spec",
    "speed_row",
]
