"""The shield's constraint rows, written for reading (global frame, SI units).

The decision variable is the UAV's acceleration ``a`` (m/s^2, global frame); every constraint is a row
``g . a <= h``.  Backup policy: linear braking ``a = -kappa v``, under which a UAV stops at
``p + T_b v`` (``T_b = config.t_stop``) and passes only points of its *stop segment* ``[p, p + T_b v]``.
The rows ask that the next state's stop segment stays inside the route and away from sensed objects;
both of its end points are affine in ``a``:

    next position    p+           = p + v dt        + (dt^2 / 2) a
    next stop point  p+ + T_b v+  = p + v (dt + T_b) + (dt^2 / 2 + T_b dt) a

The safety argument behind each row is in ``shields/core`` and ``/work/shared/cbf-notes.md``; this module
states what the rows are, so that golden vectors and the production core can be checked against it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from corridor_safe.core.geometry import PARAM_END, TORUS, Route, RouteArrays
from corridor_safe.shields import ShieldConfig

SEGMENT_PROBES = 9  # points of the current stop segment at which the torus inner-half cones are probed
DEGENERATE = 1e-9  # m: a closest point (or gap) at most this far from an object has no direction


def stop_segment(pos: np.ndarray, vel: np.ndarray, config: ShieldConfig) -> tuple[np.ndarray, np.ndarray]:
    """End points of the stop segment ``[p, p + T_b v]`` (m, global frame)."""
    return pos, pos + config.t_stop * vel


def segment_closest_to_origin(start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Closest point to the origin of each segment [start, end] (..., 3)."""
    w = end - start
    t = np.clip(-(start * w).sum(-1) / np.maximum((w * w).sum(-1), 1e-300), 0.0, 1.0)
    return start + t[..., None] * w


def next_point_terms(pos: np.ndarray, vel: np.ndarray, config: ShieldConfig):
    """(q0 (2, 3), c (2,)): the next position and next stop point are ``q0[i] + c[i] a``."""
    dt = config.scenario.dt
    q0 = np.array([pos + vel * dt, pos + vel * (dt + config.t_stop)])
    c = np.array([0.5 * dt * dt, 0.5 * dt * dt + config.t_stop * dt])
    return q0, c


def speed_row(vel: np.ndarray, config: ShieldConfig) -> tuple[np.ndarray, float] | None:
    """(g, h) of the speed row ``v_hat . v+ <= sqrt(v_cap^2 - a_max^2)`` written in ``a`` (g = v_hat dt),
    or None when ``|v| + a_max dt <= v_cap`` makes it redundant.  Above v_cap the bound is floored at a
    deceleration of half the polytope's inradius (feasible, with room to steer)."""
    s = config.scenario
    speed = float(np.linalg.norm(vel))
    if speed + s.a_max * s.dt <= config.v_cap:
        return None
    bound = max(math.sqrt(config.v_cap**2 - s.a_max**2) - speed, -0.5 * config.accel_offset * s.dt)
    return vel / speed * s.dt, bound


def polygon_normals(n: int) -> np.ndarray:
    """Unit outward normals (n, 2) of the regular n-gon, facet i centred at angle 2 pi (i + 1/2) / n."""
    angle = 2.0 * np.pi * (np.arange(n) + 0.5) / n
    return np.stack([np.cos(angle), np.sin(angle)], axis=-1)


def tube_planes(origin: np.ndarray, rotation: np.ndarray, config: ShieldConfig):
    """Planes (g (F, 3), h (F,)) of the polygon inscribed in the tube of radius ``tube_inner_radius``
    around the line through ``origin`` along rotation's z axis (F = tube_facets)."""
    normals = polygon_normals(config.tube_facets) @ rotation[:, :2].T
    inradius = config.tube_inner_radius * math.cos(math.pi / config.tube_facets)
    return normals, inradius + normals @ origin


@dataclass(frozen=True)
class CorridorShape:
    """One corridor as the shield sees it (global frame, m).

    ``wall_g . q <= wall_h``: the planes holding a point q in the corridor's convex approximation - a
    cylinder's infinite tube, or a torus's outer half (angular facets).  A torus's inner half excludes
    the cones ``rho < cone_c0 + cone_k z`` about its ring axis (``rows_of_torus_inner_half``).
    ``straight_*``: the straight tube continuing a torus beyond its end plane.  ``stretch``: arc length
    per distance on the inner side of a torus (1 for a cylinder).
    """

    kind: int
    origin: np.ndarray
    rotation: np.ndarray  # columns: the local frame's axes
    length: float
    major_radius: float
    angle: float
    tube_radius: float
    stretch: float
    start_center: np.ndarray
    start_tangent: np.ndarray
    end_center: np.ndarray
    end_tangent: np.ndarray
    wall_g: np.ndarray
    wall_h: np.ndarray
    cone_c0: np.ndarray | None = None
    cone_k: np.ndarray | None = None
    straight_g: np.ndarray | None = None
    straight_h: np.ndarray | None = None

    def span_and_wall(self, points: np.ndarray):
        """(progress (n,), span length, wall distance (n,)) of global points (n, 3), in m: progress along
        the centre line from the start plane, the centre line's length, the distance inside the tube wall.

        Local frame: a cylinder's axis is z with its centre at the origin; a torus's ring lies in the
        x-y plane about the origin, its arc running counter-clockwise from polar angle pi/2 - angle to
        pi/2, and the polar angle of a point is counted from the start plane, wrapped to
        [angle/2 - pi, angle/2 + pi)."""
        x, y, z = self.rotation.T @ (points - self.origin).T
        rho = np.hypot(x, y)
        if self.kind == TORUS:
            start_angle = 0.5 * np.pi - self.angle
            polar = np.mod(np.arctan2(y, x) - start_angle - 0.5 * self.angle + np.pi, 2.0 * np.pi)
            progress = self.major_radius * (polar - np.pi + 0.5 * self.angle)
            return (
                progress,
                self.major_radius * self.angle,
                self.tube_radius - np.hypot(rho - self.major_radius, z),
            )
        return z + 0.5 * self.length, self.length, self.tube_radius - rho

    def closest_centerline_point(self, point: np.ndarray) -> np.ndarray:
        """The closest point of the centre line to ``point`` (3,) (global frame, m)."""
        local = self.rotation.T @ (point - self.origin)
        if self.kind == TORUS:
            progress, _, _ = self.span_and_wall(point[None])
            polar = 0.5 * np.pi - self.angle + np.clip(progress[0] / self.major_radius, 0.0, self.angle)
            closest = self.major_radius * np.array([np.cos(polar), np.sin(polar), 0.0])
        else:
            closest = np.array([0.0, 0.0, np.clip(local[2], -0.5 * self.length, 0.5 * self.length)])
        return self.origin + self.rotation @ closest


def corridor_shape(ra: RouteArrays, k: int, config: ShieldConfig) -> CorridorShape:
    """The shape of corridor k of the (single) route held in ``ra``."""
    kind = int(ra.kind[0, k])
    origin, rotation = ra.origin[0, k].copy(), ra.rotation[0, k].copy()
    major_radius, angle = float(ra.major_radius[0, k]), float(ra.angle[0, k])
    tube_radius = float(ra.tube_radius[0, k])
    end_center = ra.params[0, k, PARAM_END].copy()
    if kind != TORUS:
        length = float(ra.length[0, k])
        wall_g, wall_h = tube_planes(origin, rotation, config)
        tangent = rotation[:, 2]
        return CorridorShape(
            kind=kind,
            origin=origin,
            rotation=rotation,
            length=length,
            major_radius=major_radius,
            angle=angle,
            tube_radius=tube_radius,
            stretch=1.0,
            start_center=origin - 0.5 * length * tangent,
            start_tangent=tangent,
            end_center=end_center,
            end_tangent=tangent,
            wall_g=wall_g,
            wall_h=wall_h,
        )
    # Torus: the tube's cross-section in (s, z), s = rho - R, is the inscribed polygon with facets
    # alpha s + beta z <= b.
    facets = config.tube_facets
    theta = 2.0 * np.pi * (np.arange(facets) + 0.5) / facets
    alpha, beta = np.cos(theta), np.sin(theta)
    b = config.tube_inner_radius * math.cos(math.pi / facets)
    ex, ey, ez = rotation[:, 0], rotation[:, 1], rotation[:, 2]
    # Outer half (alpha > 0): rho <= w . x / cos(psi) over angular directions w at most 2 psi apart,
    # covering the arc from its start angle a0 to a0 + angle, both ends included.
    psi = math.radians(config.ring_facet_deg)
    a0 = 0.5 * math.pi - angle
    n_angular = max(1, int(math.ceil(angle / (2.0 * psi))))
    phis = a0 + np.linspace(0.0, angle, n_angular + 1)
    w = np.cos(phis)[:, None] * ex + np.sin(phis)[:, None] * ey  # (W, 3)
    outer = alpha > 0
    al, be = alpha[outer], beta[outer]
    wall_g = (al[None, :, None] / math.cos(psi) * w[:, None, :] + be[None, :, None] * ez).reshape(-1, 3)
    wall_h = np.tile(b + al * major_radius, len(w)) + wall_g @ origin
    # Inner half (alpha < 0): facet f excludes the cone rho < c0_f + k_f z about the ring axis.
    inner = alpha < 0
    al, be = alpha[inner], beta[inner]
    end_frame = np.column_stack([ey, ez, -ex])  # radial, ring axis, end tangent
    straight_g, straight_h = tube_planes(end_center, end_frame, config)
    return CorridorShape(
        kind=kind,
        origin=origin,
        rotation=rotation,
        length=0.0,
        major_radius=major_radius,
        angle=angle,
        tube_radius=tube_radius,
        stretch=major_radius / (major_radius - tube_radius),
        start_center=origin
        + rotation @ np.array([major_radius * math.cos(a0), major_radius * math.sin(a0), 0.0]),
        start_tangent=rotation @ np.array([-math.sin(a0), math.cos(a0), 0.0]),
        end_center=end_center,
        end_tangent=-ex,
        wall_g=wall_g,
        wall_h=wall_h,
        cone_c0=major_radius - b / np.abs(al),
        cone_k=be / np.abs(al),
        straight_g=straight_g,
        straight_h=straight_h,
    )


def route_shapes(route: Route, config: ShieldConfig) -> list[CorridorShape]:
    """The shape of every corridor of ``route``, in order."""
    ra = RouteArrays.stack([route])
    return [corridor_shape(ra, k, config) for k in range(len(route))]


def rows_of_torus_inner_half(q0, c, shape: CorridorShape, segment):
    """Rows keeping the points q0[i] + c[i] a out of a torus's inner-half cones.  Each cone's row is its
    tangent plane along the meridian of the current stop ``segment`` closest to the cone (probed at
    SEGMENT_PROBES points); a tangent plane never admits a point of the cone.  Returns (g, h): all cones
    for the next position, then all cones for the next stop point."""
    ex, ey, ez = shape.rotation.T
    fractions = np.linspace(0.0, 1.0, SEGMENT_PROBES)[:, None]
    probes = segment[0] + fractions * (segment[1] - segment[0]) - shape.origin
    px, py, pz = shape.rotation.T @ probes.T
    rho = np.hypot(px, py)
    closest = np.argmin(rho[:, None] - shape.cone_k[None, :] * pz[:, None], axis=0)  # per cone
    radial = (px[closest, None] * ex + py[closest, None] * ey) / np.maximum(rho[closest], 1e-9)[:, None]
    normal = radial - shape.cone_k[:, None] * ez  # (F, 3)
    # -(normal . (q - origin)) <= -c0  with q = q0 + c a
    g = (-c[:, None, None] * normal[None]).reshape(-1, 3)
    h = ((q0 - shape.origin) @ normal.T - shape.cone_c0[None, :]).reshape(-1)
    return g, h


def corridor_rows(pos, vel, shapes: list[CorridorShape], corridor: int, config: ShieldConfig):
    """Rows keeping the next position and next stop point inside the route.

    The corridors spanned: the current one and each following one for as long as the current stop
    segment, dilated by what one step can move the stop point (``c_stop a_max``, times the torus's
    stretch), may reach past the end of the last.  Rows, in order:
    1. the wall planes of every spanned corridor for the next position (except corridors entered from a
       torus, which bound the stop point only - and after such a corridor, both points again), plus the
       straight continuation of a final torus when the segment may pass the route's end; then the same
       for the next stop point, every spanned corridor;
    2. the inner-half cone rows of every spanned torus (both points);
    3. the current corridor's start plane (both points);
    4. for every spanned corridor after the first: the next velocity does not point back across its start
       plane, ``t . v+ >= 0``.
    Returns (g (n, 3), h (n,)).
    """
    q0, c = next_point_terms(pos, vel, config)
    segment = np.array(stop_segment(pos, vel, config))
    dilation = c[1] * config.scenario.a_max
    spanned = [shapes[corridor]]
    beyond_last = False
    while True:
        shape = spanned[-1]
        progress, span, _ = shape.span_and_wall(segment)
        if progress.max() + dilation * shape.stretch <= span:
            break
        if corridor + len(spanned) == len(shapes):
            beyond_last = True
            break
        spanned.append(shapes[corridor + len(spanned)])
    stop_only = [False]
    for previous in spanned[:-1]:
        stop_only.append(previous.kind == TORUS and not stop_only[-1])
    walls = [(shape.wall_g, shape.wall_h, only) for shape, only in zip(spanned, stop_only)]
    if beyond_last and spanned[-1].kind == TORUS:
        walls.append((spanned[-1].straight_g, spanned[-1].straight_h, False))
    gs, hs = [], []
    for point in (0, 1):
        held = [(g, h) for g, h, only in walls if point == 1 or not only]
        wall_g = np.concatenate([g for g, _ in held])
        wall_h = np.concatenate([h for _, h in held])
        gs.append(c[point] * wall_g)
        hs.append(wall_h - wall_g @ q0[point])
    for shape in spanned:
        if shape.kind == TORUS:
            g, h = rows_of_torus_inner_half(q0, c, shape, segment)
            gs.append(g)
            hs.append(h)
    first = spanned[0]  # t_s . (q - start_centre) >= 0
    gs.append(-c[:, None] * first.start_tangent[None])
    hs.append((q0 - first.start_center) @ first.start_tangent)
    if len(spanned) > 1:
        tangents = np.array([shape.start_tangent for shape in spanned[1:]])
        gs.append(-config.scenario.dt * tangents)
        hs.append(tangents @ vel)
    return np.concatenate(gs), np.concatenate(hs)


def object_rows(pos, vel, obj_pos, obj_vel, cooperative, mobile, config: ShieldConfig):
    """Rows for K sensed objects: ``cooperative`` (K,) UAVs running the same shield, ``mobile`` (K,)
    moving non-cooperative objects (soft rows); neither flag: a static object.

    The separating direction n is the unit vector to the closest point of the relative stop segment
    (away from the object when that point is the object itself, else +x).  Cooperative UAVs are assumed
    to follow their own braking, mobile objects their constant velocity, static ones to stay; the UAV's
    deviation from braking covers ``share`` (1/2 for cooperative UAVs, else 1) of the remaining margin:
    ``-c n . a <= share (n . q - D) + c kappa n . v`` with q the relative point at the row's time.
    Returns (g (2K, 3), h (2K,), soft (2K,)): every object's next-position row, then every next-stop row.
    """
    d = config.collision_distance
    kappa = config.kappa
    share = np.where(cooperative, 0.5, 1.0)
    rel_p = pos - obj_pos
    rel_v = vel - obj_vel * (mobile | cooperative)[:, None]
    closest = segment_closest_to_origin(rel_p, rel_p + config.t_stop * rel_v)
    dist = np.linalg.norm(closest, axis=1)
    gap = np.linalg.norm(rel_p, axis=1)
    n = np.where(
        (dist > DEGENERATE)[:, None],
        closest / np.maximum(dist, DEGENERATE)[:, None],
        np.where((gap > DEGENERATE)[:, None], rel_p / np.maximum(gap, DEGENERATE)[:, None], [1.0, 0.0, 0.0]),
    )
    _, c = next_point_terms(pos, vel, config)
    t = np.array([config.scenario.dt, config.scenario.dt + config.t_stop])
    n_rel_v, n_vel = (n * rel_v).sum(1), n @ vel
    n_w = np.where(mobile, n_vel, n_rel_v)  # what braking removes: the UAV's own velocity, or the relative
    h = share * ((n * rel_p).sum(1) + t[:, None] * n_rel_v - c[:, None] * kappa * n_w - d) + (
        c[:, None] * kappa * n_vel
    )
    g = (-c[:, None, None] * n[None]).reshape(-1, 3)
    return g, h.reshape(-1), np.concatenate([mobile, mobile])
