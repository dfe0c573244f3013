"""The production shield (CBFShield: the C core, OSQP for what the core hands on) against its readable
specification (tests.oracle) on seeded random states: the same status and row count for every state, and
the same command to 1e-9 m/s^2 - on routes near the origin, on routes 1e5 m from it (commands to 1e-7
there: the rows' rounding grows with the coordinates), and with 129 tube facets.

A command that OSQP computed (status solved or solved_polished, or relaxed when the closed form declined
the relaxed problem) is exact only to OSQP's tolerance (eps 1e-6 on unit rows): rows that differ by
rounding alone move it by up to 8.6e-7 m/s^2 (measured between the numpy reference and this oracle on
these states), so those commands are compared to SOLVER_TOL."""

from __future__ import annotations

import numpy as np
import pytest

from corridor_safe.core.geometry import Route
from corridor_safe.shields import STATUSES, CBFShield, ShieldConfig
from tests.core.make_golden import CROWDED, PATTERNS, SPECIAL_KINDS, Draw
from tests.oracle import LINEAR_BRAKING, OracleCase, OracleShield

STATES = 600
SOLVER_TOL = 1e-5  # m/s^2, for commands an iterative solver computed
FAR_AWAY = np.array([1e5, -7e4, 3e4])  # m: where the distant route starts
# Statuses random states must reach (solved_polished needs an OSQP answer that misses a row: rare).
REACHED = set(STATUSES) - {"solved_polished", "blended"}  # (blended: the braking path's)


def draw_cases(config: ShieldConfig, seed: int, start: np.ndarray | None = None) -> list[OracleCase]:
    """Random states of every kind the golden vectors draw: free flight with 0, 6 and 20 objects,
    crowded states near the wall, the final end plane and beyond, outside the route, tori, objects on
    the UAV and on its stop segment."""
    rng = np.random.default_rng(seed)
    routes = [
        Route.generate(pattern, zeta, rng, start=None if start is None else start + rng.uniform(-50, 50, 3))
        for pattern in PATTERNS
        for zeta in (0.5, 1.0)
    ]
    draw = Draw(config, routes, rng)
    cases = []
    for i in range(STATES):
        kind, round_ = i % 10, i // 10
        if kind < 5:
            _, case = draw.state((0, 6, 20)[kind % 3])
        elif kind < 8:
            _, case = draw.state(**CROWDED)
        else:
            _, case = draw.special(SPECIAL_KINDS[(2 * round_ + kind - 8) % len(SPECIAL_KINDS)])
        cases.append(case)
    return cases


def shield_both(config: ShieldConfig, cases: list[OracleCase]):
    """(production results, oracle results) of every case."""
    production, oracle = CBFShield(config), OracleShield(config)
    ours = [
        production.filter(
            c.pos, c.vel, c.accel_nominal, c.route, c.corridor, c.obj_pos, c.obj_vel, c.cooperative, c.mobile
        )
        for c in cases
    ]
    return ours, [oracle.filter(c) for c in cases]


def assert_agree(ours, theirs, tol: float) -> dict[str, int]:
    """Same status and rows for every state, commands and slacks within ``tol`` (SOLVER_TOL for the
    solver's answers); returns how often each status occurred."""
    counts: dict[str, int] = {}
    for i, (a, b) in enumerate(zip(ours, theirs)):
        assert (a.status, a.rows) == (b.status, b.rows), (i, a, b)
        bound = SOLVER_TOL if b.from_solver else tol
        assert np.max(np.abs(a.accel - b.accel)) <= bound, (i, a, b)
        assert abs(a.slack - b.slack) <= bound, (i, a, b)
        counts[a.status] = counts.get(a.status, 0) + 1
    return counts


@pytest.mark.parametrize(
    "config",
    [LINEAR_BRAKING, ShieldConfig(safe_set="linear_braking", tube_facets=129)],
    ids=["default", "129"],
)
def test_production_shield_gives_the_specifications_status_and_command(config):
    counts = assert_agree(*shield_both(config, draw_cases(config, seed=15)), tol=1e-9)
    assert set(counts) >= REACHED, counts


def test_a_route_far_from_the_origin_gets_the_same_statuses_and_commands_to_1e_7():
    config = LINEAR_BRAKING
    counts = assert_agree(*shield_both(config, draw_cases(config, seed=16, start=FAR_AWAY)), tol=1e-7)
    assert set(counts) >= REACHED - {"solved"}, counts
