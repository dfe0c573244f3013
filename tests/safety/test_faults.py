"""Faults in flight, each with its outcome: a sensor dropout, a stale cooperative neighbour, an onnxruntime
error inside the actor, a failing QP solver, a corrupt or missing model file; and the WARNINGs that
``corridor_safe.runtime.policy`` logs for faults and emergency braking.

Closed loops fly the simulator's dynamics (:func:`corridor_safe.core.kinematics.integrate`) and measure the
centre distance between bodies along each step (collision at <= 0.4 m; the braking-path shield keeps
0.45 m)."""

import hashlib
import logging
import re

import numpy as np
import pytest
from onnxruntime.capi.onnxruntime_pybind11_state import RuntimeException

from corridor_safe import FlightObservation, ObservationError, SafePolicy
from corridor_safe.core.errors import ActorError, PolicyFileError, ShieldError
from corridor_safe.core.geometry import Cylinder, Route, RouteArrays
from corridor_safe.core.kinematics import (
    fail_safe_braking,
    integrate,
    linear_braking,
    positions_in_step,
    segment_min_distance,
)
from corridor_safe.runtime.policy import LOG_EVERY
from corridor_safe.runtime.shipped import shipped_models
from corridor_safe.shields import BACKUP_STATUSES, CBFShield, ShieldConfig
from corridor_safe.shields.qp import OsqpQP, QPSolution

TAUS = np.linspace(0.0, 1.0, 9)
CLEARANCE = 0.45 - 2e-3  # the shield's separation, less the chord error of sampling each step at 8 points
H_A = ShieldConfig().accel_offset
LINEAR = ShieldConfig(safe_set="linear_braking")
LOGGER = "corridor_safe.runtime.policy"


class Thrust:
    """An adversarial actor: full thrust (a_max) along a fixed global direction."""

    def __init__(self, direction):
        self.accel = 0.3 * np.asarray(direction, float) / np.linalg.norm(direction)

    def act(self, encoded, context):
        return self.accel


def closest_approach(p, v, a_eff, q, u, b_eff) -> float:
    """Smallest centre distance (m) between two bodies during one step of the dynamics."""
    return float(
        segment_min_distance(
            positions_in_step(p, v, a_eff, TAUS) - positions_in_step(q, u, b_eff, TAUS)
        ).min()
    )


def observe(pos, vel, route, objects=None, velocities=None, cooperative=None, committed=None):
    objects = np.zeros((0, 3)) if objects is None else objects
    velocities = np.zeros_like(objects) if velocities is None else velocities
    cooperative = np.zeros(len(objects), bool) if cooperative is None else cooperative
    return FlightObservation(pos, vel, route, 0, objects, velocities, cooperative, committed)


# --------------------------------------------------------------------------- sensor dropout
CORRIDOR = Route([Cylinder([15.0, 0.0, 0.0], [1.0, 0.0, 0.0], 30.0)])  # x from 0 to 30 m
CORRIDOR_ARRAYS = RouteArrays.stack([CORRIDOR])
WALLS = CBFShield()
OBSTACLE = np.array([[10.0, 0.0, 0.0]])  # static, on the centre line


def fly_at_obstacle(dropout=None, hold=False, steps=16):
    """The adversarial actor thrusting at a static obstacle under the shield; at step ``dropout`` the sensor
    reports no object (``hold``: the flight software passes the last objects seen instead).  Returns the
    closest approach and each step's (action, observation)."""
    policy = SafePolicy(Thrust([1.0, 0.0, 0.0]), CBFShield())
    pos, vel = np.array([0.5, 0.0, 0.0]), np.array([0.6, 0.0, 0.0])
    closest, log = np.inf, []
    for t in range(steps):
        sensed = OBSTACLE[:0] if t == dropout and not hold else OBSTACLE
        obs = observe(pos, vel, CORRIDOR, sensed)
        action = policy.act(obs)
        log.append((action, obs))
        nxt, vnext, a_eff = integrate(pos, vel, action.accel)
        closest = min(closest, closest_approach(pos, vel, a_eff, OBSTACLE[0], np.zeros(3), np.zeros(3)))
        pos, vel = nxt, vnext
        assert WALLS.inside_route(pos[None], CORRIDOR_ARRAYS, 0, 0)[0]  # the walls are always kept
    return closest, log


def test_a_sensor_dropout_is_shielded_against_the_walls_only_and_holding_the_last_objects_keeps_clearance():
    clear, _ = fly_at_obstacle()
    assert clear >= CLEARANCE
    drop = 5  # the obstacle 3.4 m ahead, the shield blending toward the backup since the step before
    dropped, log = fly_at_obstacle(dropout=drop)
    action, obs = log[drop]
    # The step without objects gets what the shield gives with no object at all: the nominal, walls only.
    alone = SafePolicy(Thrust([1.0, 0.0, 0.0]), CBFShield()).act(
        observe(obs.position, obs.velocity, CORRIDOR)
    )
    np.testing.assert_array_equal(action.accel, alone.accel)
    assert action.status == "nominal"
    # The next step sees the obstacle again from outside the safe set; the clearance is lost.
    after = log[drop + 1][0]
    assert after.state_safe is False and after.status in ("relaxed", *BACKUP_STATUSES)
    assert dropped < clear and dropped < CLEARANCE
    held, _ = fly_at_obstacle(dropout=drop, hold=True)
    assert held >= CLEARANCE


# --------------------------------------------------------------------------- stale neighbour
LANE = Route([Cylinder([10.0, 0.0, 0.0], [1.0, 0.0, 0.0], 40.0)])  # x from -10 to 30 m


def fly_head_on(neighbour="fresh", steps=14):
    """Two cooperative UAVs 5 m apart, each actor thrusting at the other; A decides first (B not decided:
    a NaN committed row), B second with A's committed step.  A sees B ``"fresh"``, one step old
    (``"stale"``), or one step old advanced by B's last committed step (``"advanced"``)."""
    a_policy = SafePolicy(Thrust([1.0, 0.0, 0.0]), CBFShield())
    b_policy = SafePolicy(Thrust([-1.0, 0.0, 0.0]), CBFShield())
    p, v = np.array([0.0, 0.0, 0.0]), np.zeros(3)
    q, u = np.array([5.0, 0.0, 0.0]), np.zeros(3)
    old = (q, u, np.zeros(3))  # B's state and committed step one period ago
    closest, actions = np.inf, []
    for _ in range(steps):
        seen_q, seen_u = {"fresh": (q, u), "stale": old[:2], "advanced": integrate(*old)[:2]}[neighbour]
        a = a_policy.act(observe(p, v, LANE, seen_q[None], seen_u[None], [True], np.full((1, 3), np.nan)))
        b = b_policy.act(observe(q, u, LANE, p[None], v[None], [True], a.committed[None]))
        actions.append((a, b))
        p_next, v_next, a_eff = integrate(p, v, a.accel)
        q_next, u_next, b_eff = integrate(q, u, b.accel)
        closest = min(closest, closest_approach(p, v, a_eff, q, u, b_eff))
        old = (q, u, b.committed)
        p, v, q, u = p_next, v_next, q_next, u_next
    return closest, actions


def test_a_stale_neighbour_costs_the_clearance_and_advancing_it_by_its_committed_step_restores_it():
    fresh, _ = fly_head_on("fresh")
    assert fresh >= CLEARANCE
    stale, actions = fly_head_on("stale")
    for a, b in actions:  # still bounded commands, never a fault
        assert np.linalg.norm(a.accel) <= 0.3 + 1e-9 and np.linalg.norm(b.accel) <= 0.3 + 1e-9
        assert a.fault is None and b.fault is None
    assert stale < CLEARANCE  # A takes B for where it was: the shield cannot see the difference
    advanced, _ = fly_head_on("advanced")
    assert advanced >= CLEARANCE


# --------------------------------------------------------------------------- onnxruntime error in the actor
@pytest.fixture(scope="module")
def int8_actor():
    return SafePolicy.default().actor


def straight_flight():
    point, tangent = CORRIDOR[0].point_at(4.0)
    return observe(point, 0.8 * tangent, CORRIDOR, OBSTACLE)


def test_an_onnxruntime_error_brakes_in_fail_safe_and_is_an_actor_error_in_strict(
    int8_actor, monkeypatch, caplog
):
    obs = straight_flight()
    safe = SafePolicy(int8_actor, CBFShield(), mode="fail_safe")
    strict = SafePolicy(int8_actor, CBFShield())
    assert safe.act(obs).fault is None

    def run(*args, **kwargs):
        raise RuntimeException("Failed to allocate memory for requested buffer of size 4096")

    monkeypatch.setattr(int8_actor.session, "run", run)
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        action = safe.act(obs)
    assert action.status == "fault:actor" and action.state_safe is False
    np.testing.assert_array_equal(action.accel, fail_safe_braking(obs.velocity, H_A))
    (record,) = caplog.records
    assert record.levelno == logging.WARNING and record.name == LOGGER
    assert record.getMessage().startswith(
        "SafePolicy fault:actor: RuntimeException: Failed to allocate memory"
    )
    with pytest.raises(
        ActorError, match="actor raised RuntimeException: Failed to allocate memory"
    ) as raised:
        strict.act(obs)
    assert isinstance(raised.value.__cause__, RuntimeException)
    monkeypatch.undo()
    assert safe.act(obs).fault is None  # the next call flies the model again


# --------------------------------------------------------------------------- QP solver failure
def failed_solve(self, problem, polish=False):
    return QPSolution(False, np.zeros(3), 0.0, "maximum iterations reached")


def osqp_policy(mode="strict"):
    """A nominal pushing into the wall under the linear-braking shield with OSQP for every constrained
    problem (closed_form=False: the braking-path default decides in its C core and never calls OSQP)."""
    return SafePolicy(Thrust([0.0, 1.0, 0.0]), CBFShield(LINEAR, closed_form=False), mode)


NEAR_WALL = observe(np.array([10.0, 1.2, 0.0]), np.array([0.5, 0.2, 0.0]), CORRIDOR)  # in the safe set
INTO_WALL = observe(np.array([10.0, 0.5, 0.0]), np.array([0.5, 0.5, 0.0]), CORRIDOR)  # outside it


def test_osqp_solves_the_problems_the_closed_form_is_not_asked_for():
    for obs in (NEAR_WALL, INTO_WALL):
        assert osqp_policy().act(obs).status in ("solved", "solved_polished")


def test_a_failed_qp_solve_falls_back_to_linear_braking_or_emergency_braking(monkeypatch, caplog):
    monkeypatch.setattr(OsqpQP, "solve", failed_solve)
    action = osqp_policy().act(NEAR_WALL)  # the state is safe: its linear braking is flown
    assert action.status == "backup_braking" and action.state_safe is True
    np.testing.assert_allclose(action.accel, linear_braking(NEAR_WALL.velocity, LINEAR.kappa))
    policy = osqp_policy()
    with caplog.at_level(logging.INFO, logger=LOGGER):
        action = policy.act(INTO_WALL)  # outside the safe set, the relaxed problem fails too
    assert action.status == "backup_emergency" and action.state_safe is False
    np.testing.assert_allclose(action.accel, fail_safe_braking(INTO_WALL.velocity, LINEAR.accel_offset))
    (record,) = caplog.records
    assert record.levelno == logging.WARNING and "backup_emergency" in record.getMessage()
    assert policy.event_counts == {"backup_emergency": 1}


def test_a_raising_qp_solver_is_a_shield_fault(monkeypatch):
    def raising(self, problem, polish=False):
        raise ValueError("OSQP workspace not initialised")

    monkeypatch.setattr(OsqpQP, "solve", raising)
    action = osqp_policy("fail_safe").act(NEAR_WALL)
    assert action.status == "fault:shield"
    np.testing.assert_array_equal(action.accel, fail_safe_braking(NEAR_WALL.velocity, LINEAR.accel_offset))
    with pytest.raises(ShieldError, match="shield raised ValueError: OSQP workspace") as raised:
        osqp_policy().act(NEAR_WALL)
    assert isinstance(raised.value.__cause__, ValueError)


# --------------------------------------------------------------------------- model files
def test_a_missing_model_file_is_one_line_naming_it(tmp_path):
    with pytest.raises(PolicyFileError) as info:
        SafePolicy.load(tmp_path / "missing.onnx")
    assert str(info.value) == f"{tmp_path / 'missing.onnx'}: does not exist"


@pytest.mark.parametrize("damage", ["empty", "truncated", "noise", "flipped"])
def test_a_corrupt_model_file_is_one_line_naming_it(tmp_path, damage):
    path, digest = shipped_models()["int8"]
    data = bytearray(path.read_bytes())
    if damage == "empty":
        data = bytearray()
    elif damage == "truncated":
        data = data[: len(data) // 2]
    elif damage == "noise":
        data = bytearray(np.random.default_rng(0).bytes(len(data)))
    else:
        data[len(data) // 2] ^= 0x10
    bad = tmp_path / "actor.int8.onnx"
    bad.write_bytes(bytes(data))
    for expected in (digest, hashlib.sha256(data).hexdigest(), None):  # the shipped one, its own, none
        with pytest.raises(PolicyFileError) as info:
            SafePolicy.load(bad, expected_sha256=expected)
        message = str(info.value)
        assert message.startswith(f"{bad}: ") and "\n" not in message and len(message) < 400, message
        assert re.search("SHA-256|is not a loadable ONNX model|carries no content_sha256", message), message


# --------------------------------------------------------------------------- logging
def test_faults_log_a_rate_limited_warning_naming_the_field(caplog, capsys):
    assert logging.getLogger(LOGGER).handlers == []  # the library adds no handler
    policy = SafePolicy.scripted(mode="fail_safe")
    bad = observe([0.0, 0.0, np.nan], np.zeros(3), CORRIDOR)
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        for _ in range(2 * LOG_EVERY):
            assert policy.act(bad).status == "fault:position"
        policy.act(observe(np.zeros(3), [1.0, 2.0], CORRIDOR))
    messages = [r.getMessage() for r in caplog.records]
    assert all(r.levelno == logging.WARNING and r.name == LOGGER for r in caplog.records)
    counts = [1, 10, 100, LOG_EVERY, 2 * LOG_EVERY]
    assert messages[:-1] == [
        f"SafePolicy fault:position: observation.position: contains NaN (component 2); fail-safe braking "
        f"(occurrence {n})"
        for n in counts
    ]
    assert messages[-1].startswith("SafePolicy fault:velocity: observation.velocity: must have shape (3,)")
    assert policy.event_counts == {"fault:position": 2 * LOG_EVERY, "fault:velocity": 1}
    caplog.clear()
    with caplog.at_level(logging.DEBUG, logger=LOGGER):  # strict mode raises instead; a clean call is silent
        with pytest.raises(ObservationError):
            SafePolicy.scripted().act(bad)
        SafePolicy.scripted().act(straight_flight())
    assert caplog.records == []
    assert capsys.readouterr().out == ""
