"""The shield's cost with many sensed objects is bounded without dropping a row it needs.

* Braking path (the default safe set): the C core indexes the sensed objects once per call by a lower
  bound of their distance from the UAV over what its checks follow (``bound_sensed``), computes each
  cooperative UAV's path once, and lets every check skip the objects that cannot change its answer: a
  path test stops at its first conflict and passes over objects beyond the path's reach plus D, a
  least-harm distance over those beyond the least distance found, and a candidate that is already worse
  than the best is dropped.  The command is the one the exhaustive loops over every object give, bit for
  bit, and it does not depend on the order in which the objects are given.

* Ball pruning (``cs_build_problem``): a row g . a <= h with |g| a_max <= h holds for every acceleration
  the polytope admits (all inside the a_max ball), so dropping it leaves the feasible set, and the
  optimum, unchanged: the pruned and unpruned problems of crowded states have the same solution.
* Working set (:mod:`corridor_safe.shields.working_set` for the solver, ``cs_closed_form`` in the C core
  for the closed form): the QP of thousands of rows solved on a subset, grown until the answer holds every
  row, is the optimum of the whole problem; small problems are solved whole, as before.
"""

from __future__ import annotations

import numpy as np
import pytest

from corridor_safe.core.geometry import Route, RouteArrays
from corridor_safe.shields import CBFShield, ShieldConfig, mobile_flags
from corridor_safe.shields.cbf import _route_of
from corridor_safe.shields.qp import QPProblem, QPSolution
from corridor_safe.shields.working_set import WHOLE_OBJECT_ROWS, row_violations, solve_on_working_set
from tests.oracle import OracleCase
from tests.oracle.qp import solve_spec
from tests.oracle.rows import corridor_rows, object_rows, route_shapes, speed_row

CONFIG = ShieldConfig()
A_MAX = CONFIG.scenario.a_max
SHIELD = CBFShield()
ROUTE = Route.generate("cttc", 1.0, np.random.default_rng(3))


def crowded_case(seed: int, count: int) -> OracleCase:
    """A UAV on ROUTE's centre line with ``count`` objects uniform in the sensing ball (a third cooperative,
    half of the rest moving at up to 2 m/s)."""
    rng = np.random.default_rng(seed)
    corridor = int(rng.integers(len(ROUTE)))
    point, tangent = ROUTE[corridor].point_at(rng.uniform(0.2, 0.8) * ROUTE[corridor].centerline_length)
    direction = rng.normal(size=(count, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    obj_pos = point + direction * CONFIG.scenario.sensing_radius * rng.random((count, 1)) ** (1 / 3)
    obj_vel = rng.normal(size=(count, 3)) * (rng.random((count, 1)) < 0.5)
    coop = rng.random(count) < 1 / 3
    vel = tangent * rng.uniform(0.0, 1.5)
    return OracleCase.of(
        ROUTE,
        corridor,
        point,
        vel,
        rng.normal(scale=0.2, size=3),
        obj_pos,
        obj_vel,
        coop,
        mobile_flags(obj_vel, coop),
    )


def unpruned_problem(case: OracleCase) -> QPProblem:
    """The oracle's QP of ``case`` with every corridor and object row kept (unit, tightened)."""
    g, h = corridor_rows(case.pos, case.vel, route_shapes(case.route, CONFIG), case.corridor, CONFIG)
    g_obj, h_obj, soft_obj = object_rows(
        case.pos, case.vel, case.obj_pos, case.obj_vel, case.cooperative, case.mobile, CONFIG
    )
    g, h = np.concatenate([g, g_obj]), np.concatenate([h, h_obj])
    soft = np.concatenate([np.zeros(len(h) - len(h_obj), bool), soft_obj])
    norms = np.linalg.norm(g, axis=1)
    first_g, first_h = [CONFIG.accel_normals], [np.full(len(CONFIG.accel_normals), CONFIG.accel_offset)]
    speed = speed_row(case.vel, CONFIG)
    if speed is not None:
        first_g.append(speed[0][None] / CONFIG.scenario.dt)
        first_h.append([speed[1] / CONFIG.scenario.dt])
    n_first = sum(len(x) for x in first_h)
    return QPProblem(
        case.accel_nominal,
        np.concatenate([*first_g, g / norms[:, None]]),
        np.concatenate([*first_h, h / norms]) - 2.0 * CONFIG.accept_tol,
        np.concatenate([np.zeros(n_first, bool), soft]),
        CONFIG.slack_weight,
        np.concatenate([np.zeros(n_first + len(h) - len(h_obj), bool), np.ones(len(h_obj), bool)]),
    )


def production_problem(case: OracleCase) -> QPProblem:
    return SHIELD.build_problem(
        case.pos, case.vel, case.accel_nominal, case.route, case.corridor,
        case.obj_pos, case.obj_vel, case.cooperative, case.mobile,
    )[0]  # fmt: skip


def relaxed(problem: QPProblem) -> QPProblem:
    """The object rows made soft (what the shield solves outside its safe set)."""
    soft = problem.soft | problem.is_object
    return QPProblem(problem.a_nominal, problem.g, problem.h, soft, problem.slack_weight, problem.is_object)


@pytest.mark.parametrize("seed", range(12))
def test_rows_dropped_by_the_ball_test_change_no_solution(seed):
    case = crowded_case(seed, [30, 300, 1000][seed % 3])
    full = unpruned_problem(case)
    pruned = production_problem(case)
    dropped = full.h + 2.0 * CONFIG.accept_tol >= A_MAX  # unit rows no |a| <= a_max can violate
    assert len(pruned.h) == np.count_nonzero(~dropped) and len(pruned.h) < len(full.h)
    for make in (lambda p: p, relaxed):
        a, b = solve_spec(make(full)), solve_spec(make(pruned))
        assert a.ok == b.ok
        if a.ok:
            # (to the interior-point solver's accuracy on problems of up to 2,000 rows)
            np.testing.assert_allclose(a.a, b.a, atol=5e-5)
            assert abs(a.sigma - b.sigma) < 5e-5
            # Exactly: every dropped row holds at the pruned optimum (it lies in the a_max ball), so it is
            # feasible for the whole problem, of which the pruned one is a relaxation: the same optimum.
            assert np.all(row_violations(make(full), b.a, b.sigma)[dropped] <= 2.0 * CONFIG.accept_tol)


@pytest.mark.parametrize("seed", range(12))
def test_the_working_set_gives_the_optimum_of_the_whole_problem(seed):
    case = crowded_case(100 + seed, [3000, 6000, 12000][seed % 3])
    for problem in (production_problem(case), relaxed(production_problem(case))):
        assert np.count_nonzero(problem.is_object) > WHOLE_OBJECT_ROWS
        (ours, _), spec = SHIELD.solve_accepted(problem), solve_spec(problem)
        if not spec.ok:  # infeasible: a relaxation of it is infeasible too, or the rounds run out
            assert ours is None
            continue
        assert ours is not None
        assert problem.violation(ours.a, ours.sigma) <= CONFIG.accept_tol
        np.testing.assert_allclose(ours.a, spec.a, atol=2e-5)


def planted_problem(seed: int, rows: int, binding: int) -> tuple[QPProblem, np.ndarray]:
    """A QP of ``rows`` unit rows whose optimum ``a_star`` (returned) has exactly ``binding`` rows binding
    (KKT: a_nominal = a_star + sum of positive multiples of their normals); every other row holds at
    a_star with a slack of 1e-3 to 0.3 m/s^2, and many of them are violated by the nominal (decoys
    most)."""
    rng = np.random.default_rng(seed)
    unit = lambda k: (lambda g: g / np.linalg.norm(g, axis=1, keepdims=True))(rng.normal(size=(k, 3)))  # noqa: E731
    a_star = rng.normal(size=3) * 0.05
    g = unit(rows)
    h = g @ a_star + rng.uniform(1e-3, 0.3, rows)
    where = rng.choice(rows, binding, replace=False)
    h[where] = g[where] @ a_star
    a_nominal = a_star + rng.uniform(0.05, 0.2, binding) @ g[where]
    # Decoys: rows facing the nominal, holding at a_star by 1e-3, violated by the nominal more than the
    # binding rows: a first working set of the most violated rows misses the binding ones.
    decoys = np.setdiff1d(np.arange(rows), where)[: min(60, rows // 2)]
    push = (a_nominal - a_star) / np.linalg.norm(a_nominal - a_star)
    g[decoys] = unit(len(decoys)) * 0.05 + push
    g[decoys] /= np.linalg.norm(g[decoys], axis=1, keepdims=True)
    h[decoys] = g[decoys] @ a_star + 1e-3
    everything_an_object = np.ones(rows, bool)  # (so a working set takes the problem)
    return QPProblem(a_nominal, g, h, np.zeros(rows, bool), CONFIG.slack_weight, everything_an_object), a_star


@pytest.mark.parametrize("rows", [100, 1000, 20000])
@pytest.mark.parametrize("binding", [1, 2, 3])
def test_the_closed_form_on_a_working_set_finds_the_planted_optimum(rows, binding):
    """When the closed form accepts, its answer is the optimum; a decline (allowed: the solver takes the
    problem, on its own working set) is rare."""
    accepted = 0
    for seed in range(5):
        problem, a_star = planted_problem(1000 * rows + 10 * binding + seed, rows, binding)
        assert problem.violation(problem.a_nominal) > 0
        found = SHIELD.solve_closed_form(problem)
        if found is None:
            found, _ = SHIELD.solve_accepted(problem)
            np.testing.assert_allclose(found.a, a_star, atol=1e-5)
            continue
        accepted += 1
        np.testing.assert_allclose(found.a, a_star, atol=1e-9)
        assert problem.violation(found.a, found.sigma) <= 1e-9
    assert accepted >= 3


def test_small_problems_are_solved_whole():
    case = crowded_case(7, 12)
    problem = production_problem(case)
    assert 0 < np.count_nonzero(problem.is_object) <= WHOLE_OBJECT_ROWS
    seen = []

    def solver(p: QPProblem) -> QPSolution:
        seen.append(p)
        return QPSolution(True, p.a_nominal, 0.0, "solved")

    solve_on_working_set(problem, solver)
    assert seen == [problem]


@pytest.mark.parametrize("count", [0, 1, 1000, 20000])
def test_crowded_states_get_a_bounded_command(count):
    case = crowded_case(count, count)
    r = SHIELD.filter(
        case.pos, case.vel, case.accel_nominal, case.route, case.corridor,
        case.obj_pos, case.obj_vel, case.cooperative, case.mobile,
    )  # fmt: skip
    assert np.all(np.isfinite(r.accel)) and np.linalg.norm(r.accel) <= A_MAX * (1 + 1e-9)


def braking_path_views(seed: int) -> list[OracleCase]:
    """Crowded cases of 1 to 3,000 objects at every speed, with and without committed commands."""
    rng = np.random.default_rng(seed)
    cases = []
    for count in (1, 4, 30, 300, 3000):
        case = crowded_case(int(rng.integers(2**31)), count)
        committed = np.full((count, 3), np.nan)
        chosen = case.cooperative & (rng.random(count) < 0.5)
        committed[chosen] = rng.normal(scale=0.2, size=(int(chosen.sum()), 3))
        cases += [(case, None), (case, committed)]
    return cases


def core_filter(case: OracleCase, committed, order: np.ndarray, exhaustive: bool) -> tuple:
    """The C core's braking-path filter (outcome, accel, flown) with the objects in ``order``."""
    packed = _route_of(RouteArrays.stack([case.route]), 0)
    out = SHIELD._core.filter(
        packed, case.corridor, case.pos, case.vel, case.accel_nominal,
        case.obj_pos[order], case.obj_vel[order], case.cooperative[order], case.mobile[order], True,
        None if committed is None else committed[order], exhaustive,
    )  # fmt: skip
    return out[0], out[1:4], out[8]


@pytest.mark.parametrize("seed", range(12))
def test_the_braking_path_index_changes_no_command(seed):
    for case, committed in braking_path_views(seed):
        given = np.arange(len(case.obj_pos))
        assert core_filter(case, committed, given, False) == core_filter(case, committed, given, True)


def test_the_braking_path_command_does_not_depend_on_the_order_of_the_objects():
    rng = np.random.default_rng(7)
    for case, committed in braking_path_views(11):
        given = np.arange(len(case.obj_pos))
        shuffled = rng.permutation(len(case.obj_pos))
        for exhaustive in (False, True):
            assert core_filter(case, committed, given, exhaustive) == core_filter(
                case, committed, shuffled, exhaustive
            )
