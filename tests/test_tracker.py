"""RouteTracker: the corridor index from the UAV's own position by the simulator's rule, route_complete,
and a position inconsistent with the index as fault:corridor_index (strict: ObservationError)."""

import re
import time
from pathlib import Path

import numpy as np
import pytest

from corridor_safe import CorridorEnv, Cylinder, FlightObservation, ObservationError, Route, SafePolicy
from corridor_safe.core.controllers import ScriptedController
from corridor_safe.core.env import ARRIVED, FLYING
from corridor_safe.core.frames import enu_to_ned, ned_to_enu
from corridor_safe.core.kinematics import integrate
from corridor_safe.core.route_json import save_route
from corridor_safe.core.scenario import DEFAULT_SCENARIO
from corridor_safe.runtime.tracker import RouteTracker

README = Path(__file__).resolve().parents[1] / "README.md"


class NoisyScripted:
    """The scripted follower with N(0, 0.15^2) m/s^2 per axis added: hand-overs, arrivals and breaches."""

    def __init__(self, seed):
        self.follower, self.rng = ScriptedController(), np.random.default_rng(seed)

    def __call__(self, env):
        return self.follower(env) + self.rng.normal(scale=0.15, size=env.pos.shape)


@pytest.mark.parametrize(
    "patterns, zeta, controller",
    [
        (("cttcttc", "cttcttcttc", "cttctcttc"), 1.0, ScriptedController()),
        (("ttctt", "tcttc", "cttct"), 0.2, ScriptedController()),  # short tori (arcs from 0.8 m)
        (("cttcttc", "cttctcttc"), 1.0, NoisyScripted(seed=4)),
    ],
)
def test_tracker_agrees_with_the_simulator_along_seeded_flights(patterns, zeta, controller):
    env = CorridorEnv(num_envs=4, num_uavs=(6, 12), patterns=patterns, zeta=zeta)
    env.reset(seed=7)
    trackers = [[RouteTracker(env.routes[e]) for _ in range(env.num_uavs)] for e in range(env.num_envs)]
    handovers = arrivals = 0
    while env.flying.any():
        was_flying = env.flying.copy()
        before = env.corridor.copy()
        env.step(controller(env))
        for e, m in zip(*np.nonzero(was_flying)):
            status, tracker = env.status[e, m], trackers[e][m]
            if status not in (FLYING, ARRIVED):
                continue  # breached, collided or timed out: the simulator stops tracking it
            assert tracker.update(env.pos[e, m]) == env.corridor[e, m]
            assert tracker.route_complete == (status == ARRIVED)
            handovers += int(env.corridor[e, m] != before[e, m])
            arrivals += int(status == ARRIVED)
    assert handovers > 0 and arrivals > 0


def straight_route():
    """Three straight 10 m cylinders of radius 2 m along +x: corridor k spans x in [10 k, 10 (k + 1)]."""
    return Route([Cylinder([10.0 * k + 5.0, 0.0, 0.0], [1.0, 0.0, 0.0], 10.0, 2.0) for k in range(3)])


def test_hand_over_route_complete_and_sticky_completion():
    route = straight_route()
    ends = [10.0, 20.0, 30.0]
    tracker = RouteTracker(route)
    assert (tracker.corridor_index, tracker.route_complete) == (0, False)
    assert tracker.update([ends[0] - 0.01, 0.0, 0.0]) == 0
    assert tracker.update([ends[0] + 0.01, 0.0, 0.0]) == 1  # past corridor 0's end plane
    tracker.reset(0)
    assert tracker.update([ends[2] - 0.01, 0.5, 0.0]) == 2  # two end planes in one update
    assert not tracker.route_complete
    assert tracker.update([ends[2] + 0.2, 0.5, 0.0]) == 2
    assert tracker.route_complete
    assert tracker.update([ends[0] + 0.01, 0.0, 0.0]) == 2  # complete stays complete
    tracker.reset(1)
    assert (tracker.corridor_index, tracker.route_complete) == (1, False)


def test_past_the_final_plane_outside_the_tube_is_not_complete():
    route = straight_route()
    tracker = RouteTracker(route, corridor_index=2)
    assert tracker.update([route.total_length + 0.5, 3.0, 0.0]) == 2
    assert not tracker.route_complete


def test_a_wrong_index_is_an_observation_error_and_keeps_the_state():
    route = straight_route()
    middle_of_0 = [route[0].length / 2, 0.0, 0.0]
    tracker = RouteTracker(route, corridor_index=2)
    with pytest.raises(ObservationError, match=r"corridor_index: is 2 .* nearest corridor 0 \(inside it\)"):
        tracker.update(middle_of_0)
    assert tracker.corridor_index == 2
    with pytest.raises(ObservationError, match="position"):
        tracker.update([np.nan, 0.0, 0.0])


def test_outside_every_corridor_but_nearest_the_index_is_consistent():
    route = straight_route()
    tracker = RouteTracker(route)
    assert tracker.update([route[0].length / 2, 2.5, 0.0]) == 0  # 0.5 m beyond the wall: recovery's job
    # Drifting back 0.5 m behind corridor 1's start plane is within the 1 m tolerance; 3 m is not.
    tracker.reset(1)
    assert tracker.update([route[0].length - 0.5, 0.0, 0.0]) == 1
    with pytest.raises(ObservationError, match="corridor_index"):
        tracker.update([route[0].length - 3.0, 0.0, 0.0])
    assert RouteTracker(route, 1, tolerance=5.0).update([route[0].length - 3.0, 0.0, 0.0]) == 1


@pytest.mark.parametrize("bad", [-1, 3, 1.0, True])
def test_start_index_must_name_a_corridor(bad):
    with pytest.raises(ValueError, match="corridor_index"):
        RouteTracker(straight_route(), bad)


def test_safe_policy_takes_the_trackers_index():
    route = straight_route()
    policy = SafePolicy.scripted()
    tracker = RouteTracker(route)
    position = np.array([route[0].length + 0.3, 0.0, 0.0])  # just inside corridor 1
    action = policy.act(FlightObservation(position, [0.8, 0.0, 0.0], route, None), tracker=tracker)
    assert tracker.corridor_index == 1
    same = policy.act(FlightObservation(position, [0.8, 0.0, 0.0], route, 1))
    np.testing.assert_array_equal(action.accel, same.accel)
    assert action.status == same.status


def test_safe_policy_wrong_index_is_fault_or_error():
    route = straight_route()
    inside_0 = FlightObservation([route[0].length / 2, 0.0, 0.0], [0.5, 0.0, 0.0], route, None)
    with pytest.raises(ObservationError, match="corridor_index"):
        SafePolicy.scripted().act(inside_0, tracker=RouteTracker(route, 2))
    action = SafePolicy.scripted(mode="fail_safe").act(inside_0, tracker=RouteTracker(route, 2))
    assert action.status == "fault:corridor_index"
    assert np.linalg.norm(action.accel) <= 0.3
    assert action.accel[0] < 0.0  # braking along -v
    # An index that contradicts the tracker's is a fault too.
    tracker = RouteTracker(route)
    contradicting = FlightObservation([route[0].length / 2, 0.0, 0.0], [0.5, 0.0, 0.0], route, 1)
    assert SafePolicy.scripted(mode="fail_safe").act(contradicting, tracker=tracker).status == (
        "fault:corridor_index"
    )
    other_route = FlightObservation([5.0, 0.0, 0.0], [0.5, 0.0, 0.0], straight_route(), None)
    with pytest.raises(ObservationError, match="route"):
        SafePolicy.scripted().act(other_route, tracker=tracker)
    lost = FlightObservation([np.nan, 0.0, 0.0], [0.5, 0.0, 0.0], None, None)
    assert SafePolicy.scripted(mode="fail_safe").act(lost, tracker=tracker).status == "fault:position"
    assert tracker.corridor_index == 0


def test_the_route_may_be_left_to_the_tracker_or_given_as_its_corridors():
    route = straight_route()
    policy = SafePolicy.scripted()
    position, velocity = [12.0, 0.0, 0.0], [0.8, 0.0, 0.0]
    for given in (None, route, list(route.corridors)):
        tracker = RouteTracker(route)
        action = policy.act(FlightObservation(position, velocity, given, None), tracker=tracker)
        assert tracker.corridor_index == 1 and action.fault is None


def test_safe_policy_reports_route_complete():
    route = straight_route()
    tracker = RouteTracker(route, 2)
    past = FlightObservation([route.total_length + 0.3, 0.0, 0.0], [0.9, 0.0, 0.0], route, None)
    action = SafePolicy.scripted().act(past, tracker=tracker)
    assert tracker.route_complete
    assert action.status == "route_complete"
    assert np.linalg.norm(action.accel) <= 0.3 and action.accel[0] < 0.0  # the bounded brake


class HoldingAutopilot:
    """A stand-in autopilot in NED: integrates each held acceleration setpoint for 0.1 s (the simulator's
    dynamics at that period), and records the setpoints it was sent."""

    def __init__(self, position_ned, limit_s=900.0):
        self.position, self.velocity = np.asarray(position_ned, float), np.zeros(3)
        self.scenario, self.setpoints, self.limit = DEFAULT_SCENARIO.with_(dt=0.1), [], int(limit_s / 0.1)

    def position_velocity_ned(self):
        return self.position.copy(), self.velocity.copy()

    def send_acceleration_ned(self, accel):
        assert len(self.setpoints) < self.limit, "the route was not complete in time"
        self.setpoints.append(np.asarray(accel, float))
        self.position, self.velocity, _ = integrate(
            self.position, self.velocity, self.setpoints[-1], self.scenario
        )


def test_the_readme_flight_loop_flies_a_route_file_to_completion(tmp_path, monkeypatch):
    section = README.read_text().split("## Frame, corridor index, routes and control rate", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    route = Route.generate("cttc", 0.5, np.random.default_rng(2))
    save_route(route, tmp_path / "route.json", frame="NED")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(time, "sleep", lambda seconds: None)
    start = route[0].start_center + 0.01 * route[0].start_tangent
    autopilot = HoldingAutopilot(enu_to_ned(start))
    namespace = {"autopilot": autopilot}
    exec(compile(code, str(README), "exec"), namespace)
    assert namespace["tracker"].route_complete
    assert namespace["action"].status == "route_complete"
    setpoints = np.array(autopilot.setpoints)
    assert np.all(np.linalg.norm(setpoints, axis=1) <= 0.3 + 1e-9)
    assert np.all(setpoints[0::10] == setpoints[9::10])  # each command held for its second
    end = ned_to_enu(autopilot.position)
    assert np.linalg.norm(end - route[len(route) - 1].end_center) < 4.0  # braked to a stop just past it
