"""Batched multi-UAV corridor simulator: E environments x M UAV slots in one set of numpy arrays.

``step`` has no Python loop over UAVs or environments; only episode generation (``reset`` and autoreset)
loops over the environments it regenerates.

Frames: every array here is in the global frame; the observation encoder moves things into each UAV's
current-corridor frame.  Units: m, s, m/s, m/s^2.

Per step, for every flying UAV:

1. the commanded acceleration (global) is limited to the a_max ball, the velocity integrated and clipped to
   v_max keeping its direction, the position advanced with the average velocity (paper section III-A);
2. incidents are found *inside* the step (``incident_check="in_step"``, default): the trajectory is
   sampled at S+1 instants, closest approaches between bodies are taken exactly on each chord, and the
   corridor membership of every sample is tested; ``"endpoint"`` is the paper's step-end rule;
3. the earliest event decides: collision (UAV, then NCFO) before a breach or an arrival in the same
   sub-interval; a UAV that arrives, collides or breaches is removed from the episode;
4. corridor hand-over happens when the end position has passed the current corridor's end plane.

Rewards (paper section IV): -0.2 per step flown, +40 per corridor end passed (the last one pays +160
instead), -140 breach, -80 collision, -10 once per step if a UAV sensed (at the step start) another UAV
that collided during the step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .geometry import (
    CORRIDOR_PARAMS,
    PATTERNS_EVALUATION,
    Route,
    RouteArrays,
    route_membership,
)
from .kinematics import (
    clip_norm,
    cross3,
    dot3,
    first_true,
    integrate,
    motion_rows,
    norm3,
    sample_motion,
    segment_min_distance,
    time_powers,
)
from .observation import CORRIDOR_TOKENS, EncodedObservation, encode, nearest_first, route_corridor_tokens
from .scenario import DEFAULT_SCENARIO, Scenario
from .traffic import TrafficState

__all__ = [
    "FLYING",
    "ARRIVED",
    "COLLIDED_UAV",
    "COLLIDED_NCFO",
    "BREACHED",
    "TIMED_OUT",
    "ABSENT",
    "STATUS_NAMES",
    "CorridorEnv",
    "StepResult",
    "EpisodeOutcome",
    "release_spots",
]

FLYING, ARRIVED, COLLIDED_UAV, COLLIDED_NCFO, BREACHED, TIMED_OUT = 0, 1, 2, 3, 4, 5
ABSENT = -1  # slot not used in this episode
STATUS_NAMES = {
    FLYING: "flying",
    ARRIVED: "arrived",
    COLLIDED_UAV: "collided_uav",
    COLLIDED_NCFO: "collided_ncfo",
    BREACHED: "breached",
    TIMED_OUT: "timed_out",
}

NCFO_WAYPOINTS = 64  # waypoints drawn per mobile NCFO at reset, cycled
RELEASE_INSET = 1e-3  # m: release spots sit this far past the first start plane, strictly inside
INCIDENT_CHECKS = ("in_step", "endpoint")
# m: the release grid's outer ring puts a body exactly against the wall (centre 1.8 m from the axis, body
# 0.2 m); a body reaching less than this through the wall is the rounding of that placement, not a breach
BODY_CONTACT_TOL = 1e-6


def release_spots(scenario: Scenario = DEFAULT_SCENARIO) -> np.ndarray:
    """The hexagonal release grid: (37, 2) coordinates (m) on the start plane, pitch 0.6 m, radius <= 2 m."""
    pitch, limit = scenario.release_spacing, scenario.release_radius
    n = int(np.ceil(limit / pitch)) + 1
    q, r = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij")
    xy = np.stack([pitch * (q + 0.5 * r), pitch * (np.sqrt(3.0) / 2.0) * r], axis=-1).reshape(-1, 2)
    xy = xy[np.linalg.norm(xy, axis=1) <= limit + 1e-9]
    return xy[np.lexsort((xy[:, 1], xy[:, 0]))]


@dataclass
class EpisodeOutcome:
    """What happened to the UAVs of one finished episode."""

    pattern: str
    status: np.ndarray  # (n,) final status per participating UAV
    travel_time: np.ndarray  # (n,) s flown until the UAV left the episode (or T_max)
    path_length: np.ndarray  # (n,) m flown
    steps: int

    @property
    def n_uavs(self) -> int:
        return int(self.status.size)


@dataclass
class StepResult:
    observation: EncodedObservation  # (E, M, ...) for the UAVs flying next (after any autoreset)
    reward: np.ndarray  # (E, M)
    terminated: np.ndarray  # (E, M) arrived, collided or breached this step
    truncated: np.ndarray  # (E, M) still flying at T_max
    event: np.ndarray  # (E, M) status set this step (FLYING where none)
    episode_done: np.ndarray  # (E,) the episode ended in this step
    outcomes: list[EpisodeOutcome] = field(
        default_factory=list
    )  # ended this step, in np.flatnonzero(episode_done) order
    corridor_ends: np.ndarray | None = None  # (E, M) corridor end planes passed this step
    # (E, M) the body (radius body_radius) reached through the wall at a sample of this step before any
    # event - counted, not an event: a breach is the centre's, as the paper counts it
    body_breached: np.ndarray | None = None


class CorridorEnv:
    """E environments x M UAVs; the batched core the trainer, the evaluator and the facade share.

    Parameters: ``num_uavs`` is a count or an inclusive (low, high) range drawn per episode (unused slots
    are ``ABSENT``); ``patterns`` are route type strings drawn uniformly per episode; ``zeta`` is the
    curriculum complexity; ``object_capacity`` caps the sensed objects passed to the policy (nearest kept;
    None = as many as sensed).  With ``autoreset`` an environment whose episode ended is regenerated at the
    end of ``step`` and the finished episode is reported in ``StepResult.outcomes``.
    """

    def __init__(
        self,
        num_envs: int = 1,
        num_uavs: int | tuple[int, int] = 12,
        patterns: Sequence[str] = (PATTERNS_EVALUATION[0],),
        zeta: float = 1.0,
        scenario: Scenario = DEFAULT_SCENARIO,
        static_ncfos: int | None = None,
        mobile_ncfos: int | None = None,
        incident_check: str = "in_step",
        substeps: int = 8,
        object_capacity: int | None = None,
        autoreset: bool = False,
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        lo, hi = (num_uavs, num_uavs) if np.isscalar(num_uavs) else tuple(num_uavs)
        n_spots = len(release_spots(scenario))
        if not (1 <= lo <= hi <= n_spots):
            raise ValueError(f"num_uavs must lie in [1, {n_spots}] (release spots), got {num_uavs}")
        if incident_check not in INCIDENT_CHECKS:
            raise ValueError(f"incident_check must be one of {INCIDENT_CHECKS}, got {incident_check!r}")
        if isinstance(patterns, str):
            patterns = (patterns,)
        for p in patterns:
            if not p or set(p) - {"c", "t"}:
                raise ValueError(f"route pattern must be a string of 'c' and 't', got {p!r}")
        self.scenario = scenario
        self.num_envs, self.num_uavs = num_envs, hi
        self.uav_range = (lo, hi)
        self.patterns = tuple(patterns)
        self.zeta = float(zeta)
        self.n_static = scenario.static_ncfos if static_ncfos is None else int(static_ncfos)
        self.n_mobile = scenario.mobile_ncfos if mobile_ncfos is None else int(mobile_ncfos)
        self.incident_check = incident_check
        self.substeps = 1 if incident_check == "endpoint" else int(substeps)
        self.taus = np.linspace(0.0, 1.0, self.substeps + 1)
        self.object_capacity = object_capacity
        self.autoreset = autoreset
        self._spots = release_spots(scenario)

        e, m, j = num_envs, hi, self.n_static + self.n_mobile
        self.n_ncfos = j
        self.route_arrays = RouteArrays.empty(e, max(len(p) for p in self.patterns))
        # Encoded corridor tokens (see observation.encode_corridors) seen from each corridor of each route.
        k = self.route_arrays.kind.shape[1]
        self._corridor_tokens = np.zeros((e, k, CORRIDOR_TOKENS, CORRIDOR_PARAMS), np.float32)
        self._corridor_token_valid = np.zeros((e, k, CORRIDOR_TOKENS), bool)
        self.routes: list[Route | None] = [None] * e
        self.route_patterns: list[str] = [""] * e
        self.pos = np.zeros((e, m, 3))
        self.vel = np.zeros((e, m, 3))
        self.corridor = np.zeros((e, m), np.int64)
        self.status = np.full((e, m), ABSENT, np.int8)
        self.travel_steps = np.zeros((e, m), np.int64)
        self.path_length = np.zeros((e, m))
        self.t = np.zeros(e, np.int64)
        self.ncfo_pos = np.zeros((e, j, 3))
        self.ncfo_vel = np.zeros((e, j, 3))
        self.ncfo_speed = np.zeros((e, j))
        self.ncfo_waypoints = np.zeros((e, j, NCFO_WAYPOINTS, 3))
        self.ncfo_target = np.zeros((e, j), np.int64)
        self.ncfo_mobile = np.zeros(j, bool)
        self.ncfo_mobile[self.n_static :] = True
        self._seed_root: list[np.random.SeedSequence | None] = [None] * e
        self._episode_count = np.zeros(e, np.int64)
        # (UAV, body) pairs checked for collisions: UAV pairs i < j and every UAV with every NCFO.
        self._pairs = np.arange(m)[:, None] < np.arange(m + j)
        self._self_body = np.eye(m, m + j, dtype=bool)  # (UAV, body) pairs that are the UAV itself

    # ------------------------------------------------------------------ episodes
    @property
    def flying(self) -> np.ndarray:
        """(E, M) UAVs still in the episode."""
        return self.status == FLYING

    def reset(
        self, seed: int | None = None, episode_seeds: Sequence[int] | None = None
    ) -> EncodedObservation:
        """Start a new episode in every environment.

        ``seed`` fixes environment e's sequence of episodes (its k-th episode is drawn from
        SeedSequence(seed).spawn(E)[e] and k); ``episode_seeds`` gives each environment's episode its own
        seed instead, so an episode does not depend on how episodes are batched.
        """
        if episode_seeds is not None:
            if len(episode_seeds) != self.num_envs:
                raise ValueError(f"episode_seeds needs {self.num_envs} seeds, got {len(episode_seeds)}")
            roots = [np.random.SeedSequence(int(s)) for s in episode_seeds]
        else:
            roots = np.random.SeedSequence(seed).spawn(self.num_envs)
        self._seed_root = roots
        self._episode_count[:] = 0
        for e in range(self.num_envs):
            self._new_episode(e)
        return self.observe()

    def episode_seed_sequence(self, e: int) -> np.random.SeedSequence:
        """The SeedSequence environment ``e``'s current episode was drawn from (see :meth:`reset`).  A
        controller that needs randomness derives its own streams from it, so its draws depend on the episode
        alone, not on the episodes batched beside it or flown before it."""
        root = self._seed_root[e]
        if root is None:
            raise RuntimeError("no episode yet: call reset() first")
        k = int(self._episode_count[e]) - 1
        return np.random.SeedSequence(root.entropy, spawn_key=root.spawn_key + (k,))

    def _episode_rng(self, e: int) -> np.random.Generator:
        # Episode k of a root gets spawn key root.spawn_key + (k,): (env, k) under ``seed``, (k,) under
        # ``episode_seeds``, so the two modes never share a stream.
        root = self._seed_root[e]
        k = int(self._episode_count[e])
        self._episode_count[e] += 1
        return np.random.default_rng(np.random.SeedSequence(root.entropy, spawn_key=root.spawn_key + (k,)))

    def _new_episode(self, e: int) -> None:
        rng = self._episode_rng(e)
        s = self.scenario
        pattern = self.patterns[int(rng.integers(len(self.patterns)))]
        route = Route.generate(pattern, self.zeta, rng, s)
        self.routes[e], self.route_patterns[e] = route, pattern
        self._set_route(e, route)

        n = int(rng.integers(self.uav_range[0], self.uav_range[1] + 1))
        first = route[0]
        spots = self._spots[rng.choice(len(self._spots), size=n, replace=False)]
        self.status[e] = ABSENT
        self.status[e, :n] = FLYING
        self.pos[e] = first.start_center
        self.pos[e, :n] = (
            first.start_center + RELEASE_INSET * first.start_tangent + spots @ first.start_plane_basis()
        )
        self.vel[e] = 0.0
        self.corridor[e] = 0
        self.travel_steps[e] = 0
        self.path_length[e] = 0.0
        self.t[e] = 0

        self._place_ncfos(e, route, rng)

    def _set_route(self, e: int, route: Route) -> None:
        """Load ``route`` into row e of the route arrays and encode its corridor tokens as seen from each of
        its corridors."""
        self.route_arrays.set_route(e, route)
        self._corridor_tokens[e], self._corridor_token_valid[e] = route_corridor_tokens(self.route_arrays, e)

    def _place_ncfos(self, e: int, route: Route, rng: np.random.Generator) -> None:
        """Static NCFOs inside the corridors (clear of the release plane); mobile ones on random waypoints
        within ``ncfo_waypoint_spread`` of the centre line, starting clear of the release area."""
        s = self.scenario
        total = route.total_length
        static, mobile = np.flatnonzero(~self.ncfo_mobile), np.flatnonzero(self.ncfo_mobile)
        shape = (mobile.size, NCFO_WAYPOINTS)
        # Draws: static arc lengths, radii and phases, then mobile arc lengths and offsets; one centre-line
        # evaluation then serves all of them.
        along_static = rng.uniform(min(4.0, 0.5 * total), total, static.size)
        radius = s.tube_radius * 0.9 * np.sqrt(rng.uniform(size=static.size))
        phase = rng.uniform(0.0, 2.0 * np.pi, static.size)
        along_mobile = rng.uniform(0.0, total, shape)
        offset = _random_in_ball(rng, shape) * s.ncfo_waypoint_spread
        point, tangent = route.point_at(np.concatenate([along_static, along_mobile.reshape(-1)]))
        n = static.size
        self.ncfo_pos[e, static] = point[:n] + _perpendicular(tangent[:n], phase) * radius[:, None]
        self.ncfo_vel[e, static] = 0.0
        self.ncfo_speed[e, static] = 0.0
        if mobile.size:
            wps = point[n:].reshape(shape + (3,)) + offset
            clear = s.release_radius + 2.0
            while True:  # the first waypoint is the start: keep it clear of the release area
                bad = np.flatnonzero(norm3(wps[:, 0] - route[0].start_center) <= clear)
                if bad.size == 0:
                    break
                point, _ = route.point_at(rng.uniform(0.0, total, bad.size))
                wps[bad, 0] = point + _random_in_ball(rng, (bad.size,)) * s.ncfo_waypoint_spread
            self.ncfo_waypoints[e, mobile] = wps
            self.ncfo_pos[e, mobile] = wps[:, 0]
            self.ncfo_target[e, mobile] = 1
            self.ncfo_speed[e, mobile] = rng.uniform(*s.ncfo_speed_range, mobile.size)
            self._aim_ncfo(e, mobile)

    def load_episode(self, e: int, route: Route, uav_pos, uav_vel=None, ncfo_pos=None, ncfo_vel=None) -> None:
        """Set environment ``e`` to a hand-built situation (tests, named scenarios).

        uav_pos, uav_vel (n, 3) global, n <= num_uavs (other slots ABSENT); ncfo_pos, ncfo_vel (J, 3) for
        all J NCFOs of this env, each then flying at its constant velocity (zero: static).  Not seeded.
        """
        uav_pos = np.asarray(uav_pos, dtype=float).reshape(-1, 3)
        n = len(uav_pos)
        if n > self.num_uavs or len(route) > self.route_arrays.kind.shape[1]:
            raise ValueError(
                f"situation needs {n} UAVs and {len(route)} corridors; env has "
                f"{self.num_uavs} slots and room for {self.route_arrays.kind.shape[1]} corridors"
            )
        self.routes[e], self.route_patterns[e] = route, route.pattern
        self._set_route(e, route)
        self.status[e] = ABSENT
        self.status[e, :n] = FLYING
        self.pos[e] = route[0].start_center
        self.pos[e, :n] = uav_pos
        self.vel[e] = 0.0
        if uav_vel is not None:
            self.vel[e, :n] = np.asarray(uav_vel, dtype=float).reshape(n, 3)
        self.corridor[e] = 0
        self.travel_steps[e] = 0
        self.path_length[e] = 0.0
        self.t[e] = 0
        j = self.n_ncfos
        pos = np.zeros((j, 3)) if ncfo_pos is None else np.asarray(ncfo_pos, dtype=float).reshape(j, 3)
        vel = np.zeros((j, 3)) if ncfo_vel is None else np.asarray(ncfo_vel, dtype=float).reshape(j, 3)
        self.ncfo_pos[e], self.ncfo_vel[e] = pos, vel
        self.ncfo_speed[e] = norm3(vel)
        # A waypoint far along the velocity keeps the NCFO on its straight line for the whole episode.
        self.ncfo_waypoints[e] = (pos + vel * 1e6)[:, None, :]
        self.ncfo_target[e] = 0

    def _ncfo_targets(self) -> np.ndarray:
        """(E, J, 3) current target waypoint of every NCFO."""
        rows = (self.ncfo_target % NCFO_WAYPOINTS) + NCFO_WAYPOINTS * np.arange(
            self.ncfo_target.size
        ).reshape(self.ncfo_target.shape)
        return self.ncfo_waypoints.reshape(-1, 3).take(rows, axis=0)

    def _ncfo_step(self) -> tuple[np.ndarray, np.ndarray]:
        """Displacement (E, J, 3) (m, global) of each NCFO over the next step, and whether it reaches its
        waypoint in it: constant velocity toward the current waypoint, stopping on it."""
        ncfo_step = self.ncfo_vel * self.scenario.dt
        to_target = self._ncfo_targets() - self.ncfo_pos
        reach = self.ncfo_mobile & (norm3(to_target) <= norm3(ncfo_step))
        return np.where(reach[..., None], to_target, ncfo_step), reach

    def ncfo_step_displacement(self) -> np.ndarray:
        """Where each NCFO moves (E, J, 3) (m, global) during the next :meth:`step`."""
        return self._ncfo_step()[0]

    def _aim_ncfo(self, e, j) -> None:
        """Point NCFOs (e, j) (arrays or scalars) at their current target waypoint at their speed."""
        target = self.ncfo_waypoints[e, j, self.ncfo_target[e, j] % NCFO_WAYPOINTS]
        delta = target - self.ncfo_pos[e, j]
        dist = norm3(delta)[..., None]
        self.ncfo_vel[e, j] = delta / np.maximum(dist, 1e-9) * np.asarray(self.ncfo_speed[e, j])[..., None]

    # ------------------------------------------------------------------ observation
    def _frame_rows(self) -> np.ndarray:
        """(E, M) row of each UAV's current corridor in arrays flattened over (env, corridor)."""
        return self.corridor + self.route_arrays.kind.shape[1] * np.arange(self.num_envs)[:, None]

    def current_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """(origin (E, M, 3), rotation (E, M, 3, 3)) of each UAV's current corridor frame."""
        ra, rows = self.route_arrays, self._frame_rows()
        return ra.origin.reshape(-1, 3).take(rows, axis=0), ra.rotation.reshape(-1, 3, 3).take(rows, axis=0)

    def _bodies(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities (E, M+J, 3) of all bodies: [UAVs..., NCFOs...]."""
        return (
            np.concatenate([self.pos, self.ncfo_pos], axis=1),
            np.concatenate([self.vel, self.ncfo_vel], axis=1),
        )

    def _sense(self, offsets: np.ndarray, capacity: int | None):
        """:meth:`sensed` indices and masks, plus the squared distance (E, M, K) of each sensed body, from the
        offsets (E, M, 3, M+J) from each UAV to each body (see :func:`_offsets`)."""
        flying = self.flying
        body_valid = np.concatenate([flying, np.ones((self.num_envs, self.n_ncfos), bool)], axis=1)
        valid = body_valid[:, None, :] & flying[:, :, None] & ~self._self_body
        return nearest_first(_squared_norms(offsets), valid, self.scenario.sensing_radius, capacity)

    def sensed(self, capacity: int | None = None):
        """For each UAV: indices into [UAVs..., NCFOs...] of the bodies it senses, nearest first.

        Returns (index (E, M, K), valid (E, M, K), body_pos (E, M+J, 3), body_vel, body_is_uav (M+J,)).
        """
        body_pos, body_vel = self._bodies()
        index, ok, _ = self._sense(_offsets(self.pos, body_pos), capacity)
        is_uav = np.arange(self.num_uavs + self.n_ncfos) < self.num_uavs
        return index, ok, body_pos, body_vel, is_uav

    def traffic(self) -> TrafficState:
        """What a shield reads of this batch (:class:`TrafficState`): UAV states, routes and the sensed
        bodies (views of the simulator's arrays; do not write to them)."""
        index, valid, body_pos, body_vel, is_uav = self.sensed()
        return TrafficState(
            self.pos,
            self.vel,
            self.corridor,
            self.flying,
            self.route_arrays,
            body_pos,
            body_vel,
            is_uav,
            index,
            valid,
        )

    def observe(self) -> EncodedObservation:
        """Encoded observations (E, M, ...) of every slot; rows of non-flying UAVs are meaningless."""
        origin, rot = self.current_frames()
        body_pos, body_vel = self._bodies()
        offsets = _offsets(self.pos, body_pos)
        index, ok, d2 = self._sense(offsets, self.object_capacity)
        # Gather each sensed object's offset (per UAV and body) and [velocity, 1] (per body) from float32
        # tables with an extra all-zero row that padding slots point at (padding encodes as zeros).
        e, m, b = offsets.shape[0], offsets.shape[1], offsets.shape[3]
        offset_table = np.zeros((e * m * b + 1, 3), np.float32)
        offset_table[:-1].reshape(e, m, b, 3)[:] = offsets.transpose(0, 1, 3, 2)
        velocity_table = np.zeros((e * b + 1, 4), np.float32)
        velocity_table[:-1] = np.concatenate([body_vel, np.ones((e, b, 1))], axis=-1).reshape(-1, 4)
        rel_pos = offset_table.take(
            np.where(ok, index + b * np.arange(e * m).reshape(e, m, 1), e * m * b), axis=0
        )
        velocity_rows = velocity_table.take(
            np.where(ok, index + b * np.arange(e)[:, None, None], e * b), axis=0
        )
        frames = self._frame_rows()
        return encode(
            self.pos,
            self.vel,
            origin,
            rot,
            self._corridor_tokens.reshape((-1,) + self._corridor_tokens.shape[2:]).take(frames, axis=0),
            self._corridor_token_valid.reshape(-1, CORRIDOR_TOKENS).take(frames, axis=0),
            rel_pos,
            velocity_rows,
            np.sqrt(d2),
            ok,
        )

    def local_to_global(self, accel_local: np.ndarray) -> np.ndarray:
        """Rotate local-frame vectors (E, M, 3) of each UAV's current corridor into the global frame."""
        _, rot = self.current_frames()
        return np.einsum("emij,emj->emi", rot, accel_local)

    # ------------------------------------------------------------------ dynamics
    def _route_membership(self, motion: np.ndarray, flying: np.ndarray, wall_inset: float = 0.0):
        """Membership of the S samples after the step start of each flying UAV's motion rows (E, M, 3, 3)
        (see :func:`kinematics.motion_rows`) along its route from its current corridor, by
        :func:`~corridor_safe.core.geometry.route_membership` (the rule a RouteTracker follows in flight).

        Returns (inside (E, M, S): in the current, next or next-but-one corridor;
        arrived (E, M, S): beyond the final end plane, inside the tube's extension; passed (E, M): corridor
        end planes passed by the last sample, counted in a row from the current one).  Rows of UAVs that are
        not flying are all False / 0.  ``wall_inset`` (m) moves every tube wall inward (the body's
        radius: membership of the whole body).
        """
        shape, n_samples = flying.shape, self.substeps
        inside = np.zeros((flying.size, n_samples), bool)
        arrived = np.zeros((flying.size, n_samples), bool)
        passed = np.zeros(flying.size, np.int64)
        rows = np.flatnonzero(flying)  # flat rows e * M + m of the flying UAVs
        arrays = self.route_arrays
        if wall_inset:
            arrays = dataclasses.replace(arrays, tube_radius=arrays.tube_radius - wall_inset)
        inside[rows], arrived[rows], passed[rows] = route_membership(
            arrays,
            rows // self.num_uavs,
            self.corridor.reshape(-1)[rows],
            motion.reshape(-1, 3, 3)[rows],
            time_powers(self.taus[1:], self.scenario.dt),
        )
        return (
            inside.reshape(shape + (n_samples,)),
            arrived.reshape(shape + (n_samples,)),
            passed.reshape(shape),
        )

    def _collision_segments(self, motion: np.ndarray, ncfo_motion: np.ndarray, flying: np.ndarray):
        """Earliest segment in which each UAV collides with a UAV and with an NCFO ((E, M) each, S where
        none), from the motion rows of the UAVs (E, M, 3, 3) and the NCFOs (E, J, 3, 3)."""
        s = self.scenario
        m, n_seg = self.num_uavs, self.substeps
        uav_at = np.full(flying.shape, n_seg)
        ncfo_at = np.full(flying.shape, n_seg)
        bodies = np.concatenate([motion, ncfo_motion], axis=1)  # (E, B, 3, 3)
        # A pair can meet in the step only if its distance minus its reach (|v_rel| + |a_rel| / 2) dt is
        # within the collision distance.  All pairs are first screened with a bound: by the triangle
        # inequality the bodies' reaches relative to a common motion (their environment's mean UAV motion) add
        # up to at least the pair's, and squared distances come cheaply as |p|^2 + |q|^2 - 2 p.q (positions
        # taken relative to one UAV of the environment), with slack for the rounding of both.  The pairs left
        # then take the exact test with their own distance and reach.
        limit = s.collision_distance + 1e-9
        pos = bodies[:, :, 0] - bodies[:, :1, 0]
        sq = dot3(pos, pos)
        sq_sum = sq[:, :m, None] + sq[:, None, :]
        d2 = sq_sum - 2.0 * np.matmul(pos[:, :m], pos.transpose(0, 2, 1))  # (E, M, B)
        relative = bodies[:, :, 1:] - bodies[:, :m, 1:].mean(axis=1, keepdims=True)
        own_reach = (norm3(relative[:, :, 0]) + 0.5 * norm3(relative[:, :, 1])) * s.dt  # (E, B)
        bound = own_reach[:, :m, None] + own_reach[:, None, :] + (limit + 1e-6)
        active = np.concatenate([flying, np.ones(ncfo_motion.shape[:2], bool)], axis=1)
        ce, ci, cb = np.nonzero(
            self._pairs & flying[..., None] & active[:, None, :] & (d2 - 1e-12 * sq_sum <= bound * bound)
        )
        b = bodies.shape[1]
        flat = bodies.reshape(-1, 3, 3)
        rel_rows = flat.take(ce * b + ci, axis=0) - flat.take(ce * b + cb, axis=0)
        reach = (norm3(rel_rows[:, 1]) + 0.5 * norm3(rel_rows[:, 2])) * s.dt
        close = norm3(rel_rows[:, 0]) - reach <= limit
        if not close.any():
            return uav_at, ncfo_at
        ce, ci, cb = ce[close], ci[close], cb[close]
        at = first_true(self._hits(sample_motion(rel_rows[close], self.taus, s.dt), s.collision_distance))
        uav = cb < m
        np.minimum.at(uav_at, (ce[uav], ci[uav]), at[uav])
        np.minimum.at(uav_at, (ce[uav], cb[uav]), at[uav])
        np.minimum.at(ncfo_at, (ce[~uav], ci[~uav]), at[~uav])
        return uav_at, ncfo_at

    def step(self, accel: np.ndarray) -> StepResult:
        """Advance every environment by one step with global-frame accelerations (E, M, 3) in m/s^2.

        Commands longer than a_max are scaled onto the a_max ball; rows of non-flying UAVs are ignored.
        """
        s = self.scenario
        accel = np.asarray(accel, dtype=float)
        if accel.shape != self.pos.shape:
            raise ValueError(f"accel must have shape {self.pos.shape} (envs, uavs, 3), got {accel.shape}")
        flying = self.flying
        finite = np.isfinite(accel)
        if not finite.all() and not finite[flying].all():
            raise ValueError("accel contains non-finite values for flying UAVs")
        accel = np.where(flying[..., None], clip_norm(accel, s.a_max), 0.0)
        pos0, vel0 = self.pos, self.vel
        pos1, vel1, a_eff = integrate(pos0, vel0, accel, s)
        motion = motion_rows(pos0, vel0, a_eff)

        ncfo_step, reach = self._ncfo_step()
        ncfo_motion = motion_rows(self.ncfo_pos, ncfo_step / s.dt, np.zeros_like(ncfo_step))

        n_seg = self.substeps
        never = n_seg  # segment index meaning "no event"
        # Corridor membership of the samples after the start point (checked last step): sample k+1 ends
        # segment k.
        inside, arrived, passed = self._route_membership(motion, flying)
        arrive_at = first_true(arrived)  # segment in which the final plane is crossed
        outside = ~inside & ~arrived
        seg = np.arange(n_seg)
        breach_at = first_true(outside & (seg < arrive_at[..., None]))
        body_inside, body_arrived, _ = self._route_membership(
            motion, flying, s.body_radius - BODY_CONTACT_TOL
        )
        body_outside = ~body_inside & ~body_arrived & ~arrived
        # Closest approaches of UAV pairs and UAV-NCFO pairs.
        coll_uav_at, coll_ncfo_at = self._collision_segments(motion, ncfo_motion, flying)

        # Earliest event wins; collisions before a breach or arrival in the same segment.
        coll_at = np.minimum(coll_uav_at, coll_ncfo_at)
        event = np.full(flying.shape, FLYING, np.int8)
        collided = flying & (coll_at < never) & (coll_at <= np.minimum(breach_at, arrive_at))
        event[collided & (coll_uav_at <= coll_ncfo_at)] = COLLIDED_UAV
        event[collided & (coll_uav_at > coll_ncfo_at)] = COLLIDED_NCFO
        breached = flying & ~collided & (breach_at < never) & (breach_at < arrive_at)
        event[breached] = BREACHED
        arrived_now = flying & ~collided & ~breached & (arrive_at < never)
        event[arrived_now] = ARRIVED
        first_event = np.minimum(np.minimum(coll_at, breach_at), arrive_at)
        body_breached = flying & (body_outside & (seg <= first_event[..., None])).any(axis=-1)

        # Rewards.
        reward = np.where(flying, s.reward_step, 0.0)
        clean = flying & ~collided & ~breached
        n_corr = self.route_arrays.n_corridors[:, None]
        ends = np.where(clean, np.minimum(passed, n_corr - self.corridor), 0)
        ends = np.where(arrived_now, n_corr - self.corridor, ends)
        reward += s.reward_corridor_end * (ends - arrived_now)
        reward += np.where(arrived_now, s.reward_arrival, 0.0)
        reward += np.where(breached, s.reward_breach, 0.0)
        reward += np.where(collided, s.reward_collision, 0.0)
        hit = (event == COLLIDED_UAV) | (event == COLLIDED_NCFO)
        if hit.any():  # liability: sensed, at the step start, another UAV that collided during the step
            near = np.sqrt(_squared_norms(_offsets(pos0, pos0))) <= s.sensing_radius
            saw = (near & hit[:, None, :]).any(axis=-1)
            reward += np.where(flying & ~collided & saw, s.reward_liability, 0.0)

        # State update.
        self.path_length += np.where(flying, norm3(pos1 - pos0), 0.0)
        self.travel_steps += flying
        self.pos = np.where(flying[..., None], pos1, pos0)
        self.vel = np.where(flying[..., None], vel1, vel0)
        self.corridor = np.where(clean & ~arrived_now, self.corridor + ends, self.corridor)
        self.status = np.where(flying, event, self.status).astype(np.int8)
        self.ncfo_pos = self.ncfo_pos + ncfo_step
        if reach.any():
            re, rj = np.nonzero(reach)
            self.ncfo_target[re, rj] += 1
            self._aim_ncfo(re, rj)
        self.t += 1

        truncated = (self.status == FLYING) & (self.t >= s.t_max)[:, None]
        self.status[truncated] = TIMED_OUT
        terminated = flying & (event != FLYING)
        episode_done = flying.any(axis=1) & ~(self.status == FLYING).any(axis=1)  # ended in this step
        outcomes = [self._outcome(e) for e in np.flatnonzero(episode_done)]
        if self.autoreset:
            for e in np.flatnonzero(episode_done):
                self._new_episode(e)
        return StepResult(
            self.observe(), reward, terminated, truncated, event, episode_done, outcomes, ends, body_breached
        )

    def _hits(self, rel: np.ndarray, dist: float) -> np.ndarray:
        """Per-segment collision flags for sampled relative trajectories (n, S+1, 3) -> (n, S)."""
        if self.incident_check == "endpoint":
            return norm3(rel[:, -1:]) <= dist
        return segment_min_distance(rel) <= dist

    def _outcome(self, e: int) -> EpisodeOutcome:
        used = self.status[e] != ABSENT
        return EpisodeOutcome(
            self.route_patterns[e],
            self.status[e, used].copy(),
            self.travel_steps[e, used] * self.scenario.dt,
            self.path_length[e, used].copy(),
            int(self.t[e]),
        )


def _offsets(points: np.ndarray, bodies: np.ndarray) -> np.ndarray:
    """Offsets (E, M, 3, B) from points (E, M, 3) to bodies (E, B, 3) of the same environment.

    Component-major, so numpy's inner loops run over bodies (a last axis of 3 is slow).
    """
    return np.ascontiguousarray(bodies.transpose(0, 2, 1))[:, None] - points[..., None]


def _squared_norms(offsets: np.ndarray) -> np.ndarray:
    """(E, M, B) squared lengths of component-major offsets (E, M, 3, B)."""
    return offsets[:, :, 0] ** 2 + offsets[:, :, 1] ** 2 + offsets[:, :, 2] ** 2


def _perpendicular(axes: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """Unit vectors perpendicular to unit ``axes`` (n, 3) at angles ``phase`` (n,) (rad) about them."""
    base = np.where(np.abs(axes[:, :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    u = cross3(axes, base)
    u /= norm3(u)[:, None]
    w = cross3(axes, u)
    phase = phase[:, None]
    return u * np.cos(phase) + w * np.sin(phase)


def _random_in_ball(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Points uniformly distributed in the unit ball, shape (*shape, 3)."""
    v = rng.normal(size=shape + (3,))
    return v / norm3(v)[..., None] * rng.uniform(size=shape + (1,)) ** (1.0 / 3.0)
