"""``corridor-safe soak``: random shielded flights until a time budget ends or the first violation.

CI flies the 2-minute soak the issue asks for; the long soak's figures are in lab/results/soak/."""

import json
import math

import numpy as np
import pytest

from corridor_safe.cli import main
from corridor_safe.core.geometry import Cylinder, Route, RouteArrays, Torus
from corridor_safe.core.route_json import route_from_dict
from corridor_safe.runtime.soak import (
    CONTROLLERS,
    KINDS,
    crosses_itself,
    draw_flight,
    fly,
    violation_rate_upper_bound,
)
from corridor_safe.shields import CBFShield

SEED = 20
# 2 minutes gave 171 flights on a 2-core AMD EPYC host shared with other work (load ~3; ~330 with less load);
# about a third of the lower figure, so a slow CI host still passes
MIN_FLIGHTS = 55


def test_a_two_minute_soak_under_the_shield_has_no_violations(tmp_path, capsys):
    """``soak --minutes 2 --seed 20``: expected exit 0, zero violations on stdout and in the JSON, at least
    MIN_FLIGHTS flights, and the bound the JSON states is the exact Clopper-Pearson one for 0 of the N
    flights the guarantee covered."""
    out = tmp_path / "soak.json"
    argv = ["soak", "--minutes", "2", "--seed", str(SEED), "--json", str(out), "--replay-dir", str(tmp_path)]
    status = main(argv)
    record = json.loads(out.read_text())
    assert record["violation"] is None, record["violation"]  # its replay file names the flight
    assert status == 0 and record["violations"] == 0 and record["finished"]
    assert "violations: 0" in capsys.readouterr().out
    assert record["flights"] >= MIN_FLIGHTS, record["flights"]
    assert record["uav_flights"] > record["flights"] and record["agent_steps"] > 0
    n = record["bound"]["flights"]
    assert n == record["covered_flights"] and 0.9 * record["flights"] <= n <= record["flights"]
    assert record["bound"]["per_flight"] == pytest.approx(1.0 - 0.05 ** (1.0 / n), rel=1e-12)
    assert record["bound"]["rule_of_three"] == pytest.approx(3.0 / n)
    assert list(tmp_path.glob("soak-seed*.json")) == []  # no replay file without a violation


@pytest.mark.parametrize(
    "argv, expected",
    [
        ("soak --minutes 0", "corridor-safe soak: error: argument --minutes: must be a number > 0, got '0'"),
        (
            "soak --minutes -1",
            "corridor-safe soak: error: argument --minutes: must be a number > 0, got '-1'",
        ),
        (
            "soak --minutes 1 --seed -1",
            "corridor-safe soak: error: argument --seed: must be an integer >= 0, got '-1'",
        ),
    ],
)
def test_a_bad_argument_is_one_line_naming_it_and_nothing_is_flown(
    argv, expected, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    assert main(argv.split()) == 2
    captured = capsys.readouterr()
    assert captured.err.splitlines() == [expected]
    assert captured.out == "" and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("flights, violations", [(10, 1), (1000, 1), (300, 4)])
def test_the_bound_is_the_rate_at_which_so_few_violations_have_probability_five_percent(flights, violations):
    p = violation_rate_upper_bound(violations, flights)
    cdf = sum(math.comb(flights, i) * p**i * (1 - p) ** (flights - i) for i in range(violations + 1))
    assert cdf == pytest.approx(0.05, abs=1e-9)


def test_with_no_violation_the_bound_is_one_minus_the_nth_root_of_five_percent_near_the_rule_of_three():
    assert violation_rate_upper_bound(0, 5700) == pytest.approx(1 - 0.05 ** (1 / 5700), rel=1e-12)
    assert violation_rate_upper_bound(0, 5700) == pytest.approx(3 / 5700, rel=0.01)


Z = np.array([0.0, 0.0, 1.0])


def ring(quarters: int) -> Route:
    """Quarter tori of one ring (R = 5 m, axis +z) in a row: five go round once and a quarter more."""
    return Route(
        [
            Torus(
                [0, 0, 0],
                Z,
                2.0,
                [5 * math.cos(k * math.pi / 2), 5 * math.sin(k * math.pi / 2), 0],
                math.pi / 2,
            )
            for k in range(1, quarters + 1)
        ]
    )


def test_a_route_whose_fifth_quarter_torus_runs_inside_its_first_crosses_itself():
    assert crosses_itself(ring(5))
    assert not crosses_itself(ring(3))  # three quarters of a ring: only neighbours touch
    assert not crosses_itself(Route([Cylinder([0, 0, 10], Z, 20.0), Cylinder([0, 0, 30], Z, 20.0)]))


def test_the_generator_covers_every_kind_and_controller_and_its_hand_overs_start_in_the_safe_set():
    """The first 60 flights of a seed: every kind and controller, routes that cross themselves, flights
    with NCFOs faster than v_max and 24+ UAVs released at once, torus chains at zeta <= 0.3; every
    hand-over UAV at v_max and in the shield's safe set (against the route and static objects); and a
    flight is a function of (seed, index) alone."""
    shield = CBFShield()
    flights = [draw_flight(SEED, i, shield) for i in range(60)]
    assert {f.kind for f in flights} == set(KINDS) and {f.controller for f in flights} == set(CONTROLLERS)
    assert any(f.self_crossing for f in flights) and any(f.fast_ncfos for f in flights)
    assert any(f.kind == "dense" and f.uavs >= 24 for f in flights)
    chains = [f for f in flights if f.kind == "torus_chain"]
    assert all("tt" in f.pattern and f.zeta <= 0.3 for f in chains)
    for f in (f for f in flights if f.kind == "handover"):
        route = route_from_dict(f.route)
        static = np.array(f.ncfo_pos)[: f.static_ncfos].reshape(-1, 3)
        for pos, vel in zip(np.array(f.uav_pos), np.array(f.uav_vel)):
            assert np.linalg.norm(vel) == pytest.approx(1.5)
            none = np.zeros(len(static), bool)
            assert shield.state_is_safe(
                pos, vel, RouteArrays.stack([route]), 0, 0, static, 0 * static, none, none
            )
    assert draw_flight(SEED, 17, shield) == flights[17]


class Corrupting:
    """A CBFShield whose command for UAV 0 is replaced at step 3 by ``bad`` (a stand-in for a shield bug)."""

    def __init__(self, bad):
        self.shield, self.bad, self.calls = CBFShield(), np.asarray(bad, float), 0

    def filter_batch(self, traffic, accel):
        result = self.shield.filter_batch(traffic, accel)
        if self.calls == 3:
            result.accel[0, 0] = self.bad
        self.calls += 1
        return result


@pytest.mark.parametrize(
    "bad, kind", [([np.nan, 0, 0], "command_not_finite"), ([0.0, 0.0, 0.31], "command_out_of_ball")]
)
def test_a_command_that_is_not_finite_or_outside_the_ball_is_a_violation_at_its_step(bad, kind):
    """A shield (here a stand-in bug) handing over a NaN or a 0.31 m/s^2 command for UAV 0 at step 3:
    expected a violation of that kind at step 3, caught before the step is flown."""
    flight = draw_flight(SEED, 0)
    result = fly(flight, Corrupting(bad))
    assert result.violation == {"step": 3, "kinds": {kind: [0]}}
    assert result.steps == 3  # not flown


def test_a_uav_released_against_the_wall_escapes_without_breaching_and_the_flight_is_covered_later():
    """Flight 8 of seed 3: 31 UAVs released at rest under the random controller; UAV 25 starts on the
    release grid's outer ring (body against the wall: outside the safe set, where the shield's escape is
    no guarantee, shields/core/SAFE_SET.md).  Its escape used to back out through the start plane in step 1
    (a breach counted in outside_safe_set); since the least-harm escape puts real violations first it stays
    in.  Expected: no violation, no incident outside the set, the flight covered once every UAV is in it."""
    flight = draw_flight(3, 8)
    assert (flight.kind, flight.controller, flight.uavs) == ("dense", "random", 31), "generator changed"
    result = fly(flight, CBFShield())
    assert result.violation is None
    assert result.outside_safe_set == {}
    assert 1 < result.covered_from < result.steps and 0 < result.covered_agent_steps < result.agent_steps


def test_a_neighbour_pushed_out_of_the_safe_set_by_a_uav_released_against_the_wall_is_no_violation():
    """Flight 206 of seed 20: UAV 5, released against the wall, escapes toward UAV 26 (0.47 m away), which
    was in the safe set; UAV 26's checks against UAV 5's committed escape then fail, it is found outside the
    set (relaxed) and backs out through the start plane in step 6.  SAFE_SET.md's invariance assumes the
    neighbours fly checked paths or their backups, so before every UAV is in the set this is no violation:
    expected counted in outside_safe_set, and the flight covered only after step 6."""
    flight = draw_flight(20, 206)
    assert (flight.kind, flight.controller, flight.uavs) == ("dense", "random", 33), "generator changed"
    result = fly(flight, CBFShield())
    assert result.violation is None
    assert result.outside_safe_set["breach"] >= 1 and result.covered_from > 6
