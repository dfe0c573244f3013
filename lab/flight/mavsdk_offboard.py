"""Fly the shipped SafePolicy on a PX4 vehicle through MAVSDK-Python offboard acceleration setpoints.

Not run in CI (there is no autopilot there) and mavsdk is not a dependency of corridor_safe.  To run it
against PX4 SITL::

    make px4_sitl gz_x500                        # in a PX4-Autopilot checkout (offboard link: UDP 14540)
    pip install mavsdk                           # MAVSDK-Python; it starts its own mavsdk_server
    python lab/flight/mavsdk_offboard.py --address udp://:14540 --pattern cttcttc --seed 3 --altitude 30

What it does
------------
1. Connects, waits for a valid local position, arms and takes off to ``--altitude`` m.
2. Generates a route of ``--pattern`` (ENU, about PX4's local origin) starting 0.5 m behind the vehicle,
   first heading east; refuses one that would dip below ``--floor`` m above the take-off point.
3. Starts offboard mode with a zero acceleration setpoint, then once per control period
   (``policy.scenario.dt``, 1 s): reads ``position_velocity_ned``, converts it to ENU
   (:func:`corridor_safe.core.frames.ned_to_enu`), calls ``SafePolicy.act`` with a
   :class:`corridor_safe.runtime.tracker.RouteTracker` (which advances the corridor index) and sends the
   NED form of the shielded acceleration with ``offboard.set_acceleration_ned``.  MAVSDK re-sends the
   last setpoint at 20 Hz between calls (PX4 leaves offboard mode below 2 Hz).  Accelerations exclude
   gravity on both sides: PX4 adds the hover thrust.
4. Leaves offboard mode (PX4 falls back to holding position) on status ``route_complete``, on a fault
   (a stale position, any ``fault:*`` status such as ``fault:corridor_index``) or after
   ``--max-seconds``, then lands.

The same loop without MAVSDK, on pymavlink: :class:`corridor_safe.runtime.mavlink.MavlinkBridge`
(``pip install 'corridor-safe[mavlink]'``; see the README's "Flying it on an autopilot" section).
"""

from __future__ import annotations

import argparse
import asyncio

import numpy as np
from mavsdk import System
from mavsdk.offboard import AccelerationNed, OffboardError

from corridor_safe import FlightObservation, Route, SafePolicy
from corridor_safe.core.frames import enu_to_ned, ned_to_enu
from corridor_safe.runtime.tracker import RouteTracker

STALE_POSITION_S = 0.5  # s: leave offboard mode when the last position estimate is older than this


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--address", default="udp://:14540", help="MAVSDK system address (default: %(default)s)"
    )
    parser.add_argument("--pattern", default="cttcttc", help="route type string (default: %(default)s)")
    parser.add_argument(
        "--zeta", type=float, default=0.5, help="route complexity in (0, 1] (default: %(default)s)"
    )
    parser.add_argument("--seed", type=int, default=3, help="route seed (default: %(default)s)")
    parser.add_argument(
        "--altitude", type=float, default=30.0, help="take-off altitude, m (default: %(default)s)"
    )
    parser.add_argument(
        "--floor",
        type=float,
        default=5.0,
        help="lowest route altitude above take-off, m (default: %(default)s)",
    )
    parser.add_argument(
        "--max-seconds", type=float, default=600.0, help="offboard time limit (default: %(default)s)"
    )
    return parser.parse_args()


def route_from(position_enu: np.ndarray, args: argparse.Namespace, ground_z: float) -> Route:
    """The route of ``args.pattern`` starting 0.5 m behind ``position_enu`` heading east; SystemExit when its
    centre line comes closer than ``args.floor`` m to the take-off altitude ``ground_z``."""
    east = np.array([1.0, 0.0, 0.0])
    route = Route.generate(
        args.pattern, args.zeta, args.seed, start=position_enu - 0.5 * east, direction=east
    )
    lowest = min(
        float(corridor.point_at(s)[0][2])
        for corridor in route.corridors
        for s in np.linspace(0.0, corridor.centerline_length, 50)
    )
    if lowest - route[0].radius < ground_z + args.floor:
        raise SystemExit(
            f"route {args.pattern} seed {args.seed} comes down to {lowest - ground_z:.1f} m above take-off "
            f"(tube radius {route[0].radius} m, --floor {args.floor} m): choose another --seed or a higher "
            "--altitude"
        )
    return route


async def follow_position(drone: System, latest: dict) -> None:
    """Keep ``latest`` = the last position/velocity estimate in ENU and its arrival time (loop clock)."""
    loop = asyncio.get_running_loop()
    async for estimate in drone.telemetry.position_velocity_ned():
        p, v = estimate.position, estimate.velocity
        latest["position"] = ned_to_enu([p.north_m, p.east_m, p.down_m])
        latest["velocity"] = ned_to_enu([v.north_m_s, v.east_m_s, v.down_m_s])
        latest["at"] = loop.time()


async def fly(args: argparse.Namespace) -> None:
    policy = SafePolicy.default(mode="fail_safe")  # loaded before the flight: it blocks for a moment
    drone = System()
    await drone.connect(system_address=args.address)
    print(f"waiting for a vehicle on {args.address}")
    async for state in drone.core.connection_state():
        if state.is_connected:
            break
    async for health in drone.telemetry.health():
        if health.is_local_position_ok and health.is_home_position_ok:
            break
    await drone.telemetry.set_rate_position_velocity_ned(10.0)
    latest: dict = {}
    follower = asyncio.ensure_future(follow_position(drone, latest))
    loop = asyncio.get_running_loop()
    while "at" not in latest:
        await asyncio.sleep(0.1)
    ground_z = float(latest["position"][2])

    print(f"arming and taking off to {args.altitude} m")
    await drone.action.set_takeoff_altitude(args.altitude)
    await drone.action.arm()
    await drone.action.takeoff()
    while latest["position"][2] - ground_z < 0.95 * args.altitude:
        await asyncio.sleep(0.2)
    await asyncio.sleep(2.0)  # settle

    route = route_from(latest["position"], args, ground_z)
    tracker = RouteTracker(route)
    period = policy.scenario.dt
    print(f"{route}; control period {period} s")

    await drone.offboard.set_acceleration_ned(AccelerationNed(0.0, 0.0, 0.0))
    try:
        await drone.offboard.start()
    except OffboardError as error:
        print(f"offboard start refused: {error}; landing")
        await drone.action.land()
        return
    started = next_tick = loop.time()
    reason = f"--max-seconds {args.max_seconds} reached"
    while loop.time() - started < args.max_seconds:
        age = loop.time() - latest["at"]
        if age > STALE_POSITION_S:
            reason = f"position estimate {age:.2f} s old"
            break
        position, velocity = latest["position"], latest["velocity"]
        action = policy.act(FlightObservation(position, velocity, None, None), tracker=tracker)
        if action.status == "route_complete" or action.fault is not None:
            reason = f"policy status {action.status}"
            break
        north, east, down = (float(a) for a in enu_to_ned(action.accel))
        await drone.offboard.set_acceleration_ned(AccelerationNed(north, east, down))
        print(
            f"t={loop.time() - started:6.1f} s corridor {tracker.corridor_index} {action.status:<20} "
            f"a_ned=({north:+.3f}, {east:+.3f}, {down:+.3f}) m/s^2 |v|={np.linalg.norm(velocity):.2f} m/s"
        )
        next_tick += period
        await asyncio.sleep(max(0.0, next_tick - loop.time()))

    print(f"leaving offboard mode: {reason}; landing")
    await drone.offboard.stop()  # PX4 holds position
    await drone.action.land()
    follower.cancel()


if __name__ == "__main__":
    asyncio.run(fly(parse_args()))
