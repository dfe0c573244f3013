"""A seeded episode gives the same result whatever the shield flew before and whatever the batch size:
evaluation records are identical for every batch size, and the shield's answers are bit-identical
whatever problems and episodes it solved before."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from corridor_safe.cli import make_controller_factory
from corridor_safe.core.controllers import ScriptedController
from corridor_safe.runtime.bench import record_views
from corridor_safe.runtime.evaluation import episode_seeds, evaluate_setting, run_batch
from corridor_safe.shields import CBFShield

TIMING_FIELDS = ("shield_solve_us_mean",)  # wall-clock measurements, not results


def results(record: dict) -> dict:
    return {k: v for k, v in record.items() if k not in TIMING_FIELDS}


@pytest.mark.parametrize(
    "controller, uavs, shielded",
    [("random", 6, False), ("random", 6, True), ("scripted", 12, False), ("scripted", 12, True)],
)
def test_evaluate_record_is_the_same_for_batch_sizes_1_2_and_4(controller, uavs, shielded):
    """The controller factory of ``corridor-safe evaluate``; one shield for the whole evaluation, as the
    CLI flies it, so with batch size 1 every episode's shield has flown the episodes before it."""
    records = [
        results(
            evaluate_setting(
                make_controller_factory(controller, 3),
                "cttcttc",
                uavs,
                4,
                3,
                batch=batch,
                shield=CBFShield() if shielded else None,
            )
        )
        for batch in (1, 2, 4)
    ]
    assert records[0]["agent_steps"] > 0
    assert records[1] == records[0]
    assert records[2] == records[0]


def flown_commands_digest(seed: int, shield: CBFShield) -> str:
    """SHA-256 of every command flown in the seeded episode (scripted controller, 36 UAVs, cttcttc)."""
    digest = hashlib.sha256()
    run_batch(
        ScriptedController,
        [seed],
        shield,
        on_step=lambda env, step: digest.update(np.ascontiguousarray(step.accel).tobytes()),
        patterns=("cttcttc",),
        num_uavs=36,
    )
    return digest.hexdigest()


def test_a_shield_that_flew_another_episode_first_flies_a_seeded_episode_bit_identically():
    """Episode 2 of episode_seeds(0, 3) after episode 0 (an OSQP instance only updated between problems
    made it diverge at ~1e-16 m)."""
    seeds = episode_seeds(0, 3)
    fresh = flown_commands_digest(seeds[2], CBFShield())
    used = CBFShield()
    flown_commands_digest(seeds[0], used)
    assert flown_commands_digest(seeds[2], used) == fresh


def test_solver_answers_do_not_depend_on_the_problems_solved_before():
    """The QPs of recorded flight views, sent to the solver (closed form off), each by a fresh shield and
    all in one order and the reverse order by one shield: the same answers bit for bit."""
    views = record_views(20, 40) + record_views(6, 40)
    builder = CBFShield()
    problems = [
        builder.build_problem(
            v["pos"],
            v["vel"],
            v["a_nom"],
            v["route"],
            v["corridor"],
            v["obj_pos"],
            v["obj_vel"],
            v["coop"],
            v["mobile"],
        )[0]
        for v in views
    ]

    def answer(shield: CBFShield, problem) -> tuple:
        solution = shield.solve(problem)
        return solution.status, solution.a.tobytes(), solution.sigma

    alone = [answer(CBFShield(closed_form=False), p) for p in problems]
    solved = sum(status == "solved" for status, _, _ in alone)
    assert solved >= len(problems) // 2
    in_order = CBFShield(closed_form=False)
    assert [answer(in_order, p) for p in problems] == alone
    reversed_order = CBFShield(closed_form=False)
    assert [answer(reversed_order, p) for p in problems[::-1]] == alone[::-1]
