"""Linear constraints of the CBF shield, built for the real discrete-time dynamics (dt = 1 s).

Everything here is a pure function of one UAV's view (global frame, SI units).  The decision variable is
the UAV's acceleration ``a`` (global, m/s^2); every constraint is a row ``g . a <= h``.

The safe set and why it is invariant
------------------------------------
Backup policy ``B(v) = -kappa v`` ("linear braking").  Under B a UAV decelerates along a straight line and
comes to rest at ``p + T_b v`` with ``T_b = (1 - kappa dt / 2) dt / kappa``; every position it passes,
inside steps too, lies on the *stop segment* ``[p, p + T_b v]``.  Both end points of the next state's
stop segment are affine in ``a``:

    p+          = p + v dt + a dt^2 / 2
    p+ + T_b v+ = p + (dt + T_b) v + (dt^2 / 2 + T_b dt) a

A state is *safe* when its stop segment lies in the route, the relative stop segment to every cooperative
UAV and every static object stays at least D = 0.4 m + margin away, and |v| <= v_cap.  B keeps a safe
state safe (the next stop segment is a sub-segment of the current one), so a safe state always has a safe
successor with |a| <= a_max.  The shield asks for the next stop segment to lie in a *convex* polyhedron P
built around the current one inside the route; the in-step positions p(tau) lie in the convex hull of p,
p + v dt / 2 (both on the current stop segment) and p+, so they are in P as well - no tunnelling.  Where
the stop segment reaches past a torus into the next corridor, that corridor's walls bound the stop point
only (the route's union is not convex there; :func:`corridor_rows` says why the segment stays inside).

Cooperative UAVs share the avoidance: the separating plane comes from the closest point of the relative
stop segment to the origin, the same for both UAVs, and each UAV covers half of the margin that B would
leave; a static object takes no share.  Mobile non-cooperative objects are predicted at constant velocity
and handled by soft rows: no guarantee is claimed for them.

Speed: ``v_hat . v+ <= sqrt(v_cap^2 - a_max^2)`` (v_hat = v / |v|) bounds |v+| by v_cap for every
|a| <= a_max, since |v+|^2 = (v_hat . v+)^2 + |a_perp|^2.  With ``sensing_guarantee`` v_cap is chosen so
that one step of travel plus the next stop segment plus D fits inside the sensing radius: a static object
(or a UAV closing at no more than v_cap, as in one-way traffic) that was not sensed before this step is
never within D of the new stop segment when it is first sensed.  Two UAVs closing head-on faster than
v_cap from beyond the sensing radius are not covered (see ``cbf-notes``: braking alone needs 7.9 m there).
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from corridor_safe.core.geometry import PARAM_END, TORUS, RouteArrays, span_and_wall_one
from corridor_safe.core.kinematics import dot3, norm3
from corridor_safe.core.scenario import DEFAULT_SCENARIO, Scenario

__all__ = [
    "ShieldConfig",
    "mobile_flags",
    "ball_polytope",
    "stop_segment",
    "segment_closest_to_origin",
    "CorridorShape",
    "corridor_shape",
    "CorridorShapes",
    "corridor_rows",
    "object_rows",
]


def ball_polytope(faces: int) -> tuple[np.ndarray, float]:
    """Unit normals (faces, 3) and the circumradius per unit offset of the polytope {x : N x <= 1}.

    ``faces`` 14 (cube faces and corners) or 26 (cube faces, edges and corners).  Scaling the offset to
    ``r / circumradius`` puts the polytope inside the ball of radius r.
    """
    if faces not in (14, 26):
        raise ValueError(f"faces must be 14 or 26, got {faces}")
    dirs = [np.array(v, float) for v in itertools.product((-1, 0, 1), repeat=3) if any(v)]
    if faces == 14:
        dirs = [d for d in dirs if np.count_nonzero(d) in (1, 3)]
    normals = np.array([d / np.linalg.norm(d) for d in dirs])
    circum = 0.0
    for idx in itertools.combinations(range(len(normals)), 3):
        m = normals[list(idx)]
        if abs(np.linalg.det(m)) < 1e-9:
            continue
        x = np.linalg.solve(m, np.ones(3))
        if np.all(normals @ x <= 1.0 + 1e-9):
            circum = max(circum, float(np.linalg.norm(x)))
    return normals, circum


@dataclass(frozen=True)
class ShieldConfig:
    """Parameters of :class:`corridor_safe.shields.CBFShield` (SI units)."""

    scenario: Scenario = DEFAULT_SCENARIO
    wall_margin: float = 0.1  # m kept from the tube wall
    collision_margin: float = 0.05  # m added to the 0.4 m collision distance
    sensing_guarantee: bool = True  # cap speed so stop segment + D fits in the sensing radius
    sensing_margin: float = 0.1  # m of the sensing radius not relied upon
    accel_faces: int = 14  # inner polytope of the |a| <= a_max ball (14 or 26 faces)
    tube_facets: int = 16  # inscribed polygon of the tube cross-section
    ring_facet_deg: float = 7.5  # half-spacing (deg) of the angular facets bounding a torus ring
    slack_weight: float = 100.0  # cost of the slack on soft rows (1e4 stalls OSQP; same optimum)
    eps: float = 1e-6  # OSQP absolute and relative tolerance (rows are unit-normalised)
    accept_tol: float = 1e-6  # rows must hold to this (m/s^2) after the solve
    # Derived (filled in __post_init__).
    accel_normals: np.ndarray = field(init=False, repr=False)
    accel_offset: float = field(init=False)
    kappa: float = field(init=False)
    t_stop: float = field(init=False)
    v_cap: float = field(init=False)

    def __post_init__(self):
        s = self.scenario
        normals, circum = ball_polytope(self.accel_faces)
        h_a = s.a_max / circum  # the polytope's inradius: every |a| <= h_a is admissible
        if self.sensing_guarantee:
            # An object unsensed now is farther than R_s; after one step the UAV has moved up to
            # v_cap dt + a_max dt^2 / 2 and its new stop segment reaches T_b v_cap beyond that, so
            # (dt + T_b) v_cap <= R_s - margin - D - a_max dt^2 / 2 keeps it >= D from the new segment.
            # With kappa = h_a / v_cap, T_b = v_cap / h_a - dt / 2:  v_cap^2 / h_a + v_cap dt / 2 = reach.
            reach = (
                s.sensing_radius - self.sensing_margin - self.collision_distance - 0.5 * s.a_max * s.dt * s.dt
            )
            half = 0.5 * s.dt
            v_cap = min(s.v_max, 0.5 * h_a * (-half + math.sqrt(half * half + 4.0 * reach / h_a)))
        else:
            v_cap = s.v_max
        kappa = h_a / v_cap  # the strongest linear braking the polytope admits at v_cap
        t_stop = (1.0 - 0.5 * kappa * s.dt) * s.dt / (kappa * s.dt)
        object.__setattr__(self, "accel_normals", normals)
        object.__setattr__(self, "accel_offset", h_a)
        object.__setattr__(self, "kappa", kappa)
        object.__setattr__(self, "t_stop", t_stop)
        object.__setattr__(self, "v_cap", v_cap)

    @property
    def collision_distance(self) -> float:
        return self.scenario.collision_distance + self.collision_margin

    @property
    def tube_inner_radius(self) -> float:
        return self.scenario.tube_radius - self.wall_margin

    @property
    def point_coefficients(self) -> tuple[float, float]:
        """Coefficients c of ``a`` in the next position (c = dt^2/2) and next stop point (dt^2/2 + T_b dt)."""
        dt = self.scenario.dt
        return 0.5 * dt * dt, 0.5 * dt * dt + self.t_stop * dt

    def speed_row(self, vel: np.ndarray) -> tuple[np.ndarray, float] | None:
        """(g, h) of the speed row, or None where |v| + a_max dt <= v_cap makes it redundant.

        Above v_cap (a state outside the safe set, e.g. handed over at full speed) the row asks for a
        deceleration of half the guaranteed authority instead, which keeps it feasible and leaves room to
        steer."""
        speed = float(np.linalg.norm(vel))
        s = self.scenario
        if speed + s.a_max * s.dt <= self.v_cap:
            return None
        v_hat = vel / speed
        bound = max(math.sqrt(self.v_cap**2 - s.a_max**2) - speed, -0.5 * self.accel_offset * s.dt)
        return v_hat * s.dt, bound


def mobile_flags(obj_vel: np.ndarray, cooperative: np.ndarray) -> np.ndarray:
    """Which sensed objects get the soft rows of moving non-cooperative objects: not cooperative and
    moving (|v| > 1e-9 m/s); the others are cooperative UAVs or static objects."""
    return ~np.asarray(cooperative, bool) & (norm3(np.asarray(obj_vel, float)) > 1e-9)


def stop_segment(pos, vel, config: ShieldConfig):
    """End points (..., 3) of the stop segment [p, p + T_b v] of the linear-braking backup."""
    return pos, pos + config.t_stop * vel


def segment_closest_to_origin(start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Closest point to the origin of each segment [start, end] (..., 3)."""
    w = end - start
    t = np.clip(-dot3(start, w) / np.maximum(dot3(w, w), 1e-300), 0.0, 1.0)
    return start + t[..., None] * w


# --------------------------------------------------------------------------- corridor rows
def _points_and_coeffs(pos, vel, config):
    """Fixed parts q0 (2, 3) and coefficients c (2,) of the next position and next stop point."""
    dt = config.scenario.dt
    c_pos, c_stop = config.point_coefficients
    q0 = np.array([pos + vel * dt, pos + vel * (dt + config.t_stop)])
    return q0, np.array([c_pos, c_stop])


@functools.lru_cache(maxsize=8)
def _polygon_normals(n: int) -> np.ndarray:
    """Unit outward normals (n, 2) of the regular n-gon's facets (read-only, cached)."""
    ang = 2.0 * np.pi * (np.arange(n) + 0.5) / n
    normals = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    normals.flags.writeable = False
    return normals


@dataclass(frozen=True)
class CorridorShape:
    """The constant part of one corridor's rows (global frame), computed once per corridor.

    ``wall_g . q <= wall_h`` are the planes that hold a point q in the corridor's convex approximation:
    a cylinder's infinite tube (inscribed polygon), or a torus's outer half (angular facets, see
    :func:`_torus_inner_rows`).  A torus's inner half depends on where the UAV is and is built per call
    from its frame (``rotation``), ``cone_c0`` and ``cone_k``.  ``straight_g``,
    ``straight_h``: the straight tube continuing the corridor beyond its end plane (tori; the final
    corridor's extension after arrival).
    """

    kind: int
    origin: np.ndarray
    rotation: np.ndarray
    length: float
    major_radius: float
    angle: float
    tube_radius: float
    stretch: float  # arc length per distance on the inner side of a torus (1 for a cylinder)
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

    @functools.cached_property
    def packed(self) -> np.ndarray:
        """Every field in one float64 vector, the layout the compiled path reads (``S_*`` in _fast.c)."""
        empty = np.zeros(0)
        cone_c0 = empty if self.cone_c0 is None else self.cone_c0
        cone_k = empty if self.cone_k is None else self.cone_k
        straight_g = np.zeros((0, 3)) if self.straight_g is None else self.straight_g
        straight_h = empty if self.straight_h is None else self.straight_h
        header = [self.kind, self.length, self.major_radius, self.angle, self.tube_radius, self.stretch]
        return np.concatenate(
            [
                header,
                self.origin,
                self.rotation.ravel(),
                self.start_center,
                self.start_tangent,
                self.end_center,
                self.end_tangent,
                [len(self.wall_h), len(cone_c0), len(straight_h)],
                self.wall_g.ravel(),
                self.wall_h,
                cone_c0,
                cone_k,
                straight_g.ravel(),
                straight_h,
            ]
        )

    def span_and_wall(self, points: np.ndarray):
        """(progress (n,), span length (scalar), wall distance (n,)) of global points (n, 3): the
        simulator's membership formulas (geometry.span_and_wall_one)."""
        x, y, z = self.rotation.T @ (points - self.origin).T
        return span_and_wall_one(
            x, y, z, self.kind, self.length, self.major_radius, self.angle, self.tube_radius
        )


def _tube_planes(origin, rot, config) -> tuple[np.ndarray, np.ndarray]:
    """Planes (g, h) of the inscribed polygon of the infinite tube along rot's z axis through origin."""
    normals = _polygon_normals(config.tube_facets) @ rot[:, :2].T  # lateral facet normals, global (F, 3)
    bound = config.tube_inner_radius * math.cos(math.pi / config.tube_facets)
    return normals, bound + normals @ origin


def corridor_shape(ra: RouteArrays, env: int, k: int, config: ShieldConfig) -> CorridorShape:
    """The :class:`CorridorShape` of corridor k of environment env."""
    kind = int(ra.kind[env, k])
    origin, rot = ra.origin[env, k].copy(), ra.rotation[env, k].copy()
    big_r, angle = float(ra.major_radius[env, k]), float(ra.angle[env, k])
    end_center = ra.params[env, k, PARAM_END].copy()
    if kind != TORUS:
        wall_g, wall_h = _tube_planes(origin, rot, config)
        tangent = rot[:, 2]
        return CorridorShape(
            kind,
            origin,
            rot,
            float(ra.length[env, k]),
            big_r,
            angle,
            float(ra.tube_radius[env, k]),
            1.0,
            origin - 0.5 * float(ra.length[env, k]) * tangent,
            tangent,
            end_center,
            tangent,
            wall_g,
            wall_h,
        )
    r_in = config.tube_inner_radius
    nf = config.tube_facets
    theta = 2.0 * np.pi * (np.arange(nf) + 0.5) / nf
    alpha, beta = np.cos(theta), np.sin(theta)
    b = r_in * math.cos(math.pi / nf)
    ex, ey, ez = rot[:, 0], rot[:, 1], rot[:, 2]
    psi = math.radians(config.ring_facet_deg)
    a0 = 0.5 * math.pi - angle
    n_ang = max(1, int(math.ceil(angle / (2.0 * psi))))
    phis = a0 + np.linspace(0.0, angle, n_ang + 1)  # spacing <= 2 psi, both ends included
    w = np.cos(phis)[:, None] * ex + np.sin(phis)[:, None] * ey  # (W, 3)
    # Outer half: al * (w . (q - origin) / cos(psi) - R) + be * ez . (q - origin) <= b.
    al, be = alpha[alpha > 0], beta[alpha > 0]
    wall_g = (al[None, :, None] / math.cos(psi) * w[:, None, :] + be[None, :, None] * ez).reshape(
        -1, 3
    )  # (W F, 3)
    wall_h = np.tile(b + al * big_r, len(w)) + wall_g @ origin
    # Inner half: cones rho < c0 + k z about the ring axis.
    al, be = alpha[alpha < 0], beta[alpha < 0]
    straight = np.column_stack([ey, ez, -ex])  # radial, ring axis, end tangent (the frame of the end plane)
    straight_g, straight_h = _tube_planes(end_center, straight, config)
    tube_radius = float(ra.tube_radius[env, k])
    return CorridorShape(
        kind,
        origin,
        rot,
        0.0,
        big_r,
        angle,
        tube_radius,
        big_r / (big_r - tube_radius),
        origin + rot @ np.array([big_r * math.cos(a0), big_r * math.sin(a0), 0.0]),
        rot @ np.array([-math.sin(a0), math.cos(a0), 0.0]),
        end_center,
        -ex,
        wall_g,
        wall_h,
        big_r - b / np.abs(al),
        be / np.abs(al),
        straight_g,
        straight_h,
    )


class CorridorShapes:
    """:func:`corridor_shape` with a bounded cache.  Keyed by the corridor's numbers in the RouteArrays
    (not by the array's identity), so arrays rewritten in place - a simulator resetting an environment -
    are never served a stale shape."""

    def __init__(self, config: ShieldConfig, capacity: int = 4096):
        self.config = config
        self.capacity = capacity
        self._shapes: dict[bytes, CorridorShape] = {}

    def __call__(self, ra: RouteArrays, env: int, k: int) -> CorridorShape:
        key = ra.params[env, k].tobytes() + ra.rotation[env, k].tobytes() + ra.origin[env, k].tobytes()
        shape = self._shapes.get(key)
        if shape is None:
            if len(self._shapes) >= self.capacity:
                self._shapes.clear()
            shape = self._shapes[key] = corridor_shape(ra, env, k, self.config)
        return shape


_SEGMENT_FRACTIONS = np.linspace(0.0, 1.0, 9)  # where the inner-half cones are probed along the stop segment


def _torus_inner_rows(q0, c, shape: CorridorShape, segment):
    """Rows keeping points q0 + c a out of the cones around a torus's ring axis (the inner half).

    The convex subset of a torus and its straight continuations: the cross-section is the inscribed
    polygon of the tube disc in (s, z), s = rho - R, with facets alpha s + beta z <= b.
    * alpha > 0 (outer half, ``shape.wall_*``): rho is bounded above by w_k . x / cos(psi) over angular
      facets w_k at most 2 psi apart covering the arc [start, end]; the facets at both ends are the tangent
      lines there, so the set also holds the straight tubes continuing the arc at both ends (the
      neighbouring cylinders).
    * alpha < 0 (inner half, here): each facet excludes a cone around the ring axis, rho < c0 + k z; the
      row is the cone's tangent plane along the meridian of the current stop ``segment`` closest to the
      cone (a plane that never admits a point of the cone, wherever it is taken).
    """
    ring_axes = shape.rotation.T  # rows: the frame's x, y, z (the ring axis) in global coordinates
    ex, ey, ez = ring_axes
    c0, k = shape.cone_c0, shape.cone_k
    samples = segment[0] + _SEGMENT_FRACTIONS[:, None] * (segment[1] - segment[0]) - shape.origin  # (9, 3)
    sx, sy, sz = ring_axes @ samples.T
    rho = np.hypot(sx, sy)
    closest = np.argmin(rho[:, None] - k[None, :] * sz[:, None], axis=0)  # (F,)
    u = (sx[closest, None] * ex + sy[closest, None] * ey) / np.maximum(rho[closest], 1e-9)[:, None]
    normal = u - k[:, None] * ez  # (F, 3)
    # row: -(normal . (q0 + c a)) <= -c0   (relative to the ring centre)
    g = (-c[:, None, None] * normal[None]).reshape(-1, 3)
    h = ((q0 - shape.origin) @ normal.T - c0[None, :]).reshape(-1)
    return g, h


def corridor_rows(
    pos,
    vel,
    ra: RouteArrays,
    env: int,
    corridor: int,
    config: ShieldConfig,
    shapes: CorridorShapes | None = None,
):
    """Rows keeping the next position and next stop point inside the route (global frame).

    The convex set is the intersection of the convex approximations of every corridor the next stop
    segment may reach (a cylinder: its infinite tube; a torus: see :class:`CorridorShape`), and the current
    corridor's start plane (never back out); the walls of a corridor entered from a torus bound the stop
    point only.  ``shapes``: a cache of corridor shapes (one is made for this call when None).  Returns
    (g (n, 3), h (n,), spanned corridor indices).
    """
    shapes = shapes or CorridorShapes(config)
    q0, c = _points_and_coeffs(pos, vel, config)
    segment = np.array(stop_segment(pos, vel, config))
    dilation = c[1] * config.scenario.a_max  # how far one step can move the stop point
    n_corr = int(ra.n_corridors[env])
    spanned = [shapes(ra, env, corridor)]
    beyond_last = False  # the next stop segment may pass the final end plane
    while True:
        shape = spanned[-1]
        progress, span, _ = shape.span_and_wall(segment)
        # Arc length grows faster than distance on the inner side of a torus: scale the dilation.
        if progress.max() + dilation * shape.stretch <= span:
            break
        if corridor + len(spanned) == n_corr:
            beyond_last = True
            break
        spanned.append(shapes(ra, env, corridor + len(spanned)))
    # A corridor entered from a torus bounds the next stop point only with its walls (a cylinder's tube,
    # a torus's outer facets; a torus's inner cone rows bound both points).  Its walls need not hold the
    # torus's curve before the junction plane J, where the UAV still is (asking that of the next position
    # made braking itself row-infeasible at 1.4% of bench views at 20 objects), and the next stop segment
    # still stays in the route: it lies in the torus's set, so it crosses J inside the end disc of radius
    # r_in, and beyond J it runs from there to the stop point.  Into a cylinder: both ends lie in the
    # straight tube of radius r_in, which is convex.  Into a torus: both ends lie inside the ring's outer
    # surface at tube radius r_in, {rho <= R + sqrt(r_in^2 - z^2)}, also convex, and the inner cone rows,
    # linear and held at both ends, hold along the segment.  (The argument needs the torus's rows on both
    # points: after a stop-only corridor, both again.)
    stop_only = [False]
    for previous in spanned[:-1]:
        stop_only.append(previous.kind == TORUS and not stop_only[-1])
    walls = [(s.wall_g, s.wall_h, only) for s, only in zip(spanned, stop_only)]
    if beyond_last and spanned[-1].kind == TORUS:
        # Past the final end plane the UAV has arrived; the set continues as the straight tube there
        # (the torus rows alone would also admit the ring curving on beyond its end).
        walls.append((spanned[-1].straight_g, spanned[-1].straight_h, False))
    # Every plane for the stop point, and all but the stop-only ones for the next position:
    # (c_i n) . a <= h - n . q0_i.
    gs, hs = [], []
    for point, (q, coef) in enumerate(zip(q0, c)):
        wall_g = np.concatenate([g for g, _, only in walls if point == 1 or not only])
        wall_h = np.concatenate([h for _, h, only in walls if point == 1 or not only])
        gs.append(coef * wall_g)
        hs.append(wall_h - wall_g @ q)
    for shape in spanned:
        if shape.kind == TORUS:
            g, h = _torus_inner_rows(q0, c, shape, segment)
            gs.append(g)
            hs.append(h)
    # Start plane of the current corridor: t_s . (q - start_centre) >= 0.
    first = spanned[0]
    gs.append(-c[:, None] * first.start_tangent[None])
    hs.append((q0 - first.start_center) @ first.start_tangent)
    # Near a junction the next velocity may not point back across it (t_j . v+ >= 0): a UAV handed over
    # to the next corridor then never backs out through that corridor's start plane.
    if len(spanned) > 1:
        tangents = np.array([s.start_tangent for s in spanned[1:]])
        gs.append(-config.scenario.dt * tangents)
        hs.append(tangents @ vel)
    return np.concatenate(gs), np.concatenate(hs), list(range(corridor, corridor + len(spanned)))


# --------------------------------------------------------------------------- object rows
def object_rows(pos, vel, obj_pos, obj_vel, cooperative, mobile, config: ShieldConfig):
    """Rows for sensed objects (K, 3) arrays; ``cooperative`` (K,) UAVs running the same shield,
    ``mobile`` (K,) non-cooperative objects that move (soft rows).  Static: neither flag.

    Returns (g (2K, 3), h (2K,), soft (2K,) bool): first the next position's row of every object, then
    its next stop point's.
    """
    d = config.collision_distance
    dt = config.scenario.dt
    kappa = config.kappa
    share = 1.0 - 0.5 * cooperative
    # Objects assumed to follow: cooperative UAVs their own linear braking (relative motion stays on the
    # relative stop segment), static objects nothing, mobile NCFOs their constant velocity.
    rel_p = pos - obj_pos
    rel_v = vel - obj_vel * (mobile | cooperative)[:, None]
    closest = segment_closest_to_origin(rel_p, rel_p + config.t_stop * rel_v)  # of the relative stop segment
    dist = np.sqrt((closest * closest).sum(1))
    n = closest / np.maximum(dist, 1e-9)[:, None]
    degenerate = dist <= 1e-9
    if degenerate.any():  # the segment passes through the object: away from it, else a fixed direction
        gap = np.sqrt((rel_p * rel_p).sum(1))
        n[degenerate] = np.where(
            (gap > 1e-9)[:, None], rel_p / np.maximum(gap, 1e-9)[:, None], np.array([1.0, 0.0, 0.0])
        )[degenerate]
    # One row per point of the next state (next position, next stop point: coefficient c of a, time t):
    # the relative point under the pair's backup, q = rel_p + rel_v t - c kappa w (w: the UAV's own
    # velocity for a mobile NCFO, else rel_v), and the UAV's deviation delta = a + kappa v covers
    # ``share`` of the remaining margin:  -c n . a <= share (n . q - d) + c kappa n . v.
    c = np.array(config.point_coefficients)[:, None]  # (2, 1)
    t = np.array([dt, dt + config.t_stop])[:, None]  # (2, 1)
    n_rel_v, n_vel = (n * rel_v).sum(1), n @ vel
    n_w = np.where(mobile, n_vel, n_rel_v)
    h = share * ((n * rel_p).sum(1) + t * n_rel_v - c * kappa * n_w - d) + c * kappa * n_vel  # (2, K)
    g = (-c[:, :, None] * n[None]).reshape(-1, 3)  # (2K, 3)
    return g, h.reshape(-1), np.concatenate([mobile, mobile])
