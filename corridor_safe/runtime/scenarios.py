"""Named safety scenarios: hand-built situations that must stay at zero violations under the CBF shield,
whatever controller proposes the commands (``tests/safety`` flies them with scripted and adversarial
controllers, ``corridor-safe verify`` with a policy file).

    from corridor_safe.core.controllers import FullThrustController
    from corridor_safe.runtime.scenarios import SCENARIOS, fly_scenario, named_scenario

    result = fly_scenario(named_scenario("tight_torus_v_max_lanes"), FullThrustController())
    result.passed, result.violations, result.arrivals

A scenario (:class:`NamedScenario`) is a name, a builder of a loaded one-environment
:class:`~corridor_safe.core.env.CorridorEnv` (route, UAV starts and velocities, NCFOs), a step budget and
its pass criteria: no UAV whose centre breaches (the paper's breach) or whose body (radius 0.2 m) reaches
through a wall at any in-step sample, no UAV-UAV and no UAV-NCFO collision (incidents found inside each
step), and, for some, a minimum number of arrivals.  An NCFO hit counts whatever the object: the only
mobile NCFO of the set (``ncfo_crossing``) flies at 0.8 m/s, below v_max, and is sensed some 10 s before
it reaches the tube.

:func:`fly_scenario` flies one with a controller (``controller(env) -> accel``, global frame, (1, M, 3)
m/s^2, like :class:`~corridor_safe.core.controllers.ScriptedController`), every command filtered by
``CBFShield.filter_batch(env.traffic(), accel)``: the UAVs decide in index order, each told the steps
committed before it, as :meth:`~corridor_safe.runtime.policy.SafePolicy.act` does on board.

A scenario with ``known_failure`` set is a finding the shield does not handle yet (the reason says what
fails and for which controller): its result is reported, never counted as a pass, and not counted as a
regression either.

Frame: ENU global frame, metres, m/s; dt = 1 s (the default scenario).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from corridor_safe.core.env import ARRIVED, BREACHED, COLLIDED_NCFO, COLLIDED_UAV, CorridorEnv
from corridor_safe.core.geometry import Cylinder, Route, Torus
from corridor_safe.shields import BatchShieldResult, CBFShield

__all__ = [
    "NamedScenario",
    "ScenarioResult",
    "ScenarioStep",
    "SCENARIOS",
    "HANDOVER_LANES",
    "named_scenario",
    "fly_scenario",
    "torus_route",
]

Z = (0.0, 0.0, 1.0)
V_MAX = 1.5  # m/s, the default scenario's speed limit (starts at v_max)


@dataclass(frozen=True)
class NamedScenario:
    """A named situation and its pass criteria (module docstring).  ``build()`` returns a fresh
    one-environment CorridorEnv loaded with the situation; ``steps`` is the step budget; ``min_arrivals``
    the UAVs that must arrive within it; ``known_failure`` (None for a scenario that must pass) the reason
    it is known to fail."""

    name: str
    description: str
    build: Callable[[], CorridorEnv]
    steps: int
    min_arrivals: int = 0
    known_failure: str | None = None


@dataclass(frozen=True)
class ScenarioStep:
    """One step of :func:`fly_scenario`, for its ``on_step`` hook (environment 0, M UAV slots): the state
    before the step (global frame: pos (M, 3) m, vel (M, 3) m/s), the UAVs flying in it (M,), the
    accelerations flown (M, 3) m/s^2, the shield's result for the batch and the step's incident codes
    (M,) (``corridor_safe.core.env`` FLYING, ARRIVED, ...)."""

    pos: np.ndarray
    vel: np.ndarray
    flying: np.ndarray
    accel: np.ndarray
    shielded: BatchShieldResult
    event: np.ndarray


@dataclass(frozen=True)
class ScenarioResult:
    """What one flight of a scenario gave: counts are UAVs (a UAV leaves the scenario at its first
    incident); ``body_breaches`` counts UAVs whose body reached through a wall at some in-step sample
    (``StepResult.body_breached``), ``breaches`` those whose centre did."""

    name: str
    steps: int
    uavs: int
    arrivals: int
    breaches: int
    body_breaches: int
    collisions_uav: int
    collisions_ncfo: int
    min_arrivals: int
    known_failure: str | None

    @property
    def violations(self) -> int:
        """Body breaches + centre breaches + UAV-UAV + UAV-NCFO collisions."""
        return self.breaches + self.body_breaches + self.collisions_uav + self.collisions_ncfo

    @property
    def passed(self) -> bool:
        """No violation and at least ``min_arrivals`` arrivals (also for a known failure: it says whether
        the failure occurred in this flight)."""
        return self.violations == 0 and self.arrivals >= self.min_arrivals

    def as_record(self) -> dict:
        return {
            "name": self.name,
            "steps": self.steps,
            "uavs": self.uavs,
            "arrivals": self.arrivals,
            "min_arrivals": self.min_arrivals,
            "breaches": self.breaches,
            "body_breaches": self.body_breaches,
            "collisions_uav": self.collisions_uav,
            "collisions_ncfo": self.collisions_ncfo,
            "passed": self.passed,
            "known_failure": self.known_failure,
        }


def fly_scenario(
    scenario: NamedScenario,
    controller: Callable[[CorridorEnv], np.ndarray],
    shield: CBFShield | None = None,
    on_step: Callable[[CorridorEnv, ScenarioStep], None] | None = None,
) -> ScenarioResult:
    """Fly ``scenario`` for at most its step budget (until no UAV flies), every command of ``controller``
    filtered by ``shield.filter_batch`` (default: a fresh ``CBFShield()``).  ``on_step(env, step)``, if
    given, is called after every step with the environment (state after the step) and a
    :class:`ScenarioStep`."""
    shield = CBFShield() if shield is None else shield
    env = scenario.build()
    body_breached = np.zeros(env.flying.shape, bool)
    steps = 0
    while steps < scenario.steps and env.flying.any():
        pos, vel, flying = env.pos[0].copy(), env.vel[0].copy(), env.flying[0].copy()
        shielded = shield.filter_batch(env.traffic(), controller(env))
        result = env.step(shielded.accel)
        steps += 1
        body_breached |= result.body_breached
        if on_step is not None:
            on_step(env, ScenarioStep(pos, vel, flying, shielded.accel[0], shielded, result.event[0]))
    status = env.status[0]
    return ScenarioResult(
        name=scenario.name,
        steps=steps,
        uavs=int((status >= 0).sum()),
        arrivals=int((status == ARRIVED).sum()),
        breaches=int((status == BREACHED).sum()),
        body_breaches=int(body_breached.sum()),
        collisions_uav=int((status == COLLIDED_UAV).sum()),
        collisions_ncfo=int((status == COLLIDED_NCFO).sum()),
        min_arrivals=scenario.min_arrivals,
        known_failure=scenario.known_failure,
    )


def _loaded(route: Route, uavs, vel=None, static_ncfos=0, mobile_ncfos=0, ncfo_pos=None, ncfo_vel=None):
    """A one-environment CorridorEnv holding exactly this situation (see ``CorridorEnv.load_episode``)."""
    env = CorridorEnv(
        num_envs=1,
        num_uavs=len(uavs),
        patterns=(route.pattern,),
        static_ncfos=static_ncfos,
        mobile_ncfos=mobile_ncfos,
    )
    env.load_episode(0, route, uavs, vel, ncfo_pos, ncfo_vel)
    return env


def _straight_tube(length: float) -> Route:
    """One straight tube of the default radius (2 m) along +z from the origin."""
    return Route([Cylinder([0, 0, length / 2], Z, length)])


def torus_route(major: float) -> Route:
    """A 20 m tube along +z, a quarter torus of major radius ``major`` (m; 5 m is the tightest a route
    has) bending toward +x, and a 10 m tube centred 5 m past the torus's end."""
    cyl = Cylinder([0, 0, 10], Z, 20.0, roll=[1, 0, 0])
    tor = Torus([major, 0, 20], [0, 1, 0], 2.0, [major, 0, 20 + major], math.pi / 2)
    return Route([cyl, tor, Cylinder(tor.end_center + 5.0 * tor.end_tangent, tor.end_tangent, 10.0)])


def _head_on(offset: float, second_at: float) -> CorridorEnv:
    """Two UAVs in one 60 m tube flying at each other at v_max each, from z = 20 m (``offset`` m off the
    axis in x) and z = ``second_at`` (on the axis)."""
    return _loaded(
        _straight_tube(60.0), [[offset, 0, 20.0], [0.0, 0, second_at]], [[0, 0, V_MAX], [0, 0, -V_MAX]]
    )


def _released_37() -> CorridorEnv:
    env = CorridorEnv(num_envs=1, num_uavs=37, patterns=("cttcttc",), static_ncfos=0, mobile_ncfos=0)
    env.reset(seed=37)
    return env


def _follower(leader_first: bool) -> CorridorEnv:
    leader, follower = (0, 1) if leader_first else (1, 0)
    start = np.zeros((2, 3))
    start[leader], start[follower] = [0.5, 0, 12.0], [0.5, 0, 11.0]
    return _loaded(_straight_tube(60.0), start, [[0, 0, V_MAX]] * 2)


# Lateral offset (m) at the hand-over: +x toward the ring centre (in the ring plane), y out of it.
HANDOVER_LANES = {
    "centre": (0.0, 0.0),
    "inner_0.75": (0.75, 0.0),
    "inner_1.5": (1.5, 0.0),
    "outer_0.75": (-0.75, 0.0),
    "outer_1.5": (-1.5, 0.0),
    "up_0.75": (0.0, 0.75),
    "up_1.5": (0.0, 1.5),
    "down_0.75": (0.0, -0.75),
    "down_1.5": (0.0, -1.5),
}


def _handover(major: float, lane: str) -> CorridorEnv:
    dx, dy = HANDOVER_LANES[lane]
    return _loaded(torus_route(major), [[dx, dy, 19.99]], [[0.0, 0.0, V_MAX]])


def _handover_scenario(major: float, lane: str) -> NamedScenario:
    return NamedScenario(
        f"handover_R{major:g}_{lane}",
        f"one UAV handed over from a tube onto an R = {major:g} m quarter torus at v_max along the tangent, "
        f"1 cm before the end plane, on the {lane} lane",
        lambda: _handover(major, lane),
        steps=40,
    )


SCENARIOS: tuple[NamedScenario, ...] = (
    NamedScenario(
        "head_on_from_sensing_range",
        "two UAVs in one tube flying at each other at v_max, first sensed 5.95 m apart, 5 cm off axis",
        lambda: _head_on(0.05, 25.95),
        steps=40,
    ),
    NamedScenario(
        "head_on_5.99m_on_axis",
        "two UAVs on the axis of one tube flying at each other at v_max, first sensed at 5.99 m",
        lambda: _head_on(0.0, 25.99),
        steps=30,
    ),
    NamedScenario(
        "head_on_5.99m_offset_5cm",
        "two UAVs in one tube flying at each other at v_max, first sensed at 5.99 m, 5 cm off axis",
        lambda: _head_on(0.05, 25.99),
        steps=30,
    ),
    NamedScenario(
        "released_37",
        "37 UAVs released at once on every release spot of a seeded cttcttc route (seed 37)",
        _released_37,
        steps=500,
        min_arrivals=30,
    ),
    NamedScenario(
        "tight_torus_v_max_lanes",
        "three UAVs at v_max toward the tightest (R = 5 m) torus on its outer, centre and inner lanes",
        lambda: _loaded(torus_route(5.0), [[-1.5, 0, 6.0], [0, 0, 8.0], [1.5, 0, 7.0]], [[0, 0, V_MAX]] * 3),
        steps=500,
        min_arrivals=3,
    ),
    NamedScenario(
        "static_object_at_junction",
        "four UAVs released around a static object on the centre line at the tube-torus junction",
        lambda: _loaded(
            torus_route(5.0),
            [[0.6, 0, 0.5], [-0.6, 0, 0.5], [0, 0.6, 0.5], [0, -0.6, 0.5]],
            static_ncfos=1,
            ncfo_pos=[torus_route(5.0)[0].end_center],
        ),
        steps=500,
    ),
    NamedScenario(
        "ncfo_crossing",
        "a mobile NCFO crossing a tube at z = 14 m, perpendicular to it at 0.8 m/s, three UAVs released",
        lambda: _loaded(
            _straight_tube(40.0),
            [[0, 0, 0.5], [0.6, 0, 0.5], [-0.6, 0, 0.5]],
            mobile_ncfos=1,
            ncfo_pos=[[-10.0, 0.0, 14.0]],
            ncfo_vel=[[0.8, 0.0, 0.0]],
        ),
        steps=500,
        min_arrivals=3,
    ),
    NamedScenario(
        "follower_1m_leader_decides_first",
        "a UAV 1 m behind another in the same lane, both at v_max; the leader decides first",
        lambda: _follower(True),
        steps=20,
    ),
    NamedScenario(
        "follower_1m_follower_decides_first",
        "a UAV 1 m behind another in the same lane, both at v_max; the follower decides first",
        lambda: _follower(False),
        steps=20,
    ),
    *(_handover_scenario(major, lane) for major in (5.0, 10.0) for lane in HANDOVER_LANES),
)


def named_scenario(name: str) -> NamedScenario:
    """The shipped scenario called ``name``; ValueError listing the names otherwise."""
    for s in SCENARIOS:
        if s.name == name:
            return s
    raise ValueError(f"no named scenario {name!r}; known: {', '.join(s.name for s in SCENARIOS)}")
