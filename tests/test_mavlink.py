"""The MAVLink bridge end to end over UDP on 127.0.0.1, against a fake autopilot that decodes every message.

The fake autopilot is a plain UDP socket with pymavlink's MAVLink 2 codec (system 1, component 1): it
checks every field of every message the bridge sends, and sends HEARTBEAT and LOCAL_POSITION_NED back.
Every loop is bounded by a deadline and every socket has a timeout.
"""

import socket
import time

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from corridor_safe import Route, SafePolicy  # noqa: E402
from corridor_safe.runtime.mavlink import (  # noqa: E402
    ACCELERATION_ONLY_TYPE_MASK,
    HEARTBEAT_PERIOD_S,
    LinkLostError,
    MavlinkBridge,
    MavlinkLinkError,
    NoPositionError,
)
from corridor_safe.runtime.tracker import RouteTracker  # noqa: E402

BRIDGE_IDS = (1, mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER)  # the bridge's default source (system, component)
TIMING_TOL_S = 0.03  # scheduling jitter allowed on a shared 2-core machine


def ned_of(enu):
    """ENU (east, north, up) -> NED (north, east, down), written out independently of the library."""
    return np.array([enu[1], enu[0], -enu[2]])


class FakeAutopilot:
    """A UDP endpoint on 127.0.0.1 speaking MAVLink 2 as system 1, component 1."""

    def __init__(self, system=1, component=1):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.codec = mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)
        self.decoder = mavlink2.MAVLink(None)
        self.decoder.robust_parsing = True
        self.bridge_address = None

    def receive_until(self, deadline):
        """(arrival time, message) of every message until ``deadline`` (time.monotonic()); each datagram
        must hold MAVLink 2 frames that decode cleanly."""
        received = []
        while (remaining := deadline - time.monotonic()) > 0:
            received += self.receive_one(remaining)
        return received

    def receive_one(self, timeout):
        self.sock.settimeout(max(timeout, 1e-3))
        try:
            data, address = self.sock.recvfrom(2048)
        except TimeoutError:
            return []
        arrived = time.monotonic()
        assert address[0] == "127.0.0.1"
        self.bridge_address = address
        assert data[0] == mavlink2.PROTOCOL_MARKER_V2, "not a MAVLink 2 frame"
        messages = self.decoder.parse_buffer(data) or []
        assert messages and all(m.get_type() != "BAD_DATA" for m in messages), data
        return [(arrived, m) for m in messages]

    def send(self, message, codec=None):
        assert self.bridge_address is not None, "the bridge has not been heard yet"
        self.sock.sendto(message.pack(codec or self.codec), self.bridge_address)

    def heartbeat(self, codec=None):
        codec = codec or self.codec
        self.send(
            codec.heartbeat_encode(
                mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, mavlink2.MAV_STATE_ACTIVE
            ),
            codec,
        )

    def local_position(self, time_boot_ms, position_ned, velocity_ned, codec=None):
        codec = codec or self.codec
        self.send(codec.local_position_ned_encode(time_boot_ms, *position_ned, *velocity_ned), codec)

    def close(self):
        self.sock.close()


@pytest.fixture
def autopilot():
    endpoint = FakeAutopilot()
    yield endpoint
    endpoint.close()


def check_heartbeat(message):
    assert (message.get_srcSystem(), message.get_srcComponent()) == BRIDGE_IDS
    assert message.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
    assert message.autopilot == mavlink2.MAV_AUTOPILOT_INVALID
    assert (message.base_mode, message.custom_mode) == (0, 0)
    assert message.system_status == mavlink2.MAV_STATE_ACTIVE
    assert message.mavlink_version == 3


def check_interval_request(message, position_hz):
    assert (message.get_srcSystem(), message.get_srcComponent()) == BRIDGE_IDS
    assert (message.target_system, message.target_component) == (1, 1)
    assert message.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
    assert message.confirmation == 0
    assert message.param1 == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert message.param2 == pytest.approx(1e6 / position_hz)  # microseconds between messages
    assert (message.param3, message.param4, message.param5, message.param6, message.param7) == (0,) * 5


def check_setpoint(message, accel_enu):
    """Every field of one SET_POSITION_TARGET_LOCAL_NED carrying the ENU acceleration ``accel_enu``."""
    assert (message.get_srcSystem(), message.get_srcComponent()) == BRIDGE_IDS
    assert (message.target_system, message.target_component) == (1, 1)
    assert message.coordinate_frame == mavlink2.MAV_FRAME_LOCAL_NED
    assert message.type_mask == ACCELERATION_ONLY_TYPE_MASK == 0x0C3F
    assert (message.x, message.y, message.z, message.vx, message.vy, message.vz) == (0.0,) * 6
    assert (message.yaw, message.yaw_rate) == (0.0, 0.0)
    expected = ned_of(accel_enu).astype(np.float32)  # the wire carries float32
    assert np.array_equal(np.array([message.afx, message.afy, message.afz], np.float32), expected)


def test_the_type_mask_ignores_position_velocity_yaw_and_yaw_rate_and_uses_acceleration_per_the_dialect():
    for bit, entry in mavlink2.enums["POSITION_TARGET_TYPEMASK"].items():
        if entry.name.endswith("_ENUM_END"):
            continue
        is_set = bool(ACCELERATION_ONLY_TYPE_MASK & bit)
        if entry.description.startswith("Ignore acceleration"):
            assert not is_set, entry.name
        elif entry.description.startswith("Ignore"):  # position x/y/z, velocity x/y/z, yaw, yaw rate
            assert is_set, entry.name
        else:
            assert entry.name == "POSITION_TARGET_TYPEMASK_FORCE_SET" and not is_set


def test_each_command_goes_out_at_once_as_an_ned_acceleration_and_is_resent_at_the_rate_until_the_hold_limit(
    autopilot, caplog
):
    resend_hz, control_period_s, hold_limit_s, position_hz = 20.0, 0.4, 0.6, 5.0
    resend_period_s = 1.0 / resend_hz
    commands_enu = [
        np.array([0.10, -0.20, 0.05]),  # east, north, up (m/s^2)
        np.array([-0.30, 0.0, 0.0]),
        np.array([0.0, 0.25, -0.15]),
        np.array([0.05, 0.05, 0.21]),
    ]
    bridge = MavlinkBridge(
        f"udpout:127.0.0.1:{autopilot.port}",
        resend_hz=resend_hz,
        hold_limit_s=hold_limit_s,
        position_hz=position_hz,
    )
    received, sent_at = [], []
    try:
        start = time.monotonic()
        for k, command in enumerate(commands_enu):
            received += autopilot.receive_until(start + k * control_period_s)
            sent_at.append(time.monotonic())
            assert np.array_equal(bridge.send(command), ned_of(command))
        received += autopilot.receive_until(sent_at[-1] + hold_limit_s + 0.5)
        counters = bridge.counters
    finally:
        bridge.close()

    setpoints = []  # (arrival time, index of the command it carries)
    heartbeats = requests = 0
    for arrived, message in received:
        kind = message.get_type()
        if kind == "HEARTBEAT":
            check_heartbeat(message)
            heartbeats += 1
        elif kind == "COMMAND_LONG":
            check_interval_request(message, position_hz)
            requests += 1
        else:
            assert kind == "SET_POSITION_TARGET_LOCAL_NED"
            k = max(i for i, t in enumerate(sent_at) if t <= arrived)  # the command in force when it arrived
            check_setpoint(message, commands_enu[k])
            setpoints.append((arrived, k))

    # Nothing lost on the loopback: every message the bridge sent was received and decoded.
    assert len(setpoints) == counters.setpoints_sent
    assert heartbeats == counters.heartbeats_sent and requests == counters.interval_requests_sent
    duration = received[-1][0] - start
    assert heartbeats >= int(duration / HEARTBEAT_PERIOD_S) and requests == heartbeats  # no position arrived

    times = np.array([t for t, _ in setpoints])
    which = np.array([k for _, k in setpoints])
    for k in range(len(commands_enu)):
        first = times[which == k][0]
        assert first - sent_at[k] < TIMING_TOL_S, "a command goes out at once"
    gaps = np.diff(times)
    same_command = np.diff(which) == 0
    resend_gaps = gaps[same_command]
    assert np.all(np.abs(resend_gaps - resend_period_s) < TIMING_TOL_S), resend_gaps
    assert gaps.max() < resend_period_s + TIMING_TOL_S, "never a re-send period without a setpoint"
    # Between control periods: one immediate send, then re-sends for the rest of the period.
    per_period = np.bincount(which, minlength=len(commands_enu))
    expected = round(control_period_s / resend_period_s)
    assert np.all(np.abs(per_period[:-1] - expected) <= 1), per_period
    # After the last command: re-sent for hold_limit_s, then silence.
    last = times[which == len(commands_enu) - 1]
    assert last[-1] - sent_at[-1] <= hold_limit_s + TIMING_TOL_S
    assert last[-1] - sent_at[-1] >= hold_limit_s - resend_period_s - TIMING_TOL_S
    assert "re-sending stopped" in caplog.text
    rate_hz = len(resend_gaps) / resend_gaps.sum()
    assert rate_hz == pytest.approx(resend_hz, rel=0.1)
    print(
        f"\nMAVLink loopback: {len(setpoints)} SET_POSITION_TARGET_LOCAL_NED ({per_period.tolist()} per "
        f"command), {heartbeats} HEARTBEAT, {requests} COMMAND_LONG in {duration:.2f} s; re-send rate "
        f"{rate_hz:.2f} Hz (set {resend_hz:g}), re-send gaps {resend_gaps.min() * 1e3:.1f}-"
        f"{resend_gaps.max() * 1e3:.1f} ms, longest gap {gaps.max() * 1e3:.1f} ms, first send after the "
        f"command {max(times[which == k][0] - sent_at[k] for k in range(len(sent_at))) * 1e3:.2f} ms at most"
    )


def test_local_position_ned_is_read_as_enu_and_a_dead_link_or_a_missing_position_raise_named_errors(
    autopilot,
):
    bridge = MavlinkBridge(
        f"udpout:127.0.0.1:{autopilot.port}", link_timeout_s=0.4, position_timeout_s=0.2, position_hz=5.0
    )
    try:
        with pytest.raises(LinkLostError, match="no MAVLink message from system 1"):
            bridge.state()
        assert autopilot.receive_until(time.monotonic() + 0.2)  # the heartbeat: the reply address is known
        autopilot.heartbeat()
        with pytest.raises(NoPositionError, match="no LOCAL_POSITION_NED from system 1 component 1 yet"):
            bridge.wait_for_state(0.2)

        # Another vehicle's position (system 2) is not this vehicle's.
        other = mavlink2.MAVLink(None, srcSystem=2, srcComponent=1)
        autopilot.local_position(5, [9.0, 9.0, -9.0], [0.0, 0.0, 0.0], codec=other)
        with pytest.raises(NoPositionError):
            bridge.wait_for_state(0.1)

        rng = np.random.default_rng(7)
        sent = []
        for k in range(10):  # 20 Hz for 0.5 s
            position_ned, velocity_ned = rng.uniform(-50, 50, 3), rng.uniform(-3, 3, 3)
            autopilot.local_position(1000 + 50 * k, position_ned, velocity_ned)
            sent.append((1000 + 50 * k, position_ned.astype(np.float32), velocity_ned.astype(np.float32)))
            time.sleep(0.05)
        time_boot_ms, position_ned, velocity_ned = sent[-1]
        state = bridge.wait_for_state(0.2)
        assert state.time_boot_ms == time_boot_ms
        assert np.array_equal(state.position, [position_ned[1], position_ned[0], -position_ned[2]])
        assert np.array_equal(state.velocity, [velocity_ned[1], velocity_ned[0], -velocity_ned[2]])
        assert 0.0 <= state.age_s < 0.2
        counters = bridge.counters
        assert counters.positions_received == 10 and counters.messages_received == 12  # + heartbeat, system 2
        assert counters.bad_data == 0
        # The interval request stops once a position has arrived.
        requests_before = counters.interval_requests_sent
        autopilot.receive_until(time.monotonic() + 1.2 * HEARTBEAT_PERIOD_S)
        assert bridge.counters.interval_requests_sent == requests_before

        # Heartbeats only: the link is up, the position goes stale.
        autopilot.heartbeat()
        time.sleep(0.05)
        with pytest.raises(NoPositionError, match="s old"):
            bridge.state()
        # Silence: the link is lost.
        time.sleep(0.45)
        with pytest.raises(LinkLostError, match="link_timeout_s = 0.4"):
            bridge.state()
    finally:
        bridge.close()
    with pytest.raises(MavlinkLinkError, match="closed"):
        bridge.send(np.zeros(3))


def test_a_shielded_policy_flies_from_local_position_ned_through_the_bridge(autopilot):
    route = Route.generate("cttcttc", 0.5, np.random.default_rng(0))  # ENU about the autopilot's origin
    tracker = RouteTracker(route)
    policy = SafePolicy.scripted()
    with MavlinkBridge(f"udpout:127.0.0.1:{autopilot.port}", resend_hz=4.0) as bridge:
        assert autopilot.receive_until(time.monotonic() + 0.1)
        for k in (0, 1):  # half a metre into corridor 0, then into corridor 1
            point, tangent = route[k].point_at(0.5)
            position_ned, velocity_ned = ned_of(point), ned_of(0.5 * tangent)
            autopilot.local_position(42 + k, position_ned, velocity_ned)
            deadline = time.monotonic() + 0.5
            while bridge.wait_for_state(0.5).time_boot_ms != 42 + k and time.monotonic() < deadline:
                time.sleep(0.005)
            observation = bridge.observation()
            assert np.array_equal(observation.position, ned_of(position_ned.astype(np.float32)))
            assert np.array_equal(observation.velocity, ned_of(velocity_ned.astype(np.float32)))
            action = policy.act(observation, tracker=tracker)
            assert tracker.corridor_index == k
            assert action.status in ("nominal", "solved_closed_form") and np.linalg.norm(action.accel) > 0
            bridge.send(action)
            received = autopilot.receive_until(time.monotonic() + 0.1)
            setpoints = [m for _, m in received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
            assert len(setpoints) == 1
            check_setpoint(setpoints[0], action.accel)


@pytest.mark.parametrize(
    "option, value",
    [("resend_hz", 0.0), ("hold_limit_s", -1.0), ("link_timeout_s", float("nan")), ("target_system", 256)],
)
def test_settings_out_of_range_are_refused_naming_the_setting(autopilot, option, value):
    with pytest.raises(ValueError, match=option):
        MavlinkBridge(f"udpout:127.0.0.1:{autopilot.port}", **{option: value})


def test_a_command_that_is_not_a_finite_3_vector_is_refused(autopilot):
    with MavlinkBridge(f"udpout:127.0.0.1:{autopilot.port}") as bridge:
        for bad in (np.array([0.1, np.nan, 0.0]), np.zeros(2)):
            with pytest.raises(ValueError, match="finite \\(3,\\) vector"):
                bridge.send(bad)
        assert bridge.counters.setpoints_sent == 0


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_a_listening_bridge_answers_the_autopilot_once_heard_as_on_px4_sitls_offboard_link(autopilot):
    port = free_udp_port()
    command = np.array([0.12, -0.07, 0.03])
    with MavlinkBridge(f"udpin:127.0.0.1:{port}", resend_hz=20.0) as bridge:
        bridge.send(command)
        assert autopilot.receive_until(time.monotonic() + 0.1) == []  # no address to answer yet
        autopilot.bridge_address = ("127.0.0.1", port)
        autopilot.heartbeat()
        received = autopilot.receive_until(time.monotonic() + 0.3)
        with pytest.raises(NoPositionError):  # the link is up: the heartbeat was heard
            bridge.state()
    setpoints = [m for _, m in received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(setpoints) >= 4  # re-sent at 20 Hz for 0.3 s
    for message in setpoints:
        check_setpoint(message, command)


def test_a_rate_below_what_px4_needs_is_accepted_with_a_warning(autopilot, caplog):
    with MavlinkBridge(f"udpout:127.0.0.1:{autopilot.port}", resend_hz=1.0) as bridge:
        assert bridge.resend_period_s == 1.0
    assert "below 2 Hz: PX4 leaves offboard mode" in caplog.text


class UnpluggedTransport:
    """A byte transport whose device has gone: every read fails."""

    def select(self, timeout):
        return True

    def recv(self):
        raise OSError("device unplugged")

    def write(self, buf):
        pass

    def close(self):
        pass


def test_a_failed_transport_makes_every_later_call_raise_link_lost():
    with MavlinkBridge(UnpluggedTransport()) as bridge:
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:  # until the background thread has met the failure
            with pytest.raises(LinkLostError) as raised:
                bridge.state()
            if "transport failed" in str(raised.value):
                break
            time.sleep(0.01)
        for call in (bridge.state, lambda: bridge.send(np.zeros(3))):
            with pytest.raises(LinkLostError, match="transport failed: OSError\\('device unplugged'\\)"):
                call()
