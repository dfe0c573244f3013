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
p + v dt / 2 (both on the current stop segment) and p+, so they are in P as well - no tunnelling.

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

from corridor_safe.geometry import PARAM_END, TORUS, RouteArrays, rotate_into, span_and_wall
from corridor_safe.kinematics import dot3, norm3
from corridor_safe.scenario import DEFAULT_SCENARIO, Scenario

__all__ = ["ShieldConfig", "mobile_flags", "ball_polytope", "stop_segment", "segment_closest_to_origin", "corridor_rows",
           "object_rows", "prune_redundant"]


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
    wall_margin: float = 0.1            # m kept from the tube wall
    collision_margin: float = 0.05      # m added to the 0.4 m collision distance
    sensing_guarantee: bool = True      # cap speed so stop segment + D fits in the sensing radius
    sensing_margin: float = 0.1         # m of the sensing radius not relied upon
    accel_faces: int = 14               # inner polytope of the |a| <= a_max ball (14 or 26 faces)
    tube_facets: int = 16               # inscribed polygon of the tube cross-section
    ring_facet_deg: float = 7.5         # half-spacing (deg) of the angular facets bounding a torus ring
    slack_weight: float = 100.0         # cost of the slack on soft rows (1e4 stalls OSQP; same optimum)
    eps: float = 1e-6                   # OSQP absolute and relative tolerance (rows are unit-normalised)
    accept_tol: float = 1e-6            # rows must hold to this (m/s^2) after the solve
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
            reach = (s.sensing_radius - self.sensing_margin - self.collision_distance
                     - 0.5 * s.a_max * s.dt * s.dt)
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
        bound = max(math.sqrt(self.v_cap ** 2 - s.a_max ** 2) - speed, -0.5 * self.accel_offset * s.dt)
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


def prune_redundant(g: np.ndarray, h: np.ndarray, a_reach: float) -> np.ndarray:
    """Mask of rows that some |a| <= a_reach could violate (the others cannot bind)."""
    return norm3(g) * a_reach > h


# --------------------------------------------------------------------------- corridor rows
def _points_and_coeffs(pos, vel, config):
    """Fixed parts q0 (2, 3) and coefficients c (2,) of the next position and next stop point."""
    dt = config.scenario.dt
    c_pos, c_stop = config.point_coefficients
    q0 = np.stack([pos + vel * dt, pos + vel * (dt + config.t_stop)])
    return q0, np.array([c_pos, c_stop])


@functools.lru_cache(maxsize=8)
def _polygon_normals(n: int) -> np.ndarray:
    """Unit outward normals (n, 2) of the regular n-gon's facets (read-only, cached)."""
    ang = 2.0 * np.pi * (np.arange(n) + 0.5) / n
    normals = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    normals.flags.writeable = False
    return normals


def _cylinder_rows(q0, c, origin, rot, config):
    """Rows keeping points q0 + c a inside the infinite tube of a cylinder (inscribed polygon)."""
    n2 = _polygon_normals(config.tube_facets)
    normals = n2 @ rot[:, :2].T  # lateral facet normals, global (F, 3)
    bound = config.tube_inner_radius * math.cos(math.pi / config.tube_facets)
    g = (c[:, None, None] * normals[None]).reshape(-1, 3)
    h = (bound - (q0 - origin) @ normals.T).reshape(-1)
    return g, h


_SEGMENT_FRACTIONS = np.linspace(0.0, 1.0, 9)  # where the inner-half cones are probed along the stop segment


def _torus_rows(q0, c, origin, rot, major_radius, angle, segment, config):
    """Rows keeping points q0 + c a inside a convex subset of a torus and its straight continuations.

    Cross-section: the inscribed polygon of the tube disc in (s, z), s = rho - R, with facets
    alpha s + beta z <= b.
    * alpha > 0 (outer half): rho is bounded above by w_k . x / cos(psi) over angular facets w_k at most
      2 psi apart covering the arc [start, end]; the facets at both ends are the tangent lines there, so
      the set also holds the straight tubes continuing the arc at both ends (the neighbouring cylinders).
    * alpha < 0 (inner half): each facet excludes a cone around the ring axis, rho < c0 + k z; the row is
      the cone's tangent plane along the meridian of the current stop ``segment`` closest to the cone
      (a plane that never admits a point of the cone, wherever it is taken).
    """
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
    rel = q0 - origin                                              # (2, 3)
    z0 = rel @ ez
    gs, hs = [], []
    # Outer half: al * (w . (q0 + c a) / cos(psi) - R) + be * ez . (q0 + c a) <= b.
    al, be = alpha[alpha > 0], beta[alpha > 0]
    coef = al[None, :, None] / math.cos(psi) * w[:, None, :] + be[None, :, None] * ez      # (W, F, 3)
    lhs0 = al[None, None, :] * ((rel @ w.T)[:, :, None] / math.cos(psi) - major_radius) \
        + be[None, None, :] * z0[:, None, None]                                           # (2, W, F)
    gs.append((c[:, None, None, None] * coef[None]).reshape(-1, 3))
    hs.append((b - lhs0).reshape(-1))
    # Inner half: cones rho < c0 + k z; meridian u of the segment sample that comes closest to each.
    al, be = alpha[alpha < 0], beta[alpha < 0]
    c0 = major_radius - b / np.abs(al)
    k = be / np.abs(al)
    samples = segment[0] + _SEGMENT_FRACTIONS[:, None] * (segment[1] - segment[0]) - origin  # (9, 3)
    sx, sy, sz = samples @ ex, samples @ ey, samples @ ez
    rho = np.hypot(sx, sy)
    closest = np.argmin(rho[:, None] - k[None, :] * sz[:, None], axis=0)                 # (F,)
    u = (sx[closest, None] * ex + sy[closest, None] * ey) / np.maximum(rho[closest], 1e-9)[:, None]
    normal = u - k[:, None] * ez                                                           # (F, 3)
    # row: -(normal . (q0 + c a)) <= -c0   (relative to the ring centre)
    gs.append((-c[:, None, None] * normal[None]).reshape(-1, 3))
    hs.append((rel @ normal.T - c0[None, :]).reshape(-1))
    return np.concatenate(gs), np.concatenate(hs)


def corridor_rows(pos, vel, ra: RouteArrays, env: int, corridor: int, config: ShieldConfig):
    """Rows keeping the next position and next stop point inside the route (global frame).

    The convex set is the intersection of the convex approximations of every corridor the next stop
    segment may reach (a cylinder: its infinite tube; a torus: see :func:`_torus_rows`), and the current
    corridor's start plane (never back out).  Returns (g (n, 3), h (n,), spanned corridor indices).
    """
    q0, c = _points_and_coeffs(pos, vel, config)
    segment = np.stack(stop_segment(pos, vel, config))
    dilation = c[1] * config.scenario.a_max  # how far one step can move the stop point
    n_corr = int(ra.n_corridors[env])
    spanned = [corridor]
    beyond_last = False  # the next stop segment may pass the final end plane
    while True:
        k = spanned[-1]
        local = rotate_into(segment - ra.origin[env, k], ra.rotation[env, k])
        progress, span, _ = span_and_wall(local, ra.kind[env, k], ra.length[env, k], ra.major_radius[env, k],
                                          ra.angle[env, k], ra.tube_radius[env, k])
        # Arc length grows faster than distance on the inner side of a torus: scale the dilation.
        stretch = 1.0
        if ra.kind[env, k] == TORUS:
            stretch = float(ra.major_radius[env, k] / (ra.major_radius[env, k] - ra.tube_radius[env, k]))
        if np.max(progress) + dilation * stretch <= span[0]:
            break
        if k + 1 == n_corr:
            beyond_last = True
            break
        spanned.append(k + 1)
    gs, hs = [], []
    for k in spanned:
        origin, rot = ra.origin[env, k], ra.rotation[env, k]
        if ra.kind[env, k] == TORUS:
            g, h = _torus_rows(q0, c, origin, rot, float(ra.major_radius[env, k]), float(ra.angle[env, k]),
                               segment, config)
        else:
            g, h = _cylinder_rows(q0, c, origin, rot, config)
        gs.append(g)
        hs.append(h)
    last = n_corr - 1
    if beyond_last and ra.kind[env, last] == TORUS:
        # Past the final end plane the UAV has arrived; the set continues as the straight tube there
        # (the torus rows alone would also admit the ring curving on beyond its end).
        rot = ra.rotation[env, last]
        straight = np.column_stack([rot[:, 1], rot[:, 2], -rot[:, 0]])  # radial, ring axis, end tangent
        g, h = _cylinder_rows(q0, c, ra.params[env, last, PARAM_END], straight, config)
        gs.append(g)
        hs.append(h)
    # Start plane of the current corridor: t_s . (q - start_centre) >= 0.
    start_center, start_tangent = _start_plane(ra, env, corridor)
    gs.append(-c[:, None] * start_tangent[None])
    hs.append((q0 - start_center) @ start_tangent)
    # Near a junction the next velocity may not point back across it (t_j . v+ >= 0): a UAV handed over
    # to the next corridor then never backs out through that corridor's start plane.
    dt = config.scenario.dt
    for k in spanned[1:]:
        _, tangent = _start_plane(ra, env, k)
        gs.append(-dt * tangent[None])
        hs.append(np.array([tangent @ vel]))
    return np.concatenate(gs), np.concatenate(hs), spanned


def _start_plane(ra: RouteArrays, env: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Centre and unit flight tangent of the start plane of corridor k (global)."""
    rot, origin = ra.rotation[env, k], ra.origin[env, k]
    if ra.kind[env, k] == TORUS:
        a0 = 0.5 * math.pi - float(ra.angle[env, k])
        big_r = float(ra.major_radius[env, k])
        centre = origin + rot @ np.array([big_r * math.cos(a0), big_r * math.sin(a0), 0.0])
        tangent = rot @ np.array([-math.sin(a0), math.cos(a0), 0.0])
    else:
        centre = origin - 0.5 * float(ra.length[env, k]) * rot[:, 2]
        tangent = rot[:, 2]
    return centre, tangent


# --------------------------------------------------------------------------- object rows
def object_rows(pos, vel, obj_pos, obj_vel, cooperative, mobile, config: ShieldConfig):
    """Rows for sensed objects (K, 3) arrays; ``cooperative`` (K,) UAVs running the same shield,
    ``mobile`` (K,) non-cooperative objects that move (soft rows).  Static: neither flag.

    Returns (g (2K, 3), h (2K,), soft (2K,) bool, margin_now (K,)) where ``margin_now`` is the distance
    of the current relative stop segment from the D-ball (< 0: the state is not safe w.r.t. that object).
    """
    d = config.collision_distance
    dt = config.scenario.dt
    kappa = config.kappa
    share = np.where(cooperative, 0.5, 1.0)
    # Objects assumed to follow: cooperative UAVs their own linear braking (relative motion stays on the
    # relative stop segment), static objects nothing, mobile NCFOs their constant velocity.
    rel_p = pos - obj_pos
    rel_v = vel - np.where((mobile | cooperative)[:, None], obj_vel, 0.0)
    closest = segment_closest_to_origin(rel_p, rel_p + config.t_stop * rel_v)
    dist = norm3(closest)
    # Degenerate geometry (segment through the object, or the object on the UAV): a fixed direction.
    gap = norm3(rel_p)
    fallback = np.where((gap > 1e-9)[:, None], rel_p / np.maximum(gap, 1e-9)[:, None], np.array([1.0, 0.0, 0.0]))
    n = np.where((dist > 1e-9)[:, None], closest / np.maximum(dist, 1e-9)[:, None], fallback)
    margin_now = dist - d
    # One row per point of the next state (next position, next stop point: coefficient c of a, time t):
    # the relative point under the pair's backup, q = rel_p + rel_v t - c kappa w (w: the UAV's own
    # velocity for a mobile NCFO, else rel_v), and the UAV's deviation delta = a + kappa v covers
    # ``share`` of the remaining margin:  -c n . a <= share (n . q - d) + c kappa n . v.
    c = np.array(config.point_coefficients)[:, None]         # (2, 1)
    t = np.array([dt, dt + config.t_stop])[:, None]           # (2, 1)
    n_w = dot3(n, np.where(mobile[:, None], vel, rel_v))
    h = share * (dot3(n, rel_p) + t * dot3(n, rel_v) - c * kappa * n_w - d) + c * kappa * (n @ vel)  # (2, K)
    g = (-c[:, :, None] * n[None]).transpose(1, 0, 2).reshape(-1, 3)                            # (2K, 3)
    h = h.T.reshape(-1)
    soft = np.repeat(mobile, 2)
    return g, h, soft, margin_now
