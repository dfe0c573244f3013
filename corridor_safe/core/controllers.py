"""Non-learned controllers: the scripted corridor follower (the baseline and fallback) and a random one.

A controller is a callable ``controller(env) -> accel`` returning global-frame accelerations (E, M, 3) in
m/s^2 for a :class:`corridor_safe.core.env.CorridorEnv`.  :class:`LearnedController` flies a trained policy
(an ONNX file or a torch checkpoint) through the same interface.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .env import CorridorEnv
from .geometry import TORUS, RouteArrays, local_metrics, rotate_into
from .kinematics import clip_norm, dot3, norm3, policy_action_to_local_accel
from .observation import EncodedObservation, trim_objects
from .scenario import DEFAULT_SCENARIO, Scenario

__all__ = ["ScriptedController", "RandomController", "FullThrustController", "LearnedController"]

RANDOM_CONTROLLER_STREAM = 1  # spawn-key word that separates the random controller's streams from an
# episode's own (the simulator draws the episode from the episode's seed sequence itself)


def _corridor_metrics(ra: RouteArrays, env_idx, k, points_global):
    """Local metrics of global points (E, M, 3) in corridors k (E, M), plus the rotation to go global."""
    rot = ra.rotation[env_idx, k]
    local = rotate_into(points_global - ra.origin[env_idx, k], rot)
    m = local_metrics(
        local,
        ra.kind[env_idx, k],
        ra.length[env_idx, k],
        ra.major_radius[env_idx, k],
        ra.angle[env_idx, k],
        ra.tube_radius[env_idx, k],
    )
    return m, rot


def _to_global(vectors_local, rot):
    return np.matmul(rot, vectors_local[..., None])[..., 0]


@dataclass
class ScriptedController:
    """Corridor follower: keep each UAV's lateral offset from the centre line (UAVs released at distinct
    grid spots then never cross each other's lines), fly the tangent at a speed that keeps the centripetal
    demand v^2/rho of its own path under ``centripetal_budget`` (braking at ``braking`` before each torus),
    and keep spacing from sensed objects by lateral repulsion and car-following along the tangent.

    Units: m, s, m/s, m/s^2; all outputs in the global frame.
    """

    scenario: Scenario = DEFAULT_SCENARIO
    cruise_speed: float = 1.45  # m/s, leaves room for lateral velocity under v_max
    centripetal_budget: float = 0.2  # m/s^2 kept for turning (of a_max = 0.3)
    braking: float = 0.12  # m/s^2 planned deceleration before a torus
    keep_radius: float = 1.6  # m, offsets beyond this are pulled back toward the centre line
    lateral_gain: float = 0.35  # 1/s, offset error -> lateral velocity
    clearance: float = 0.6  # m, lateral separation below which sensed objects repel
    in_line_width: float = 0.55  # m, lateral separation below which the UAV follows an object ahead
    lookahead: float = 4.0  # m, along-track range in which sensed objects are considered
    repulsion_speed: float = 0.5  # m/s, lateral escape speed at zero separation
    headway_gain: float = 0.35  # 1/s, along-track gap error -> speed reduction
    min_gap: float = 1.5  # m, along-track gap kept behind objects on the UAV's line

    def __call__(self, env: CorridorEnv) -> np.ndarray:
        index, valid, body_pos, body_vel, _ = env.sensed()
        e3 = np.arange(env.num_envs)[:, None, None]
        return self.act_arrays(
            env.pos, env.vel, env.route_arrays, env.corridor, body_pos[e3, index], body_vel[e3, index], valid
        )

    def act_arrays(self, pos, vel, ra: RouteArrays, corridor, obj_pos, obj_vel, obj_valid) -> np.ndarray:
        """Accelerations (E, M, 3) for UAVs at pos, vel (E, M, 3) in corridors ``corridor`` (E, M) of the
        routes ``ra`` (E rows), sensing objects obj_pos, obj_vel (E, M, K, 3) with obj_valid (E, M, K)."""
        s = self.scenario
        dt = s.dt
        eidx = np.arange(pos.shape[0])[:, None]
        last = ra.n_corridors[:, None] - 1
        nxt = np.minimum(corridor + 1, last)

        # Geometry at the current position (progress, offsets) and one step ahead (tangent to fly).
        here, rot_here = _corridor_metrics(ra, eidx, corridor, pos)
        ahead_point = pos + vel * dt
        ahead, rot_ahead = _corridor_metrics(ra, eidx, corridor, ahead_point)
        ahead_next, rot_next = _corridor_metrics(ra, eidx, nxt, ahead_point)
        use_next = ahead.passed_end() & (corridor < last)
        tangent = np.where(
            use_next[..., None],
            _to_global(ahead_next.tangent, rot_next),
            _to_global(ahead.tangent, rot_ahead),
        )
        offset = _to_global(here.radial_offset, rot_here)
        offset_norm = norm3(offset)

        # Speed limit: own path curvature in the current torus, then braking toward upcoming tori.
        kind = ra.kind[eidx, corridor]
        big_r = ra.major_radius[eidx, corridor]
        is_torus = kind == TORUS
        centre_local = here.closest_point.copy()
        centre_local[..., 2] = 0.0
        outward = _to_global(centre_local / np.maximum(norm3(centre_local), 1e-9)[..., None], rot_here)
        path_radius = np.where(is_torus, big_r + dot3(offset, outward), np.inf)
        speed_cap = np.minimum(
            self.cruise_speed, np.sqrt(self.centripetal_budget * np.maximum(path_radius, 0.5))
        )
        distance = np.maximum(here.span_length - here.progress, 0.0)
        for j in range(1, 4):
            k = corridor + j
            ok = k <= last
            kc = np.minimum(k, ra.kind.shape[1] - 1)
            upcoming_torus = ok & (ra.kind[eidx, kc] == TORUS)
            worst_radius = np.maximum(
                ra.major_radius[eidx, kc] - np.maximum(offset_norm, self.keep_radius), 0.5
            )
            v_turn = np.sqrt(self.centripetal_budget * worst_radius)
            cap = np.sqrt(v_turn**2 + 2.0 * self.braking * distance)
            speed_cap = np.where(upcoming_torus, np.minimum(speed_cap, cap), speed_cap)
            distance = distance + np.where(ok, ra.centerline_length[eidx, kc], 0.0)

        # Lateral: pull offsets beyond keep_radius back in; repel from sensed objects near the UAV's line.
        target_offset = offset * np.minimum(1.0, self.keep_radius / np.maximum(offset_norm, 1e-9))[..., None]
        v_lat = self.lateral_gain * (target_offset - offset)
        rel = obj_pos - pos[:, :, None, :]
        along = dot3(rel, tangent[:, :, None, :])
        lateral = rel - along[..., None] * tangent[:, :, None, :]
        sep = norm3(lateral)
        relevant = obj_valid & (along > -1.0) & (along < self.lookahead) & (sep < self.clearance)
        # Direction away from the object; for objects dead on the line, move toward the corridor centre
        # (or, on the centre line itself, along a fixed local axis) so the tie-break is deterministic.
        fallback = np.where(
            offset_norm[..., None] > 1e-3,
            -offset,
            _to_global(np.broadcast_to(np.array([1.0, 0.0, 0.0]), offset.shape), rot_here),
        )
        fallback = fallback - dot3(fallback, tangent)[..., None] * tangent
        fallback /= np.maximum(norm3(fallback), 1e-9)[..., None]
        away = np.where(
            (sep > 1e-3)[..., None], -lateral / np.maximum(sep, 1e-9)[..., None], fallback[:, :, None, :]
        )
        closeness = np.where(relevant, 1.0 - sep / self.clearance, 0.0)
        v_rep = self.repulsion_speed * np.sum(away * closeness[..., None], axis=-2)
        # Near the wall, repulsion may not push further out.
        out_dir = offset / np.maximum(offset_norm, 1e-9)[..., None]
        outward = np.maximum(dot3(v_rep, out_dir), 0.0) * (offset_norm >= self.keep_radius)
        v_lat = v_lat + v_rep - outward[..., None] * out_dir

        # Car-following behind objects on the UAV's line ahead.
        obj_along_speed = dot3(obj_vel, tangent[:, :, None, :])
        in_line = obj_valid & (along > 0.0) & (sep < self.in_line_width)
        follow = np.where(
            in_line, np.maximum(obj_along_speed, 0.0) + self.headway_gain * (along - self.min_gap), np.inf
        )
        speed_cap = np.maximum(np.minimum(speed_cap, follow.min(axis=-1, initial=np.inf)), 0.0)

        v_lat = clip_norm(v_lat, 0.8 * s.v_max)
        v_along = np.minimum(speed_cap, np.sqrt(np.maximum(s.v_max**2 - dot3(v_lat, v_lat), 0.0)) - 0.02)
        v_des = v_along[..., None] * tangent + v_lat

        # Acceleration: dead-beat velocity tracking, lateral part first, the rest to the along-track part.
        a = (v_des - vel) / dt
        a_along = dot3(a, tangent)[..., None] * tangent
        a_lat = clip_norm(a - a_along, s.a_max)
        room = np.sqrt(np.maximum(s.a_max**2 - dot3(a_lat, a_lat), 0.0))
        return a_lat + a_along * np.minimum(1.0, room / np.maximum(norm3(a_along), 1e-12))[..., None]


@dataclass
class RandomController:
    """Uniform random Beta-domain actions (the paper's action space) mapped by Eq. 12 into each UAV's
    current-corridor frame, then to the global frame.

    The draws of step t of an environment's episode come from a stream of their own, spawned from the
    episode's seed sequence (:meth:`CorridorEnv.episode_seed_sequence`) with the key (``seed``, t): an
    episode's actions are a function of (``seed``, episode, step) alone, whatever episodes are batched
    beside it or were flown before it.
    """

    seed: int = 0
    scenario: Scenario = DEFAULT_SCENARIO

    def __call__(self, env: CorridorEnv) -> np.ndarray:
        u = np.empty(env.pos.shape)
        for e in range(env.num_envs):
            episode = env.episode_seed_sequence(e)
            step_key = episode.spawn_key + (RANDOM_CONTROLLER_STREAM, self.seed, int(env.t[e]))
            stream = np.random.default_rng(np.random.SeedSequence(episode.entropy, spawn_key=step_key))
            u[e] = stream.uniform(size=env.pos.shape[1:])
        return env.local_to_global(policy_action_to_local_accel(u, self.scenario))


@dataclass
class FullThrustController:
    """Adversarial regression policy: full thrust a_max along the current corridor's centre-line tangent
    at the UAV's closest centre-line point, whatever the speed or the curve ahead (global frame)."""

    scenario: Scenario = DEFAULT_SCENARIO

    def __call__(self, env: CorridorEnv) -> np.ndarray:
        eidx = np.arange(env.num_envs)[:, None]
        here, rot = _corridor_metrics(env.route_arrays, eidx, env.corridor, env.pos)
        return self.scenario.a_max * _to_global(here.tangent, rot)


@dataclass
class LearnedController:
    """A trained policy flown deterministically (the Beta mean) on every flying UAV in one batched call.

    ``action_mean(encoded) -> (B, 3)`` maps a flat batch of encoded observations (objects trimmed to the
    batch's largest sensed count) to Beta-domain actions in [0, 1]^3, e.g. ``OnnxActor.action_mean_batch``;
    they become local accelerations by paper Eq. 12 and are rotated into each UAV's global frame, exactly
    as in training and in :class:`corridor_safe.runtime.actors.BetaActor`.
    """

    action_mean: Callable[[EncodedObservation], np.ndarray]
    scenario: Scenario = DEFAULT_SCENARIO
    one_at_a_time: bool = False  # one call per UAV (batch 1), as on board: dynamic int8 quantizes activations
    # with one scale per call, so batching UAVs together changes int8 outputs

    def __call__(self, env: CorridorEnv) -> np.ndarray:
        flying = env.flying
        local = np.zeros(flying.shape + (3,))
        if flying.any():
            obs = env.observe()
            rows = obs[flying]
            if self.one_at_a_time:
                u = np.concatenate(
                    [self.action_mean(trim_objects(rows[i : i + 1])) for i in range(len(rows.self_state))]
                )
            else:
                u = self.action_mean(trim_objects(rows))
            u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
            local[flying] = policy_action_to_local_accel(u, self.scenario)
        return env.local_to_global(local)
