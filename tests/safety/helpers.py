"""Shared builders for the safety-violation regression suite: random states inside the shield's safe set,
and an independent route-membership check with a clearance (core.geometry.span_and_wall per corridor)."""

from __future__ import annotations

import numpy as np

from corridor_safe.core.geometry import Route, RouteArrays, inside_corridor, span_and_wall
from corridor_safe.core.kinematics import integrate, positions_in_step, segment_min_distance
from corridor_safe.core.scenario import DEFAULT_SCENARIO
from corridor_safe.shields import CBFShield

PATTERNS = ("c", "t", "ct", "tc", "tt", "ctc", "ttc")


def inside(route: Route, points, clearance: float = 0.0) -> np.ndarray:
    """(n,) bool: in some corridor of the route with wall distance >= clearance, or past the final end plane
    in the last tube's straight extension."""
    points = np.asarray(points, float).reshape(-1, 3)
    ok = np.zeros(len(points), bool)
    for c in route.corridors:
        x, y, z = c.to_local(points).T
        args = (c.kind, getattr(c, "length", 0.0), getattr(c, "major_radius", 0.0), getattr(c, "angle", 0.0))
        progress, span, wall = span_and_wall(x, y, z, *args, c.tube_radius)
        ok |= inside_corridor(progress, span, wall - clearance, 1e-9)
    c = route[-1]
    rel = points - c.end_center
    along = rel @ c.end_tangent
    ok |= (along >= 0.0) & (
        np.linalg.norm(rel - along[:, None] * c.end_tangent, axis=1) <= c.tube_radius - clearance
    )
    return ok


def random_safe_state(shield: CBFShield, rng: np.random.Generator, max_objects: int = 3):
    """A random UAV state in the shield's safe set, on a random route of every allowed corridor size.

    Returns dict(route, ra, corridor, pos, vel, obj_pos, obj_vel, coop) with 0..max_objects static objects
    and cooperative UAVs (each neighbour itself in the safe set w.r.t. the route).
    """
    cfg = shield.config
    while True:
        route = Route.generate(PATTERNS[rng.integers(len(PATTERNS))], float(rng.uniform(0.1, 1.0)), rng)
        ra = RouteArrays.stack([route])
        k = int(rng.integers(len(route)))
        c = route[k]
        point, tangent = c.point_at(rng.uniform(0.0, c.centerline_length))
        offset = rng.normal(size=3)
        offset -= tangent * (offset @ tangent)
        offset *= rng.uniform(0.0, 1.85) / max(np.linalg.norm(offset), 1e-9)
        pos = point + offset
        if not shield.inside_route(pos[None], ra, 0, k)[0]:
            continue
        direction = tangent + rng.normal(scale=rng.choice([0.1, 0.5, 2.0]), size=3)
        direction /= np.linalg.norm(direction)
        speed = rng.uniform(0.0, cfg.v_cap)
        vel = _largest_safe(shield, pos, direction, speed, ra, k)
        n_obj = int(rng.integers(0, max_objects + 1))
        obj_pos, obj_vel, coop = [], [], []
        for _ in range(n_obj * 4):
            if len(obj_pos) == n_obj:
                break
            q = pos + rng.normal(size=3) * rng.uniform(0.5, 3.0)
            is_coop = bool(rng.integers(2))
            u = (
                _largest_safe(
                    shield, q, tangent + rng.normal(scale=0.3, size=3), rng.uniform(0, cfg.v_cap), ra, k
                )
                if is_coop
                else np.zeros(3)
            )
            if is_coop and not shield.state_is_safe(
                q, u, ra, 0, k, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, bool), np.zeros(0, bool)
            ):
                continue
            trial_p = np.array(obj_pos + [q])
            trial_v = np.array(obj_vel + [u])
            trial_c = np.array(coop + [is_coop])
            if shield.state_is_safe(
                pos, vel, ra, 0, k, trial_p, trial_v, trial_c, np.zeros(len(trial_c), bool)
            ):
                obj_pos.append(q)
                obj_vel.append(u)
                coop.append(is_coop)
        return dict(
            route=route,
            ra=ra,
            corridor=k,
            pos=pos,
            vel=vel,
            obj_pos=np.array(obj_pos).reshape(-1, 3),
            obj_vel=np.array(obj_vel).reshape(-1, 3),
            coop=np.array(coop, bool),
        )


def _largest_safe(shield, pos, direction, speed, ra, k):
    """The velocity along ``direction`` with speed <= ``speed`` closest to it that is in the safe set."""
    direction = direction / np.linalg.norm(direction)
    none = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, bool), np.zeros(0, bool))
    if shield.state_is_safe(pos, direction * speed, ra, 0, k, *none):
        return direction * speed
    lo, hi = 0.0, speed
    for _ in range(20):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if shield.state_is_safe(pos, direction * mid, ra, 0, k, *none) else (lo, mid)
    return direction * lo


def corridor_after(shield, ra, corridor, pos) -> int:
    """Corridor index after hand-over: the furthest of corridor.. corridor+2 whose span holds ``pos``."""
    for k in range(min(corridor + 2, int(ra.n_corridors[0]) - 1), corridor - 1, -1):
        if shield.inside_route(pos[None], ra, 0, k)[0]:
            return k
    return corridor


def step_checks(shield, state, accel, obj_accel):
    """Violations of one shielded step: balls, in-step samples in the route, in-step distances, and the
    successor in the safe set.  Returns a list of strings (empty when everything holds)."""
    s = shield.config.scenario
    problems = []
    pos, vel, ra, k = state["pos"], state["vel"], state["ra"], state["corridor"]
    if np.linalg.norm(accel) > s.a_max + 1e-9:
        problems.append(f"|a| = {np.linalg.norm(accel):.6f} > a_max")
    p1, v1, a_eff = integrate(pos, vel, accel, s)
    if np.linalg.norm(vel + accel * s.dt) > s.v_max + 1e-9:
        problems.append("|v+| > v_max before clipping")
    taus = np.linspace(0.0, 1.0, 33)
    samples = positions_in_step(pos, vel, a_eff, taus, s.dt)
    if not np.all(shield.inside_route(samples, ra, 0, k)):
        problems.append("in-step sample outside the route")
    obj_pos, obj_vel = state["obj_pos"], state["obj_vel"]
    if len(obj_pos):
        q1, u1, b_eff = integrate(obj_pos, obj_vel, obj_accel, s)
        obj_samples = positions_in_step(obj_pos, obj_vel, b_eff, taus, s.dt)
        d = segment_min_distance(samples[None] - obj_samples).min()
        if d <= s.collision_distance:
            problems.append(f"in-step distance {d:.4f} <= 0.4 m")
    else:
        q1, u1 = obj_pos, obj_vel
    k1 = corridor_after(shield, ra, k, p1)
    if not shield.state_is_safe(p1, v1, ra, 0, k1, q1, u1, state["coop"], np.zeros(len(q1), bool)):
        problems.append("successor outside the safe set")
    return problems


NOMINALS = ("random", "outward", "toward_object", "forward", "backward")


def nominal(kind: str, state, rng) -> np.ndarray:
    a_max = DEFAULT_SCENARIO.a_max
    pos = state["pos"]
    if kind == "random":
        v = rng.normal(size=3)
        return v / np.linalg.norm(v) * a_max * rng.uniform(0.0, 1.5)
    if kind == "toward_object" and len(state["obj_pos"]):
        d = state["obj_pos"][0] - pos
        return d / max(np.linalg.norm(d), 1e-9) * a_max
    route, k = state["route"], state["corridor"]
    centre = route[k].closest_centerline_point(pos)
    tangent = route[k].centerline_tangent(pos)
    if kind == "outward":
        d = pos - centre + 1e-6 * rng.normal(size=3)
        return d / np.linalg.norm(d) * a_max
    if kind == "backward":
        return -tangent * a_max
    return tangent * a_max  # forward (and toward_object without objects)


def filter_one_uav(shield: CBFShield, env, traffic, accel_nominal, e: int, m: int):
    """``shield.filter`` of UAV ``m`` of environment ``e`` alone, with the objects it senses in ``traffic``
    (``env.traffic()``): the per-UAV call that ``filter_batch`` must agree with."""
    idx = traffic.sensed_index[e, m][traffic.sensed_valid[e, m]]
    return shield.filter(
        env.pos[e, m],
        env.vel[e, m],
        accel_nominal[e, m],
        env.routes[e],
        env.corridor[e, m],
        traffic.body_pos[e, idx],
        traffic.body_vel[e, idx],
        traffic.body_is_uav[idx],
    )
