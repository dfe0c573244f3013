"""Soak: random shielded flights, one after another, until a time budget ends or the first violation of
what the shield guarantees; each flight re-flown exactly from a replay file.

What counts as a violation (the braking-path shield's guarantee, ``README.md``'s safety section and
shields/core/SAFE_SET.md, which holds for UAVs that are all in the safe set): once every UAV of the
flight is in the safe set (:func:`fly`), any centre breach (``BREACHED``), body breach
(``StepResult.body_breached``), UAV-UAV collision or static-object collision; and at any time a command
that is not finite or lies outside the a_max ball, or an exception raised while flying.  The same
incidents before that (a UAV released against the wall is outside the set - SAFE_SET.md's "outside S",
where the shield's escape is no guarantee - and its escape can push a neighbour out too) are counted
and reported, not violations.  Mobile non-cooperative objects (NCFOs) carry no guarantee: their hits are
counted with the evaluator's rule (:func:`~corridor_safe.runtime.evaluation.classify_ncfo_hits`:
avoidable, unavoidable, fast) and reported, and the soak goes on.

Flights (:func:`draw_flight`) are a function of (seed, flight index) alone, drawn from
``SeedSequence([seed, index])``:

* ``release``: a route of 1..12 corridors of random kinds at a random zeta in (0.05, 1], 1..12 UAVs
  released at rest on the grid of the first start plane (the simulator's own episode generator);
* ``dense``: the same with 24..37 UAVs released at once;
* ``handover``: UAVs loaded at v_max (1.5 m/s) along the centre line, 0.01..2 m before the end plane of the
  first corridor, on random lanes (0..1.6 m off the centre line), each state checked to lie in the
  shield's safe set (:meth:`CBFShield.state_is_safe`, against the route, the static objects and the UAVs
  placed before it) - the guarantee holds from the safe set;
* ``self_crossing``: long routes of mostly large tori, the episode seed redrawn (up to
  SELF_CROSSING_TRIES times) until tubes of two non-adjacent corridors overlap (:func:`crosses_itself`);
* ``torus_chain``: chains of 2..5 short tori (zeta in (0.05, 0.3)) between cylinders.

Every flight draws its controller (scripted, random, full-thrust, or ``default``: the shipped int8 policy,
one ONNX call per UAV as the evaluator flies it, :class:`~corridor_safe.core.controllers.LearnedController`),
0..6 static and 0..6 mobile NCFOs, and their speed range: up to v_max, or above it (FAST_NCFO_SHARE of the
flights; those hits are counted as ``fast``).  Commands are shielded by
:meth:`CBFShield.filter_batch` (braking-path safe set), as ``evaluate --shield`` does.

A :class:`SoakFlight` is the flight's complete initial state (the route as a
:mod:`corridor_safe.core.route_json` document, UAV states, NCFO states, waypoints and speeds, the
controller and its seed); the soak flies the flight *as loaded from that state* (:func:`fly`), so a replay
file (:func:`write_replay`) re-flies it bit for bit, whatever later changes to the generator.

Frames and units: global frame (ENU), m, s, m/s, m/s^2.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from corridor_safe.core.env import (
    ABSENT,
    BREACHED,
    COLLIDED_NCFO,
    COLLIDED_UAV,
    STATUS_NAMES,
    CorridorEnv,
)
from corridor_safe.core.geometry import Route, RouteArrays
from corridor_safe.core.io import write_json_atomic
from corridor_safe.core.kinematics import cross3, norm3
from corridor_safe.core.route_json import route_from_dict, route_to_dict
from corridor_safe.core.scenario import DEFAULT_SCENARIO
from corridor_safe.shields import STATUSES, CBFShield

from .controllers import BUILT_IN_CONTROLLERS, controller_factory
from .evaluation import NcfoHits, classify_ncfo_hits, ncfo_in_step_distances

__all__ = [
    "CONTROLLERS",
    "KINDS",
    "VIOLATION_KINDS",
    "IN_SAFE_SET_STATUSES",
    "SoakFlight",
    "FlightResult",
    "SoakReport",
    "draw_flight",
    "fly",
    "crosses_itself",
    "violation_rate_upper_bound",
    "write_replay",
    "load_replay",
    "replay",
    "soak",
]

CONTROLLERS = BUILT_IN_CONTROLLERS
KINDS = ("release", "dense", "handover", "self_crossing", "torus_chain")
KIND_SHARES = (0.25, 0.2, 0.2, 0.2, 0.15)  # of the flights drawn
VIOLATION_KINDS = (
    "breach",
    "body_breach",
    "collision_uav",
    "collision_static",
    "command_not_finite",
    "command_out_of_ball",
    "exception",
)
MAX_CORRIDORS = 12
FAST_NCFO_SHARE = 0.3  # flights whose mobile NCFOs fly faster than v_max (up to 2 v_max)
MAX_NCFOS = 6  # static and mobile, each
SELF_CROSSING_TRIES = 50  # episode seeds tried for a route that crosses itself
HANDOVER_TRIES = 30  # lane draws per hand-over UAV before it is left out
HANDOVER_MAX_LANE = 1.6  # m, largest lateral offset of a hand-over UAV from the centre line
HANDOVER_MAX_BEFORE_END = 2.0  # m, largest distance of a hand-over UAV before the end plane
CROSSING_SPACING = 0.5  # m, centre-line sample spacing of crosses_itself
BALL_TOL = 1e-9  # relative slack on the a_max ball
# shield statuses whose state is in the safe set, or whose command keeps the checked path (state_safe)
IN_SAFE_SET_STATUSES = (
    "nominal",
    "blended",
    "backup_braking",
    "solved_closed_form",
    "solved",
    "solved_polished",
)
_IN_SAFE_SET_CODES = [STATUSES.index(name) for name in IN_SAFE_SET_STATUSES]
REPLAY_FORMAT = "corridor_safe.soak_replay"
REPLAY_VERSION = 1


# --------------------------------------------------------------------------- flights
@dataclass(frozen=True)
class SoakFlight:
    """The complete initial state of one soak flight, JSON-able (global frame, m, m/s).

    ``seed``, ``index``: where it was drawn (:func:`draw_flight`); ``kind``, ``pattern``, ``zeta``,
    ``ncfo_speed_range`` and ``self_crossing`` describe the draw.  ``route``: a route_json document.
    ``uav_pos``, ``uav_vel`` (n, 3); NCFOs, static ones first: ``ncfo_pos``, ``ncfo_vel`` (J, 3),
    ``ncfo_speed`` (J,), ``ncfo_waypoints`` (J, W, 3) and ``ncfo_target`` (J,) as the simulator moves them.
    ``controller`` (one of CONTROLLERS) and ``controller_seed``: the episode seed the simulator is reset
    with, from which the random controller draws its streams.
    """

    seed: int
    index: int
    kind: str
    controller: str
    controller_seed: int
    pattern: str
    zeta: float
    ncfo_speed_range: list
    self_crossing: bool
    route: dict
    uav_pos: list
    uav_vel: list
    static_ncfos: int
    mobile_ncfos: int
    ncfo_pos: list
    ncfo_vel: list
    ncfo_speed: list
    ncfo_waypoints: list
    ncfo_target: list

    @property
    def uavs(self) -> int:
        return len(self.uav_pos)

    @property
    def fast_ncfos(self) -> bool:
        """The mobile NCFOs of this flight fly faster than v_max."""
        return self.mobile_ncfos > 0 and self.ncfo_speed_range[0] >= DEFAULT_SCENARIO.v_max

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> SoakFlight:
        return cls(**data)


def _draw_pattern(rng: np.random.Generator, kind: str) -> tuple[str, float]:
    """(route type string, zeta) of a flight of ``kind``."""
    if kind == "torus_chain":
        tori, chains = int(rng.integers(2, 6)), int(rng.integers(1, 3))
        return ("t" * tori + "c") * chains, float(rng.uniform(0.05, 0.3))
    if kind == "self_crossing":
        n, torus_share, zeta = (
            int(rng.integers(8, MAX_CORRIDORS + 1)),
            rng.uniform(0.6, 1.0),
            rng.uniform(0.85, 1.0),
        )
    else:
        low = 2 if kind == "handover" else 1
        n, torus_share, zeta = (
            int(rng.integers(low, MAX_CORRIDORS + 1)),
            rng.uniform(0.2, 0.8),
            rng.uniform(0.05, 1),
        )
    return "".join(np.where(rng.uniform(size=n) < torus_share, "t", "c")), float(zeta)


UAVS_OF_KIND = {  # inclusive range of the UAVs a flight of each kind has
    "release": (1, 12),
    "dense": (24, 37),
    "handover": (1, 8),
    "self_crossing": (1, 24),
    "torus_chain": (1, 24),
}


def draw_flight(
    seed: int, index: int, checker: CBFShield | None = None, controllers: Sequence[str] = CONTROLLERS
) -> SoakFlight:
    """Flight ``index`` of the soak of ``seed``: a function of (seed, index) alone (see the module
    docstring for what is drawn).  ``checker``: the shield whose safe set admits hand-over states (a fresh
    :class:`CBFShield` when None)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
    kind = KINDS[int(rng.choice(len(KINDS), p=KIND_SHARES))]
    controller = controllers[int(rng.integers(len(controllers)))]
    controller_seed = int(rng.integers(2**63))
    pattern, zeta = _draw_pattern(rng, kind)
    uavs = int(rng.integers(UAVS_OF_KIND[kind][0], UAVS_OF_KIND[kind][1] + 1))
    static, mobile = (int(n) for n in rng.integers(0, MAX_NCFOS + 1, size=2))
    v_max = DEFAULT_SCENARIO.v_max
    speeds = (v_max, 2.0 * v_max) if rng.uniform() < FAST_NCFO_SHARE else (0.5, v_max)
    env = CorridorEnv(
        num_envs=1,
        num_uavs=uavs,
        patterns=(pattern,),
        zeta=zeta,
        scenario=DEFAULT_SCENARIO.with_(ncfo_speed_range=speeds),
        static_ncfos=static,
        mobile_ncfos=mobile,
    )
    for _ in range(SELF_CROSSING_TRIES if kind == "self_crossing" else 1):
        env.reset(episode_seeds=[int(rng.integers(2**63))])
        document = route_to_dict(env.routes[0])
        route = route_from_dict(document)  # the route as every flight and replay loads it
        crossing = crosses_itself(route)
        if crossing:
            break
    uav_pos, uav_vel = env.pos[0, :uavs], env.vel[0, :uavs]
    if kind == "handover":
        uav_pos, uav_vel = _handover_states(
            rng, route, uavs, env.ncfo_pos[0, :static], checker or CBFShield()
        )
    return SoakFlight(
        seed=int(seed),
        index=int(index),
        kind=kind,
        controller=controller,
        controller_seed=controller_seed,
        pattern=pattern,
        zeta=zeta,
        ncfo_speed_range=list(speeds),
        self_crossing=bool(crossing),
        route=document,
        uav_pos=np.asarray(uav_pos).tolist(),
        uav_vel=np.asarray(uav_vel).tolist(),
        static_ncfos=static,
        mobile_ncfos=mobile,
        ncfo_pos=env.ncfo_pos[0].tolist(),
        ncfo_vel=env.ncfo_vel[0].tolist(),
        ncfo_speed=env.ncfo_speed[0].tolist(),
        ncfo_waypoints=env.ncfo_waypoints[0].tolist(),
        ncfo_target=env.ncfo_target[0].tolist(),
    )


def _handover_states(rng, route: Route, uavs: int, static_pos: np.ndarray, checker: CBFShield):
    """Up to ``uavs`` states at v_max along the centre line of the route's first corridor, shortly before
    its end plane on random lanes, each in ``checker``'s safe set (route, static objects at
    ``static_pos`` (k, 3) and the UAVs placed before it, all within the sensing radius); at least one
    (on the centre line, slowed down until safe, if no lane draw passes)."""
    s, first = DEFAULT_SCENARIO, route[0]
    ra = RouteArrays.stack([route])
    pos: list[np.ndarray] = []
    vel: list[np.ndarray] = []

    def safe(p, v) -> bool:
        objects = np.concatenate([static_pos.reshape(-1, 3), np.array(pos).reshape(-1, 3)])
        coop = np.arange(len(objects)) >= len(static_pos)
        velocities = np.concatenate([np.zeros((len(static_pos), 3)), np.array(vel).reshape(-1, 3)])
        near = norm3(objects - p) <= s.sensing_radius
        none_mobile = np.zeros(int(near.sum()), bool)
        return checker.state_is_safe(p, v, ra, 0, 0, objects[near], velocities[near], coop[near], none_mobile)

    for _ in range(uavs * HANDOVER_TRIES):
        if len(pos) == uavs:
            break
        before = rng.uniform(0.01, HANDOVER_MAX_BEFORE_END)
        point, tangent = first.point_at(max(first.centerline_length - before, 0.0))
        u = cross3(tangent, np.eye(3)[int(np.argmin(np.abs(tangent)))])
        u /= norm3(u)
        w = cross3(tangent, u)
        angle, lane = rng.uniform(0.0, 2.0 * math.pi), HANDOVER_MAX_LANE * math.sqrt(rng.uniform())
        p = point + lane * (math.cos(angle) * u + math.sin(angle) * w)
        v = s.v_max * tangent
        if safe(p, v):
            pos.append(p)
            vel.append(v)
    if not pos:
        point, tangent = first.point_at(0.5 * first.centerline_length)
        speed = s.v_max
        while speed > 0.0 and not safe(point, speed * tangent):
            speed = max(speed - 0.1, 0.0)
        pos, vel = [point], [speed * tangent]
    return np.array(pos), np.array(vel)


def crosses_itself(route: Route, spacing: float = CROSSING_SPACING) -> bool:
    """Whether the tubes of two non-adjacent corridors (indices two or more apart) of ``route`` overlap,
    shown by a witness point inside both: the centre lines are sampled every ``spacing`` m (or closer),
    and for each pair of samples closer than the sum of the two tube radii the point between them that
    is within each tube's radius of its own sample is tested against both corridors (Eq. 4 / Eq. 6).  No
    false positives; an overlap thinner than the sampling can be missed."""
    points, owner = [], []
    for k, c in enumerate(route.corridors):
        n = max(2, math.ceil(c.centerline_length / spacing) + 1)
        p, _ = c.point_at(np.linspace(0.0, c.centerline_length, n))
        points.append(p)
        owner.append(np.full(n, k))
    p, k = np.concatenate(points), np.concatenate(owner)
    radius = np.array([c.tube_radius for c in route.corridors])[k]
    d = norm3(p[:, None, :] - p[None, :, :])
    a, b = np.nonzero((k[:, None] + 2 <= k[None, :]) & (d < radius[:, None] + radius[None, :]))
    if a.size == 0:
        return False
    share = (radius[a] / (radius[a] + radius[b]))[:, None]
    witness = p[a] + (p[b] - p[a]) * share
    for ka, kb in set(zip(k[a].tolist(), k[b].tolist())):
        rows = (k[a] == ka) & (k[b] == kb)
        if (route[ka].contains(witness[rows]) & route[kb].contains(witness[rows])).any():
            return True
    return False


# --------------------------------------------------------------------------- flying one flight
@dataclass
class FlightResult:
    """What happened in one flight: ``steps`` flown, ``agent_steps`` (UAV-steps), final ``statuses``
    (counts by STATUS_NAMES), the NCFO ``hits`` (evaluator's classes), the shield's decisions by status
    (agent-steps); ``covered_from``: the first step from which every UAV was in the safe set (None:
    never), ``covered_agent_steps`` the UAV-steps flown from then on, ``safe_set_exits`` the UAV-steps
    found outside the set after it (the shield's status; no violation by itself);
    ``outside_safe_set``: UAVs with an incident before ``covered_from``, by kind (not violations, see
    :func:`fly`); and the first ``violation`` (None when there was none): {"step": the step (0-based) in
    which it happened, "kinds": {violation kind: [UAV indices]}, "message": for an exception}."""

    steps: int = 0
    agent_steps: int = 0
    statuses: dict = field(default_factory=dict)
    hits: NcfoHits = field(default_factory=NcfoHits)
    shield_status_steps: dict = field(default_factory=dict)
    covered_from: int | None = None
    covered_agent_steps: int = 0
    safe_set_exits: int = 0
    outside_safe_set: dict = field(default_factory=dict)
    violation: dict | None = None


def _environment(flight: SoakFlight) -> CorridorEnv:
    """A simulator holding exactly ``flight``'s initial state."""
    route = route_from_dict(flight.route)
    env = CorridorEnv(
        num_envs=1,
        num_uavs=flight.uavs,
        patterns=(route.pattern,),
        static_ncfos=flight.static_ncfos,
        mobile_ncfos=flight.mobile_ncfos,
    )
    env.reset(episode_seeds=[flight.controller_seed])  # the random controller's streams come from it
    j = flight.static_ncfos + flight.mobile_ncfos
    env.load_episode(
        0,
        route,
        flight.uav_pos,
        flight.uav_vel,
        np.reshape(flight.ncfo_pos, (j, 3)),
        np.reshape(flight.ncfo_vel, (j, 3)),
    )
    # load_episode flies NCFOs on straight lines; restore the drawn waypoints and speeds
    env.ncfo_waypoints[0] = np.reshape(flight.ncfo_waypoints, env.ncfo_waypoints.shape[1:])
    env.ncfo_target[0] = flight.ncfo_target
    env.ncfo_speed[0] = flight.ncfo_speed
    return env


class _Controllers:
    """One controller factory per name (runtime.controllers), so the shipped actor is loaded once."""

    def __init__(self):
        self._factories: dict[str, Callable] = {}

    def make(self, name: str, seed: int) -> Callable[[CorridorEnv], np.ndarray]:
        if name not in self._factories:
            self._factories[name] = controller_factory(name)
        return self._factories[name](seed=seed % 2**32)


def fly(
    flight: SoakFlight, shield: CBFShield | None, controllers: _Controllers | None = None
) -> FlightResult:
    """Fly ``flight`` from its initial state to the end of its episode (every UAV arrived, hit, breached
    or at T_max) or to the end of the step of its first violation; every command through
    ``shield.filter_batch`` (None: unshielded).

    The guarantee holds for UAVs that are all in the safe set (shields/core/SAFE_SET.md: each UAV's check
    relies on its neighbours flying checked paths or their backups; outside the set, e.g. a UAV released
    against the wall, the shield's escape is no guarantee, and the escape can push a neighbour out of the
    set).  A UAV is in the set at a step whose shield status says so (IN_SAFE_SET_STATUSES: the state is
    in the set, or the command flown keeps the checked path, so the next state is).  The flight is
    *covered* from the first step at which every flying UAV is in the set; the invariance keeps it so.
    From then on any breach, body breach, UAV-UAV or static-object collision is a violation; before it
    the same incidents are counted in ``outside_safe_set``.  Unshielded, the flight is covered from the
    start.  A command that is not finite or outside the a_max ball, and an exception, are violations
    whatever the state."""
    env = _environment(flight)
    controller = (controllers or _Controllers()).make(flight.controller, flight.controller_seed)
    s = env.scenario
    result, hits = FlightResult(), NcfoHits()
    status_steps = np.zeros(len(STATUSES), np.int64)
    first_sensed = np.full(env.flying.shape + (env.n_ncfos,), np.iinfo(np.int64).max)
    covered = shield is None
    outside: dict[str, set] = {}  # incidents before the flight is covered: kind -> UAVs
    while env.flying.any() and result.violation is None:
        step, flying = int(env.t[0]), env.flying
        try:
            accel = np.asarray(controller(env), dtype=float)
            if shield is not None:
                shielded = shield.filter_batch(env.traffic(), accel)
                accel = shielded.accel
                status_steps += np.bincount(shielded.status[shielded.status >= 0], minlength=len(STATUSES))
                in_set = np.isin(shielded.status[0], _IN_SAFE_SET_CODES) | ~flying[0]
                result.safe_set_exits += int(covered) * int((~in_set).sum())
                covered = covered or bool(in_set.all())
            if covered and result.covered_from is None:
                result.covered_from = step
            kinds = _command_violations(accel, flying, s.a_max)
            if kinds:
                result.violation = dict(step=step, kinds=kinds)
                break
            sensed = norm3(env.pos[:, :, None] - env.ncfo_pos[:, None]) <= s.sensing_radius
            first_sensed = np.where(sensed, np.minimum(first_sensed, env.t[:, None, None]), first_sensed)
            before = (env.pos.copy(), env.vel.copy())
            ncfo_before = (env.ncfo_pos.copy(), env.ncfo_step_displacement(), env.ncfo_vel.copy())
            outcome = env.step(accel)
        except Exception as exc:  # a crash is a finding too: recorded, and re-flown by the replay
            result.violation = dict(
                step=step, kinds={"exception": []}, message=f"{type(exc).__name__}: {exc}"
            )
            break
        static_before = hits.static
        classify_ncfo_hits(env, *before, accel, *ncfo_before, outcome.event, first_sensed, hits)
        result.agent_steps += int(flying.sum())
        result.covered_agent_steps += int(covered) * int(flying.sum())
        incidents = _step_incidents(env, outcome, before, accel, ncfo_before, hits.static > static_before)
        if incidents and covered:
            result.violation = dict(step=step, kinds=incidents)
        if not covered:
            for kind, uavs in incidents.items():
                outside.setdefault(kind, set()).update(uavs)
    result.steps = int(env.t[0])
    used = env.status[0][env.status[0] != ABSENT]
    result.statuses = {STATUS_NAMES[int(c)]: int(n) for c, n in zip(*np.unique(used, return_counts=True))}
    result.hits = hits
    result.outside_safe_set = {kind: len(uavs) for kind, uavs in outside.items() if uavs}
    result.shield_status_steps = {name: int(n) for name, n in zip(STATUSES, status_steps) if n}
    return result


def _command_violations(accel: np.ndarray, flying: np.ndarray, a_max: float) -> dict:
    """{kind: [UAVs]} of flying UAVs whose command (global, m/s^2) is not finite or leaves the a_max ball."""
    rows = accel[0]
    finite = np.isfinite(rows).all(axis=-1)
    kinds = {}
    not_finite = np.flatnonzero(flying[0] & ~finite)
    outside = np.flatnonzero(
        flying[0] & finite & (norm3(np.where(finite[:, None], rows, 0.0)) > a_max * (1 + BALL_TOL))
    )
    if not_finite.size:
        kinds["command_not_finite"] = not_finite.tolist()
    if outside.size:
        kinds["command_out_of_ball"] = outside.tolist()
    return kinds


def _step_incidents(env: CorridorEnv, outcome, before, accel, ncfo_before, static_hit: bool) -> dict:
    """{kind: [UAVs]} of this step's breaches, body breaches, UAV-UAV collisions and static-object hits
    (the UAVs hit by an NCFO that the evaluator's attribution rule names static)."""
    event = outcome.event[0]
    kinds = {
        "breach": np.flatnonzero(event == BREACHED).tolist(),
        "body_breach": np.flatnonzero(outcome.body_breached[0]).tolist(),
        "collision_uav": np.flatnonzero(event == COLLIDED_UAV).tolist(),
    }
    if static_hit:
        ncfo_pos, ncfo_step, ncfo_vel = ncfo_before
        kinds["collision_static"] = [
            int(m)
            for m in np.flatnonzero(event == COLLIDED_NCFO)
            if norm3(
                ncfo_vel[0, np.argmin(ncfo_in_step_distances(env, *before, accel, ncfo_pos, ncfo_step, 0, m))]
            )
            == 0.0
        ]
    return {kind: uavs for kind, uavs in kinds.items() if uavs}


# --------------------------------------------------------------------------- replays
def write_replay(directory: str | Path, flight: SoakFlight, violation: dict, shielded: bool) -> Path:
    """Write the replay file of a flight that violated (atomically): everything :func:`replay` needs to
    re-fly it exactly, and the violation it showed.  Returns its path,
    ``DIRECTORY/soak-seed{seed}-flight{index}.json``."""
    path = Path(directory) / f"soak-seed{flight.seed}-flight{flight.index}.json"
    write_json_atomic(
        path,
        {
            "format": REPLAY_FORMAT,
            "version": REPLAY_VERSION,
            "shield": "CBFShield()" if shielded else None,
            "violation": violation,
            "flight": flight.to_dict(),
        },
    )
    return path


def load_replay(path: str | Path) -> tuple[SoakFlight, dict, bool]:
    """(flight, the violation recorded, whether it was flown shielded) of a replay file; a file that is
    not one raises ValueError naming it."""
    data = json.loads(Path(path).read_text())
    if (
        not isinstance(data, dict)
        or data.get("format") != REPLAY_FORMAT
        or data.get("version") != REPLAY_VERSION
    ):
        raise ValueError(f"{path}: not a {REPLAY_FORMAT} version {REPLAY_VERSION} file")
    return SoakFlight.from_dict(data["flight"]), data["violation"], data["shield"] is not None


def replay(path: str | Path, shield: Any = "recorded") -> FlightResult:
    """Re-fly a replay file's flight: under the shield it was found with (``"recorded"``: a fresh
    CBFShield() if it was shielded, else none), or under ``shield`` (a CBFShield or None)."""
    flight, _, shielded = load_replay(path)
    if isinstance(shield, str):
        shield = CBFShield() if shielded else None
    return fly(flight, shield)


# --------------------------------------------------------------------------- the soak
def violation_rate_upper_bound(violations: int, flights: int, confidence: float = 0.95) -> float:
    """The exact one-sided Clopper-Pearson upper bound on a per-flight rate from ``violations`` events in
    ``flights`` independent flights: the p at which P(X <= violations) = 1 - confidence for X ~ B(flights,
    p); with no event, 1 - (1 - confidence)^(1/flights) (the "rule of three", 3 / flights, approximates it
    at 95 %).  1.0 for no flights."""
    if flights <= 0:
        return 1.0
    alpha = 1.0 - confidence
    if violations <= 0:
        return 1.0 - alpha ** (1.0 / flights)
    if violations >= flights:
        return 1.0

    def cdf(p: float) -> float:
        log_terms = [
            math.lgamma(flights + 1)
            - math.lgamma(i + 1)
            - math.lgamma(flights - i + 1)
            + i * math.log(p)
            + (flights - i) * math.log1p(-p)
            for i in range(violations + 1)
        ]
        return math.fsum(math.exp(t) for t in log_terms)

    low, high = violations / flights, 1.0
    for _ in range(200):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if cdf(mid) > alpha else (low, mid)
    return high


@dataclass
class SoakReport:
    """Counts of a soak so far.  ``uav_flights``: UAVs over all flights; ``agent_steps``: UAV-steps flown
    (x dt = UAV flight time); ``covered_flights``: flights the guarantee covered from some step on (every
    UAV in the safe set, :func:`fly`; a violating flight counts), ``covered_agent_steps`` the UAV-steps
    flown covered, ``safe_set_exits`` UAV-steps found outside the set in covered flights;
    ``outside_safe_set``: incidents before a flight was covered (UAVs by kind) and
    ``outside_safe_set_flights`` the flights they happened in; ``statuses``: final UAV statuses;
    ``ncfo_hits``: the evaluator's classes; ``violation``: the first one (with its flight index and replay
    file), or None."""

    seed: int
    minutes: float
    shielded: bool
    flights: int = 0
    uav_flights: int = 0
    agent_steps: int = 0
    wall_s: float = 0.0
    by_kind: dict = field(default_factory=dict)
    by_controller: dict = field(default_factory=dict)
    self_crossing_flights: int = 0
    fast_ncfo_flights: int = 0
    handover_uavs: int = 0
    covered_flights: int = 0
    covered_agent_steps: int = 0
    safe_set_exits: int = 0
    outside_safe_set: dict = field(default_factory=dict)
    outside_safe_set_flights: list = field(default_factory=list)
    statuses: dict = field(default_factory=dict)
    shield_status_steps: dict = field(default_factory=dict)
    ncfo_hits: NcfoHits = field(default_factory=NcfoHits)
    violation: dict | None = None
    finished: bool = False

    @property
    def violations(self) -> int:
        return int(self.violation is not None)

    @property
    def uav_hours(self) -> float:
        """UAV flight time flown, hours."""
        return self.agent_steps * DEFAULT_SCENARIO.dt / 3600.0

    def add(self, flight: SoakFlight, result: FlightResult) -> None:
        self.flights += 1
        self.uav_flights += flight.uavs
        self.agent_steps += result.agent_steps
        self.by_kind[flight.kind] = self.by_kind.get(flight.kind, 0) + 1
        self.by_controller[flight.controller] = self.by_controller.get(flight.controller, 0) + 1
        self.self_crossing_flights += flight.self_crossing
        self.fast_ncfo_flights += flight.fast_ncfos
        self.handover_uavs += flight.uavs if flight.kind == "handover" else 0
        self.covered_flights += result.covered_from is not None or result.violation is not None
        self.covered_agent_steps += result.covered_agent_steps
        self.safe_set_exits += result.safe_set_exits
        if result.outside_safe_set:
            self.outside_safe_set_flights.append(flight.index)
        for target, counts in (
            (self.statuses, result.statuses),
            (self.shield_status_steps, result.shield_status_steps),
            (self.outside_safe_set, result.outside_safe_set),
        ):
            for name, n in counts.items():
                target[name] = target.get(name, 0) + n
        self.ncfo_hits.add(result.hits)

    def bound(self) -> dict:
        """The 95 % upper bound on the per-flight violation rate over the N covered flights (exact
        Clopper-Pearson), and the rule of three beside it."""
        n = self.covered_flights
        return {
            "confidence": 0.95,
            "flights": n,
            "per_flight": violation_rate_upper_bound(self.violations, n),
            "method": "exact one-sided Clopper-Pearson (with 0 events: 1 - 0.05^(1/N)), N = covered flights",
            "rule_of_three": 3.0 / n if n and not self.violations else None,
        }

    def summary(self) -> str:
        """The soak's figures as a few lines of text (what ``corridor-safe soak`` prints)."""
        hits, bound = self.ncfo_hits, self.bound()
        shield = "CBFShield() (braking-path safe set)" if self.shielded else "no shield"
        lines = [
            f"soak, seed {self.seed}, {shield}: {self.flights:,} flights, {self.uav_flights:,} UAV-flights, "
            f"{self.uav_hours:,.2f} UAV-hours flown in {self.wall_s / 60:.1f} min",
            "flights by kind: "
            + ", ".join(f"{k} {n:,}" for k, n in sorted(self.by_kind.items()))
            + "; by controller: "
            + ", ".join(f"{k} {n:,}" for k, n in sorted(self.by_controller.items())),
            f"self-crossing routes {self.self_crossing_flights:,}, flights with NCFOs faster than v_max "
            f"{self.fast_ncfo_flights:,}, UAVs handed over at v_max {self.handover_uavs:,}",
            f"mobile-NCFO collisions (no guarantee; not violations): avoidable {hits.mobile_avoidable:,}, "
            f"unavoidable {hits.mobile_unavoidable:,}, fast {hits.mobile_fast:,}",
            f"covered (every UAV in the safe set) {self.covered_flights:,} flights, "
            f"{self.covered_agent_steps * DEFAULT_SCENARIO.dt / 3600.0:,.2f} UAV-hours; UAV-steps found "
            f"outside the set after that {self.safe_set_exits:,}",
            "incidents before every UAV was in the safe set (no guarantee; not violations): "
            + (", ".join(f"{k} {n:,}" for k, n in sorted(self.outside_safe_set.items())) or "none")
            + (
                f" in flights {_listed(self.outside_safe_set_flights)}"
                if self.outside_safe_set_flights
                else ""
            ),
            f"violations: {self.violations}",
        ]
        if self.violation is not None:
            v = self.violation
            what = "; ".join(
                f"{kind} (UAVs {', '.join(map(str, uavs))})" for kind, uavs in v["kinds"].items()
            )
            lines.append(
                f"violation in flight {v['flight']} ({v['kind']}, {v['controller']}) at step {v['step']}: "
                f"{what}{' ' + v['message'] if 'message' in v else ''}; replay file: {v['replay']}"
            )
        rule = f"; rule of three 3/N = {bound['rule_of_three']:.2e}" if bound["rule_of_three"] else ""
        lines.append(
            f"95 % upper bound on the per-flight violation rate: {bound['per_flight']:.2e} "
            f"(exact one-sided Clopper-Pearson, 1 - 0.05^(1/N) with 0 events, over the "
            f"N = {bound['flights']:,} covered flights{rule})"
        )
        return "\n".join(lines)

    def as_record(self) -> dict:
        record = asdict(self)
        record.pop("ncfo_hits")
        record.update(
            violations=self.violations,
            uav_hours=self.uav_hours,
            wall_hours=self.wall_s / 3600.0,
            ncfo_hits=self.ncfo_hits.as_record(),
            bound=self.bound(),
        )
        return record


def _listed(indices: list, most: int = 10) -> str:
    """Up to ``most`` flight indices, then how many more."""
    shown = ", ".join(map(str, indices[:most]))
    return shown + (f" and {len(indices) - most} more" if len(indices) > most else "")


def soak(
    minutes: float,
    seed: int = 0,
    replay_dir: str | Path = ".",
    shield: Any = "default",
    controllers: Sequence[str] = CONTROLLERS,
    progress: Callable[[SoakReport], None] | None = None,
    max_flights: int | None = None,
) -> SoakReport:
    """Fly flights 0, 1, 2, ... of ``seed`` (:func:`draw_flight`) until ``minutes`` of wall-clock time have
    passed (a flight started is finished), ``max_flights`` were flown, or a flight violates; then write
    its replay file into ``replay_dir`` (:func:`write_replay`) and stop.  ``shield``: "default" (a
    CBFShield() with the braking-path safe set), a CBFShield, or None (unshielded: finds violations, for
    testing the replay mechanism).  ``progress`` is called with the report after every flight."""
    if not (isinstance(minutes, (int, float)) and math.isfinite(minutes) and minutes > 0):
        raise ValueError(f"minutes must be a number > 0, got {minutes!r}")
    if not (isinstance(seed, int) and seed >= 0):
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    checker = CBFShield()
    if isinstance(shield, str):
        if shield != "default":
            raise ValueError(f"shield must be 'default', a CBFShield or None, got {shield!r}")
        shield = checker
    made = _Controllers()
    report = SoakReport(seed=seed, minutes=float(minutes), shielded=shield is not None)
    t0 = time.perf_counter()
    deadline = t0 + 60.0 * minutes
    index = 0
    while time.perf_counter() < deadline and (max_flights is None or index < max_flights):
        flight = draw_flight(seed, index, checker, controllers)
        result = fly(flight, shield, made)
        report.add(flight, result)
        report.wall_s = time.perf_counter() - t0
        if result.violation is not None:
            path = write_replay(replay_dir, flight, result.violation, shield is not None)
            report.violation = dict(
                result.violation,
                flight=index,
                kind=flight.kind,
                controller=flight.controller,
                replay=str(path),
            )
            break
        if progress is not None:
            progress(report)
        index += 1
    report.wall_s = time.perf_counter() - t0
    report.finished = True
    return report
