"""MAVLink bridge to PX4 or ArduPilot: each ``SafeAction`` as an NED acceleration setpoint, and the vehicle's
``LOCAL_POSITION_NED`` as the position and velocity of a ``FlightObservation`` (optional extra ``mavlink``:
``pip install 'corridor-safe[mavlink]'``, pymavlink).

Frames
------
corridor_safe's global frame is ENU (x east, y north, z up; metres, m/s, m/s^2; accelerations without
gravity).  The autopilot's local frame is NED (x north, y east, z down) about its EKF origin.  The bridge
converts both ways (:mod:`corridor_safe.core.frames`): a route must be given in ENU about the same
origin (NED position (n, e, d) is ENU (e, n, -d); :func:`~corridor_safe.core.frames.route_ned_to_enu`
converts a route planned in NED).  The acceleration setpoint excludes gravity on both sides: the
autopilot adds the hover thrust, so ``accel = 0`` holds the current velocity.

What is sent
------------
* ``SET_POSITION_TARGET_LOCAL_NED`` in ``MAV_FRAME_LOCAL_NED`` to (``target_system``,
  ``target_component``) with :data:`ACCELERATION_ONLY_TYPE_MASK`: position, velocity, yaw and yaw rate
  ignored, ``afx, afy, afz`` used as an acceleration (the ``FORCE_SET`` bit clear).  PX4 (offboard mode)
  and ArduPilot (Copter, guided mode) accept this mask.  Ignored fields are sent as zero.
* Each :meth:`MavlinkBridge.send` goes out at once; between calls the last setpoint is re-sent every
  ``1 / resend_hz`` s (PX4 leaves offboard mode below 2 Hz), until it is older than ``hold_limit_s``:
  then re-sending stops, so a stalled control loop hands over to the autopilot's own offboard-loss
  failsafe (PX4 ``COM_OF_LOSS_T``, ArduPilot ``GUID_TIMEOUT``) instead of flying a stale command.
* ``HEARTBEAT`` every second (``MAV_TYPE_ONBOARD_CONTROLLER``, ``MAV_AUTOPILOT_INVALID``,
  ``MAV_STATE_ACTIVE``).
* Until the first ``LOCAL_POSITION_NED`` arrives: once a second, ``COMMAND_LONG``
  ``MAV_CMD_SET_MESSAGE_INTERVAL`` asking for ``LOCAL_POSITION_NED`` at ``position_hz`` (ArduPilot does
  not stream it on every link by default).

All frames are MAVLink 2 (pymavlink's v2.0 codec; the bridge keeps its own codec, so pymavlink's global
dialect setting does not matter).

What is read
------------
``LOCAL_POSITION_NED`` from (``target_system``, ``target_component``), converted to ENU; any message from
``target_system`` keeps the link alive.  :meth:`MavlinkBridge.state` raises :class:`LinkLostError` when
nothing was heard from the autopilot for ``link_timeout_s`` (or ever) and :class:`NoPositionError` when the
link is up but no ``LOCAL_POSITION_NED`` arrived within ``position_timeout_s``.

Threads
-------
One background thread receives and re-sends; :meth:`send`, :meth:`state` and :meth:`observation` may be
called from the control thread.  Sending is serialised by a lock; received state is swapped under it.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from corridor_safe.core.frames import enu_to_ned, ned_to_enu
from corridor_safe.runtime.flight import FlightObservation
from corridor_safe.runtime.policy import SafeAction

try:
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common as mavlink2
except ImportError as exc:  # the optional extra
    raise ImportError(
        "corridor_safe.runtime.mavlink needs pymavlink: pip install 'corridor-safe[mavlink]'"
    ) from exc

__all__ = [
    "ACCELERATION_ONLY_TYPE_MASK",
    "HEARTBEAT_PERIOD_S",
    "PX4_MIN_SETPOINT_HZ",
    "MavlinkLinkError",
    "LinkLostError",
    "NoPositionError",
    "VehicleState",
    "BridgeCounters",
    "MavlinkBridge",
]

log = logging.getLogger(__name__)

ACCELERATION_ONLY_TYPE_MASK = (
    mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)  # = 3135 = 0x0C3F: the acceleration bits (64, 128, 256) and FORCE_SET (512) clear
PX4_MIN_SETPOINT_HZ = 2.0  # Hz: PX4 leaves offboard mode when setpoints arrive less often
HEARTBEAT_PERIOD_S = 1.0  # s, also the period of the message-interval request until a position arrives
_POLL_S = 0.05  # s, longest wait for incoming data when nothing is due


class MavlinkLinkError(RuntimeError):
    """The bridge cannot give a vehicle state or is closed (base of :class:`LinkLostError` and
    :class:`NoPositionError`)."""


class LinkLostError(MavlinkLinkError):
    """Nothing heard from the autopilot (``target_system``) for ``link_timeout_s``, or never."""


class NoPositionError(MavlinkLinkError):
    """The link is up but no ``LOCAL_POSITION_NED`` from the autopilot within ``position_timeout_s``."""


@dataclass(frozen=True)
class VehicleState:
    """The autopilot's last local position estimate, in ENU about its EKF origin.

    position (3,) m; velocity (3,) m/s; time_boot_ms: the autopilot's timestamp of the estimate (ms since
    its boot); age_s: seconds between its arrival and the call that returned it.
    """

    position: np.ndarray
    velocity: np.ndarray
    time_boot_ms: int
    age_s: float


@dataclass
class BridgeCounters:
    """Messages the bridge sent and received since it opened (sent = handed to the transport)."""

    setpoints_sent: int = 0
    heartbeats_sent: int = 0
    interval_requests_sent: int = 0
    messages_received: int = 0
    positions_received: int = 0
    bad_data: int = 0


@dataclass
class _Setpoint:
    accel_ned: np.ndarray
    commanded_at: float  # time.monotonic() of the send() that set it
    resend_at: float  # when the next re-send is due (a fixed schedule from commanded_at: no drift)


@dataclass
class _LinkState:
    heard_at: float | None = None  # monotonic time of the last message from target_system
    position: VehicleState | None = None
    position_at: float | None = None
    counters: BridgeCounters = field(default_factory=BridgeCounters)


class MavlinkBridge:
    """A MAVLink link to one autopilot (see the module docstring for every message and rule).

    ``connection``: a pymavlink connection string (``"udpin:0.0.0.0:14540"`` to listen where PX4 SITL's
    offboard link sends, ``"udpout:HOST:PORT"``, ``"tcp:HOST:PORT"``, a serial device with pyserial) or an
    open ``mavutil`` connection; only its byte transport (``recv``, ``write``, ``select``) is used.  With
    ``udpin`` nothing goes out until the autopilot has been heard.

    ``resend_hz`` (> 0; below :data:`PX4_MIN_SETPOINT_HZ` a warning is logged): the re-send rate of the
    last setpoint; ``hold_limit_s``: the age beyond which it is no longer re-sent; ``link_timeout_s`` /
    ``position_timeout_s``: see :class:`LinkLostError` / :class:`NoPositionError`; ``position_hz``: the
    ``LOCAL_POSITION_NED`` rate requested (None: no request).  ``source_system`` / ``source_component``:
    the bridge's own ids (default: the vehicle's system, ``MAV_COMP_ID_ONBOARD_COMPUTER``).

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        connection,
        *,
        target_system: int = 1,
        target_component: int = 1,
        source_system: int = 1,
        source_component: int = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER,
        resend_hz: float = 10.0,
        hold_limit_s: float = 3.0,
        link_timeout_s: float = 3.0,
        position_timeout_s: float = 1.0,
        position_hz: float | None = 10.0,
    ):
        for name, value in (
            ("resend_hz", resend_hz),
            ("hold_limit_s", hold_limit_s),
            ("link_timeout_s", link_timeout_s),
            ("position_timeout_s", position_timeout_s),
        ) + ((("position_hz", position_hz),) if position_hz is not None else ()):
            if isinstance(value, bool) or not (
                isinstance(value, (int, float)) and math.isfinite(value) and value > 0
            ):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        for name, value in (
            ("target_system", target_system),
            ("target_component", target_component),
            ("source_system", source_system),
            ("source_component", source_component),
        ):
            if isinstance(value, bool) or not (isinstance(value, int) and 0 <= value <= 255):
                raise ValueError(f"{name} must be a MAVLink id, an integer in [0, 255], got {value!r}")
        if resend_hz < PX4_MIN_SETPOINT_HZ:
            log.warning(
                "resend_hz = %g is below %g Hz: PX4 leaves offboard mode",
                resend_hz,
                PX4_MIN_SETPOINT_HZ,
            )
        self.target_system = target_system
        self.target_component = target_component
        self.resend_period_s = 1.0 / float(resend_hz)
        self.hold_limit_s = float(hold_limit_s)
        self.link_timeout_s = float(link_timeout_s)
        self.position_timeout_s = float(position_timeout_s)
        self.position_hz = None if position_hz is None else float(position_hz)
        if isinstance(connection, str):
            connection = mavutil.mavlink_connection(
                connection, source_system=source_system, source_component=source_component
            )
        self._transport = connection
        self._encoder = mavlink2.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self._decoder = mavlink2.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self._decoder.robust_parsing = True  # bad bytes come back as MAVLink_bad_data, never raise
        self._lock = threading.Lock()
        self._opened_at = time.monotonic()
        self._setpoint: _Setpoint | None = None
        self._hold_expired_logged = False
        self._received = _LinkState()
        self._next_heartbeat = self._opened_at
        self._stop = threading.Event()
        self._failure: Exception | None = None
        self._worker = threading.Thread(target=self._run, name="corridor_safe.mavlink", daemon=True)
        self._worker.start()

    # ------------------------------------------------------------------ control thread
    def send(self, action: SafeAction | np.ndarray) -> np.ndarray:
        """Send a ``SafeAction``'s acceleration (or an ENU (3,) acceleration, m/s^2) now as the NED setpoint
        and keep re-sending it until the next call; returns the NED acceleration sent."""
        accel = action.accel if isinstance(action, SafeAction) else action
        accel = np.asarray(accel, dtype=float)
        if accel.shape != (3,) or not np.all(np.isfinite(accel)):
            raise ValueError(f"acceleration must be a finite (3,) vector, got {accel.tolist()!r}")
        accel_ned = enu_to_ned(accel)
        with self._lock:
            self._check_open()
            now = time.monotonic()
            self._setpoint = _Setpoint(accel_ned, now, now + self.resend_period_s)
            self._hold_expired_logged = False
            self._send_setpoint(accel_ned)
        return accel_ned

    def state(self) -> VehicleState:
        """The last ``LOCAL_POSITION_NED`` in ENU; raises :class:`LinkLostError` or
        :class:`NoPositionError` (module docstring)."""
        with self._lock:
            self._check_open()
            now = time.monotonic()
            heard_at, position, position_at = (
                self._received.heard_at,
                self._received.position,
                self._received.position_at,
            )
        sysid = self.target_system
        if heard_at is None:
            raise LinkLostError(
                f"no MAVLink message from system {sysid} in the {now - self._opened_at:.2f} s since the "
                f"bridge opened"
            )
        if now - heard_at > self.link_timeout_s:
            raise LinkLostError(
                f"no MAVLink message from system {sysid} for {now - heard_at:.2f} s "
                f"(link_timeout_s = {self.link_timeout_s:g})"
            )
        if position is None:
            raise NoPositionError(
                f"no LOCAL_POSITION_NED from system {sysid} component {self.target_component} yet "
                f"(link up; is the autopilot's local position estimate valid?)"
            )
        age = now - position_at
        if age > self.position_timeout_s:
            raise NoPositionError(
                f"last LOCAL_POSITION_NED from system {sysid} is {age:.2f} s old "
                f"(position_timeout_s = {self.position_timeout_s:g})"
            )
        return VehicleState(position.position, position.velocity, position.time_boot_ms, age)

    def wait_for_state(self, timeout_s: float) -> VehicleState:
        """:meth:`state` once the link and a position are there, polling for up to ``timeout_s`` s; then
        raises what :meth:`state` raises."""
        deadline = time.monotonic() + float(timeout_s)
        while True:
            try:
                return self.state()
            except MavlinkLinkError:
                if time.monotonic() >= deadline:
                    raise
            time.sleep(0.01)

    def observation(self, route=None, corridor_index: int | None = None, **objects) -> FlightObservation:
        """A :class:`FlightObservation` with the vehicle's ENU position and velocity from :meth:`state`
        (raises as it does); ``route`` (ENU about the autopilot's origin), ``corridor_index`` and the
        ``objects_*`` keyword fields as given (route and index None: ``SafePolicy.act(observation,
        tracker=...)`` takes them from its :class:`~corridor_safe.runtime.tracker.RouteTracker`)."""
        state = self.state()
        return FlightObservation(state.position, state.velocity, route, corridor_index, **objects)

    @property
    def counters(self) -> BridgeCounters:
        """A copy of the message counters."""
        with self._lock:
            return BridgeCounters(**vars(self._received.counters))

    def close(self) -> None:
        """Stop re-sending, stop the background thread and close the transport (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._worker.join()
        self._transport.close()

    def __enter__(self) -> MavlinkBridge:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ background thread
    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                with self._lock:
                    due = self._send_due(now)
                wait = min(max(due - time.monotonic(), 0.0), _POLL_S)
                if self._transport.select(wait):
                    self._receive()
        except Exception as exc:  # a transport failure: every later call raises it
            log.exception("MAVLink bridge thread stopped")
            self._failure = exc

    def _send_due(self, now: float) -> float:
        """Send what is due at ``now`` (called under the lock); return when the next send is due."""
        if now >= self._next_heartbeat:
            self._send(
                self._encoder.heartbeat_encode(
                    mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                    mavlink2.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mavlink2.MAV_STATE_ACTIVE,
                )
            )
            self._received.counters.heartbeats_sent += 1
            if self.position_hz is not None and self._received.position is None:
                self._send(
                    self._encoder.command_long_encode(
                        self.target_system,
                        self.target_component,
                        mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                        0,
                        mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                        1e6 / self.position_hz,
                        0,
                        0,
                        0,
                        0,
                        0,
                    )
                )
                self._received.counters.interval_requests_sent += 1
            self._next_heartbeat += HEARTBEAT_PERIOD_S * max(
                1, math.ceil((now - self._next_heartbeat) / HEARTBEAT_PERIOD_S)
            )
        due = self._next_heartbeat
        setpoint = self._setpoint
        if setpoint is not None:
            if now - setpoint.commanded_at > self.hold_limit_s:
                if not self._hold_expired_logged:
                    log.warning(
                        "MAVLink setpoint not renewed for %.2f s (hold_limit_s = %g): re-sending stopped",
                        now - setpoint.commanded_at,
                        self.hold_limit_s,
                    )
                    self._hold_expired_logged = True
            else:
                if now >= setpoint.resend_at:
                    self._send_setpoint(setpoint.accel_ned)
                    setpoint.resend_at += self.resend_period_s
                    if setpoint.resend_at <= now:  # fell behind by a whole period: restart the schedule
                        setpoint.resend_at = now + self.resend_period_s
                due = min(due, setpoint.resend_at)
        return due

    def _send_setpoint(self, accel_ned: np.ndarray) -> None:
        """One SET_POSITION_TARGET_LOCAL_NED (called under the lock)."""
        self._send(
            self._encoder.set_position_target_local_ned_encode(
                self._time_boot_ms(),
                self.target_system,
                self.target_component,
                mavlink2.MAV_FRAME_LOCAL_NED,
                ACCELERATION_ONLY_TYPE_MASK,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                float(accel_ned[0]),
                float(accel_ned[1]),
                float(accel_ned[2]),
                0.0,
                0.0,
            )
        )
        self._received.counters.setpoints_sent += 1

    def _send(self, message) -> None:
        self._transport.write(message.pack(self._encoder))

    def _time_boot_ms(self) -> int:
        """Milliseconds since the bridge opened (the sender's timestamp field, uint32)."""
        return int((time.monotonic() - self._opened_at) * 1000.0) & 0xFFFFFFFF

    def _receive(self) -> None:
        data = self._transport.recv()
        if not data:
            return
        messages = self._decoder.parse_buffer(bytes(data)) or []
        now = time.monotonic()
        with self._lock:
            received = self._received
            for message in messages:
                if message.get_type() == "BAD_DATA":
                    received.counters.bad_data += 1
                    continue
                received.counters.messages_received += 1
                if message.get_srcSystem() != self.target_system:
                    continue
                received.heard_at = now
                if (
                    message.get_msgId() == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED
                    and message.get_srcComponent() == self.target_component
                ):
                    received.position = VehicleState(
                        ned_to_enu([message.x, message.y, message.z]),
                        ned_to_enu([message.vx, message.vy, message.vz]),
                        int(message.time_boot_ms),
                        0.0,
                    )
                    received.position_at = now
                    received.counters.positions_received += 1

    def _check_open(self) -> None:
        if self._stop.is_set():
            raise MavlinkLinkError("the MAVLink bridge is closed")
        if self._failure is not None:
            raise LinkLostError(f"the MAVLink transport failed: {self._failure!r}") from self._failure
