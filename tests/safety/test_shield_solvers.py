"""The OSQP path and the core's closed form against the cvxpy specification (tests/oracle) and the
qpsolvers backends; silence on stdout."""

import numpy as np
import pytest

from corridor_safe.shields import CBFShield
from corridor_safe.shields.qp import QPProblem, solve_qpsolvers
from tests.oracle import LINEAR_BRAKING, solve_spec
from tests.safety.helpers import random_safe_state

SHIELD = CBFShield(LINEAR_BRAKING)
OSQP_ONLY = CBFShield(LINEAR_BRAKING, closed_form=False)


def random_problems(n, seed=0):
    """QPs built by the shield for random safe states and random (often infeasible-as-given) nominals,
    including relaxed variants with every object row soft."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        s = random_safe_state(SHIELD, rng, max_objects=3)
        a_nom = rng.normal(size=3) * 0.3
        mobile = rng.uniform(size=len(s["coop"])) < 0.3
        mobile &= ~s["coop"]
        vel_obj = np.where(mobile[:, None], rng.normal(size=(len(mobile), 3)), s["obj_vel"])
        problem, is_object = SHIELD.build_problem(
            s["pos"], s["vel"], a_nom, s["route"], s["corridor"], s["obj_pos"], vel_obj, s["coop"], mobile
        )
        if problem.violation(a_nom) <= 0:
            continue  # the nominal is feasible: nothing to solve
        out.append(problem)
        if len(out) % 4 == 0:
            out.append(
                QPProblem(
                    problem.a_nominal, problem.g, problem.h, problem.soft | is_object, problem.slack_weight
                )
            )
    return out[:n]


PROBLEMS = random_problems(1000)


@pytest.mark.parametrize("shield", [OSQP_ONLY, SHIELD], ids=["osqp", "closed-form-then-osqp"])
def test_osqp_agrees_with_the_cvxpy_specification(shield):
    checked = 0
    for p in PROBLEMS:
        spec = solve_spec(p)
        fast, _ = shield.solve_accepted(p)  # the shield's solver path, polishing re-solve included
        if not spec.ok:
            # The specification calls it infeasible: the exact active-set solver agrees, and the shield
            # accepts no OSQP answer.
            exact = solve_qpsolvers(p, "daqp")
            assert not exact.ok or p.violation(exact.a, exact.sigma) > 1e-7
            assert fast is None
            continue
        assert fast is not None
        assert np.max(np.abs(fast.a - spec.a)) <= 1e-4, (fast.a, spec.a)
        assert p.violation(fast.a, fast.sigma) <= 1e-6
        checked += 1
    assert checked >= 900


def test_the_closed_form_is_the_optimum_or_declines():
    answered = 0
    for p in PROBLEMS:
        sol = SHIELD.solve_closed_form(p)
        if sol is None:
            continue
        answered += 1
        spec = solve_spec(p)
        assert spec.ok and np.max(np.abs(sol.a - spec.a)) <= 1e-4, (sol.a, spec.a)
        assert p.violation(sol.a, sol.sigma) <= 1e-9  # rounding only
    assert answered >= 900


def test_the_closed_form_answers_every_problem_whose_optimum_binds_at_most_three_rows():
    # Counted at the exact active-set solution; the sigma >= 0 row counts where it binds.
    required = 0
    for p in PROBLEMS:
        exact = solve_qpsolvers(p, "daqp")
        if not exact.ok:
            continue
        lhs = p.g @ exact.a - np.where(p.soft, exact.sigma, 0.0)
        binding = int(np.sum(lhs > p.h - 1e-7)) + int(bool(p.soft.any()) and exact.sigma <= 1e-9)
        if binding <= 3:
            required += 1
            assert SHIELD.solve_closed_form(p) is not None, binding
    assert required >= 900


def test_the_closed_form_declines_four_binding_rows():
    # a >= (1, 1, 1) (hard) and a_x + a_y + a_z <= sigma (soft): all four rows bind at the optimum.
    g = (
        np.array([[-1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0], [1.0, 1.0, 1.0]])
        / np.array([1, 1, 1, np.sqrt(3)])[:, None]
    )
    p = QPProblem(
        np.zeros(3), g, np.array([-1.0, -1.0, -1.0, 0.0]), np.array([False, False, False, True]), 10.0
    )
    assert SHIELD.solve_closed_form(p) is None
    spec = solve_spec(p)
    assert spec.ok and np.allclose(spec.a, 1.0, atol=1e-6) and spec.sigma > 1.0
    fast, _ = SHIELD.solve_accepted(p)  # OSQP takes it
    assert fast is not None and np.max(np.abs(fast.a - spec.a)) <= 1e-4


def test_an_infeasible_problem_costs_one_osqp_solve_and_is_declined(monkeypatch):
    # a_x >= 1 and a_x <= -1 (hard): no solution; OSQP says so, and polishing could not change that.
    p = QPProblem(
        np.zeros(3), np.array([[-1.0, 0, 0], [1.0, 0, 0]]), np.array([-1.0, -1.0]), np.zeros(2, bool), 10.0
    )
    shield = CBFShield(LINEAR_BRAKING)
    calls = []
    solve = shield.solve
    monkeypatch.setattr(
        shield, "solve", lambda problem, polish: calls.append(polish) or solve(problem, polish)
    )
    assert shield.solve_accepted(p) == (None, False)
    assert calls == [False]


def test_an_osqp_answer_depends_on_its_problem_alone():
    # The same answer to rounding after any other solves and in a fresh solver: warm start and rho are
    # reset each call, and rho adapts every 25 iterations.  (With OSQP's default, adaptation timed from
    # the set-up time, answers here differed by up to 8.6e-7.)
    problems = PROBLEMS[:200]
    forward = [OSQP_ONLY.solve(p) for p in problems]
    backward = [OSQP_ONLY.solve(p) for p in problems[::-1]][::-1]
    fresh = [CBFShield(LINEAR_BRAKING, closed_form=False).solve(p) for p in problems]
    for f, b, n in zip(forward, backward, fresh):
        assert f.status == b.status == n.status
        assert np.abs(f.a - b.a).max() <= 1e-12 and np.abs(f.a - n.a).max() <= 1e-12
        assert abs(f.sigma - b.sigma) <= 1e-12 and abs(f.sigma - n.sigma) <= 1e-12


@pytest.mark.parametrize("solver", ["daqp", "clarabel"])
def test_qpsolvers_backends_agree_with_the_specification(solver):
    for p in PROBLEMS[:300]:
        spec = solve_spec(p)
        other = solve_qpsolvers(p, solver)
        if spec.ok:
            assert other.ok and np.max(np.abs(other.a - spec.a)) <= 1e-4, (solver, other.a, spec.a)


def test_a_backend_that_is_not_a_solver_is_refused():
    with pytest.raises(ValueError, match="backend"):
        CBFShield(
            LINEAR_BRAKING, backend="cvxpy"
        )  # the specification lives in tests/oracle, not in the shield


@pytest.mark.parametrize("backend", ["daqp", "clarabel"])
def test_shield_backends_give_the_same_accelerations(backend):
    shield = CBFShield(LINEAR_BRAKING, backend=backend)
    rng = np.random.default_rng(5)
    for _ in range(60):
        s = random_safe_state(SHIELD, rng, max_objects=2)
        a_nom = rng.normal(size=3) * 0.3
        args = (s["pos"], s["vel"], a_nom, s["route"], s["corridor"], s["obj_pos"], s["obj_vel"], s["coop"])
        a, b = SHIELD.filter(*args), shield.filter(*args)
        if a.status == b.status == "solved":
            assert np.max(np.abs(a.accel - b.accel)) <= 1e-4


def test_the_solver_writes_nothing_to_stdout(capfd):
    # Polished re-solves are the ones OSQP 1.x would print from; force them and look at fd 1 itself.
    for p in PROBLEMS[:50]:
        SHIELD.solve(p, polish=True)
        SHIELD.solve(p, polish=False)
    rng = np.random.default_rng(9)
    for _ in range(50):
        s = random_safe_state(SHIELD, rng, max_objects=2)
        SHIELD.filter(
            s["pos"],
            s["vel"],
            rng.normal(size=3),
            s["route"],
            s["corridor"],
            s["obj_pos"],
            s["obj_vel"],
            s["coop"],
        )
    out, _ = capfd.readouterr()
    assert out == ""


@pytest.mark.parametrize("solver", ["daqp", "clarabel"])
def test_a_qpsolvers_backend_reports_an_infeasible_problem_in_its_status_not_as_a_warning(solver, capfd):
    import warnings

    p = QPProblem(
        np.zeros(3), np.array([[-1.0, 0, 0], [1.0, 0, 0]]), np.array([-1.0, -1.0]), np.zeros(2, bool), 10.0
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning fails the test
        result = solve_qpsolvers(p, solver)
        feasible = solve_qpsolvers(PROBLEMS[0], solver)
    assert not result.ok and result.status == "infeasible or failed" and feasible.ok
    assert capfd.readouterr() == ("", "")


def test_osqp_is_set_up_at_construction_not_at_the_first_problem_that_needs_it():
    # The first set-up in a process imports osqp and scipy (~0.3 s measured): in flight that would stall the
    # control loop at the first problem the closed form declines.
    from corridor_safe.shields.cbf import OSQP_ROWS_AT_CONSTRUCTION

    shield = CBFShield(LINEAR_BRAKING, closed_form=False)
    ready = shield.osqp_capacities
    assert ready == tuple(sorted(OSQP_ROWS_AT_CONSTRUCTION))
    for m in (1, 31, 40, 100):
        p = QPProblem(
            np.zeros(3), np.tile([[1.0, 0.0, 0.0]], (m, 1)), np.full(m, -0.1), np.zeros(m, bool), 10.0
        )
        sol = shield.solve(p)
        assert sol.ok and abs(sol.a[0] + 0.1) <= 1e-5
    assert shield.osqp_capacities == ready  # the same instances served every size up to 128 rows
    assert CBFShield(LINEAR_BRAKING, backend="daqp").osqp_capacities == ()
