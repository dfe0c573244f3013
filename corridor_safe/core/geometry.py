"""Corridor geometry: truncated cylinders, partial tori and routes (paper section III-B/C).

Frames. Every corridor owns a rigid transform from the global frame to its *standard local frame*
(paper Eq. 2-3):

* cylinder: anchor (the cylinder's centre) at the origin, axis along +z, so the tube spans
  z in [-l/2, l/2] and flight runs from the start plane z = -l/2 to the end plane z = +l/2;
* torus: anchor (the centre of the ring) at the origin, ring axis along +z, end-plane centre on +y;
  the arc spans polar angle [pi/2 - mu, pi/2] and is flown counter-clockwise about +z.

The roll of a cylinder's frame about its axis is not fixed by the paper's four parameters; it is set by
``roll`` (a vector whose component perpendicular to the axis becomes local +x).  Routes choose it
intrinsically (toward the bend of the adjacent torus), so a route's local observations do not depend on
where or how the route sits in space.

All vectorised functions accept points of shape (..., 3) and broadcast corridor parameters.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .kinematics import cross3
from .scenario import DEFAULT_SCENARIO, Scenario

GEOMETRY_TOL = 1e-9  # m: tolerance on plane and wall tests (release spots lie exactly on a plane)

__all__ = [
    "CYLINDER",
    "TORUS",
    "RigidTransform",
    "LocalMetrics",
    "local_metrics",
    "span_and_wall",
    "within_span",
    "within_wall",
    "inside_corridor",
    "Cylinder",
    "Torus",
    "Route",
    "HANDOVER_LOOKAHEAD",
    "route_membership",
    "PATTERNS_TRAINING",
    "PATTERNS_EVALUATION",
]

CYLINDER = 0
TORUS = 1

PATTERNS_TRAINING = ("ttctt", "tcttc", "cttct")
PATTERNS_EVALUATION = ("cttcttc", "cttcttcttc", "cttctcttc")

_PERPENDICULAR_TOL = 1e-6
HANDOVER_LOOKAHEAD = 3  # corridors a point is tested against: its current one and the two after it
_AXES = np.eye(3)


# --------------------------------------------------------------------------- validation helpers
def _norm(v: np.ndarray) -> float:
    """Euclidean norm of one 3-vector: np.linalg.norm (sqrt of the dot product) without its overhead."""
    return math.sqrt(v.dot(v))


def _finite_vector(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,):
        raise ValueError(f"{name} must be a 3-vector, got shape {arr.shape}")
    if not all(map(math.isfinite, arr.tolist())):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _unit_vector(name: str, value) -> np.ndarray:
    arr = _finite_vector(name, value)
    norm = _norm(arr)
    if norm < 1e-12:
        raise ValueError(f"{name} must be a non-zero vector (it defines a direction), got {arr.tolist()}")
    return arr / norm


def _positive(name: str, value) -> float:
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if x <= 0.0:
        raise ValueError(f"{name} must be positive, got {value!r}")
    return x


def _any_perpendicular(axis: np.ndarray) -> np.ndarray:
    """A deterministic unit vector perpendicular to ``axis`` (unit)."""
    helper = _AXES[int(np.argmin(np.abs(axis)))]
    perp = helper - axis * float(helper @ axis)
    return perp / _norm(perp)


# --------------------------------------------------------------------------- rigid transforms
@dataclass(frozen=True)
class RigidTransform:
    """Global -> local rigid transform ``x_local = R^T (x_global - origin)``.

    ``rotation`` has the local axes as its columns, expressed in the global frame (det +1).
    """

    rotation: np.ndarray  # (3, 3)
    origin: np.ndarray  # (3,)

    @classmethod
    def from_axes(cls, origin, x_axis, y_axis, z_axis) -> RigidTransform:
        rot = np.array([x_axis, y_axis, z_axis], dtype=float).T.copy()  # axes as columns
        return cls(rotation=rot, origin=np.asarray(origin, dtype=float))

    @property
    def matrix(self) -> np.ndarray:
        """Homogeneous 4x4 matrix of the global -> local map."""
        m = np.eye(4)
        m[:3, :3] = self.rotation.T
        m[:3, 3] = -self.rotation.T @ self.origin
        return m

    def apply(self, points) -> np.ndarray:
        """Global points (..., 3) -> local points."""
        return (np.asarray(points, dtype=float) - self.origin) @ self.rotation

    def apply_vector(self, vectors) -> np.ndarray:
        """Global free vectors (velocities, accelerations) -> local."""
        return np.asarray(vectors, dtype=float) @ self.rotation

    def to_global(self, points) -> np.ndarray:
        return np.asarray(points, dtype=float) @ self.rotation.T + self.origin

    def vector_to_global(self, vectors) -> np.ndarray:
        return np.asarray(vectors, dtype=float) @ self.rotation.T

    def inverse(self) -> RigidTransform:
        """The local -> global map, itself written as a global -> local transform of the inverse frame."""
        rot_inv = self.rotation.T
        return RigidTransform(rotation=rot_inv, origin=-self.origin @ self.rotation)


# --------------------------------------------------------------------------- the shared kernel
class LocalMetrics(NamedTuple):
    """Per-point quantities in a corridor's standard local frame (all metres unless noted).

    wall_distance:   tube radius minus distance to the centre line (> 0 inside the tube wall).
    start_distance:  signed distance past the start plane (> 0 on the corridor side).
    end_distance:    signed distance before the end plane (> 0 before it, < 0 once passed).
    progress:        arc length along the centre line from the start plane (unclipped for cylinders;
                     for tori R * psi with psi the polar angle from the start plane, wrapped around the arc).
    span_length:     centre-line length of the corridor (progress runs from 0 to span_length).
    closest_point:   closest centre-line point (local frame).
    tangent:         unit centre-line tangent at that point (local frame).
    curvature:       1/R on tori, 0 on cylinders (1/m).
    radial_offset:   offset from the centre line (local frame), perpendicular to the tangent.
    """

    wall_distance: np.ndarray
    start_distance: np.ndarray
    end_distance: np.ndarray
    progress: np.ndarray
    span_length: np.ndarray
    closest_point: np.ndarray
    tangent: np.ndarray
    curvature: np.ndarray
    radial_offset: np.ndarray

    def within_span(self, tol: float = 0.0) -> np.ndarray:
        """:func:`within_span` of these points, within ``tol`` metres."""
        return within_span(self.progress, self.span_length, tol)

    def inside(self, tol: float = 0.0) -> np.ndarray:
        """:func:`inside_corridor` of these points, within ``tol`` metres."""
        return inside_corridor(self.progress, self.span_length, self.wall_distance, tol)

    def passed_end(self) -> np.ndarray:
        """Beyond the end plane along the centre line (hand-over to the next corridor)."""
        return self.progress > self.span_length


def rotate_into(vectors, rotation):
    """``vectors @ rotation`` for batched 3x3 rotations: (..., n, 3) or (..., 3) with (..., 3, 3)."""
    v = np.asarray(vectors, dtype=float)
    r = np.asarray(rotation, dtype=float)
    if v.ndim == r.ndim:  # (..., n, 3) against (..., 3, 3)
        return np.matmul(v, r)
    return np.matmul(v[..., None, :], r)[..., 0, :]


def _torus_polar(x, y, mu):
    """Polar angle psi from the start plane (rad), wrapped to [mu/2 - pi, mu/2 + pi)."""
    alpha0 = 0.5 * np.pi - mu
    return np.mod(np.arctan2(y, x) - alpha0 - 0.5 * mu + np.pi, 2.0 * np.pi) - np.pi + 0.5 * mu


def _torus_span(x, y, z, rho, big_r, mu):
    """(progress, span length, centre-line distance) by the torus formulas."""
    return big_r * _torus_polar(x, y, mu), big_r * mu, np.hypot(rho - big_r, z)


def _cylinder_span(z, rho, length):
    """(progress, span length, centre-line distance) by the cylinder formulas."""
    return z + 0.5 * np.asarray(length), length, rho


def span_and_wall(x, y, z, kind, length, major_radius, angle, tube_radius):
    """The membership quantities of local-frame points: ``(progress, span_length, wall_distance)`` in m.

    ``x, y, z`` are the point coordinates in the corridor's standard local frame as separate arrays (...)
    (contiguous ones keep numpy's loops fast); the corridor parameters (see :func:`local_metrics`) are
    scalars (one corridor: plain branching, the span length a scalar) or arrays broadcasting against the
    points (a batch of corridors, mixed kinds allowed: only the formulas of the kinds present run).
    ``span_length`` has the shape of the parameters.  Test membership with :func:`inside_corridor`.
    """
    rho = np.hypot(x, y)
    if np.ndim(kind) == 0:
        progress, span, centre_distance = (
            _torus_span(x, y, z, rho, major_radius, angle)
            if kind == TORUS
            else _cylinder_span(z, rho, length)
        )
        return progress, span, tube_radius - centre_distance
    is_torus = np.asarray(kind) == TORUS
    has_torus, has_cylinder = bool(is_torus.any()), not bool(is_torus.all())
    if has_torus:  # (1.0 on cylinder rows avoids 0-division)
        torus = _torus_span(
            x, y, z, rho, np.where(is_torus, major_radius, 1.0), np.where(is_torus, angle, 1.0)
        )
    if has_cylinder or not has_torus:  # (an empty batch takes the cylinder formulas)
        cylinder = _cylinder_span(z, rho, length)
    if not has_torus:
        progress, span, centre_distance = cylinder
    elif not has_cylinder:
        progress, span, centre_distance = torus
    else:
        progress, span, centre_distance = (np.where(is_torus, t, c) for t, c in zip(torus, cylinder))
    return progress, span, tube_radius - centre_distance


def within_span(progress, span_length, tol: float = GEOMETRY_TOL) -> np.ndarray:
    """Between the start and the end plane (paper Eq. 4 first row / Eq. 6 second row), within ``tol`` m:
    ``-tol <= progress <= span_length + tol`` (progress and span length in m, from :func:`span_and_wall`)."""
    return (progress >= -tol) & (progress <= span_length + tol)


def within_wall(wall_distance, tol: float = GEOMETRY_TOL) -> np.ndarray:
    """Inside the tube wall within ``tol`` m: ``wall_distance >= -tol`` (m, positive inside)."""
    return wall_distance >= -tol


def inside_corridor(progress, span_length, wall_distance, tol: float = GEOMETRY_TOL) -> np.ndarray:
    """Corridor membership (paper Eq. 4 / Eq. 6; the boundary counts as inside), within ``tol`` m, from the
    quantities of :func:`span_and_wall`."""
    return within_span(progress, span_length, tol) & within_wall(wall_distance, tol)


def centerline_local(s, kind, length, major_radius, angle) -> tuple[np.ndarray, np.ndarray]:
    """Centre-line point and unit tangent in the local frame at arc length ``s`` from the start plane."""
    s = np.asarray(s, dtype=float)
    is_torus = np.asarray(kind) == TORUS
    big_r = np.where(is_torus, major_radius, 1.0)
    polar = 0.5 * np.pi - np.where(is_torus, angle, 0.0) + s / big_r
    cos_p, sin_p, zeros = np.cos(polar), np.sin(polar), np.zeros_like(s)
    point = np.where(
        is_torus[..., None],
        np.stack([big_r * cos_p, big_r * sin_p, zeros], axis=-1),
        np.stack([zeros, zeros, s - 0.5 * np.asarray(length)], axis=-1),
    )
    tangent = np.where(
        is_torus[..., None],
        np.stack([-sin_p, cos_p, zeros], axis=-1),
        np.stack([zeros, zeros, zeros + 1.0], axis=-1),
    )
    return point, tangent


def local_metrics(p_local, kind, length, major_radius, angle, tube_radius) -> LocalMetrics:
    """Evaluate corridor quantities for local-frame points; parameters broadcast against p[..., 0].

    ``length`` is the cylinder's full length (ignored for tori); ``major_radius`` and ``angle`` (rad) are
    the torus's ring radius and arc angle (ignored for cylinders).  Mixed kinds are evaluated with both
    formulas and selected, so one call serves a whole batch of heterogeneous corridors.
    """
    p = np.asarray(p_local, dtype=float)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    is_torus = np.asarray(kind) == TORUS
    half = 0.5 * np.asarray(length, dtype=float)
    big_r = np.where(is_torus, major_radius, 1.0)
    mu = np.where(is_torus, angle, 1.0)
    progress, span, wall = span_and_wall(x, y, z, kind, length, major_radius, angle, tube_radius)
    span = span + np.zeros_like(x)

    alpha0 = 0.5 * np.pi - mu
    start = np.where(is_torus, x * -np.sin(alpha0) + y * np.cos(alpha0), z + half)
    end = np.where(is_torus, x, half - z)
    ang_c = alpha0 + np.clip(progress / big_r, 0.0, mu)
    cos_c, sin_c = np.cos(ang_c), np.sin(ang_c)
    zeros = np.zeros_like(x)
    cyl_closest = np.stack([zeros, zeros, np.clip(z, -half, half)], axis=-1)
    tor_closest = np.stack([big_r * cos_c, big_r * sin_c, zeros], axis=-1)
    closest = np.where(is_torus[..., None], tor_closest, cyl_closest)
    cyl_tangent = np.stack([zeros, zeros, zeros + 1.0], axis=-1)
    tor_tangent = np.stack([-sin_c, cos_c, zeros], axis=-1)
    tangent = np.where(is_torus[..., None], tor_tangent, cyl_tangent)
    curvature = np.where(is_torus, 1.0 / big_r, 0.0) + zeros
    offset = p - closest
    offset = offset - tangent * (offset * tangent).sum(axis=-1, keepdims=True)
    return LocalMetrics(wall, start, end, progress, span, closest, tangent, curvature, offset)


# --------------------------------------------------------------------------- corridors
class _Corridor:
    kind: int
    frame: RigidTransform
    tube_radius: float

    # Parameters of the shared kernel, for this corridor.
    def _kernel_params(self) -> tuple[int, float, float, float, float]:
        raise NotImplementedError

    @property
    def centerline_length(self) -> float:
        raise NotImplementedError

    def metrics(self, points) -> LocalMetrics:
        """Kernel quantities for global points (local-frame vectors in the result)."""
        return local_metrics(self.frame.apply(points), *self._kernel_params())

    def to_local(self, points) -> np.ndarray:
        return self.frame.apply(points)

    def to_local_vectors(self, vectors) -> np.ndarray:
        return self.frame.apply_vector(vectors)

    def contains(self, points) -> np.ndarray:
        """Eq. 4 (cylinder) / Eq. 6 (torus) for global points (..., 3) -> bool (...)."""
        return self.metrics(points).inside()

    def wall_distance(self, points) -> np.ndarray:
        """Signed distance to the tube wall (m), positive inside."""
        return self.metrics(points).wall_distance

    def start_plane_distance(self, points) -> np.ndarray:
        return self.metrics(points).start_distance

    def end_plane_distance(self, points) -> np.ndarray:
        return self.metrics(points).end_distance

    def closest_centerline_point(self, points) -> np.ndarray:
        """Closest centre-line point, global frame."""
        return self.frame.to_global(self.metrics(points).closest_point)

    def centerline_tangent(self, points) -> np.ndarray:
        """Unit flight-direction tangent at the closest centre-line point, global frame."""
        return self.frame.vector_to_global(self.metrics(points).tangent)

    def curvature(self, points) -> np.ndarray:
        return self.metrics(points).curvature

    def remaining_length(self, points) -> np.ndarray:
        """Centre-line arc length from the point's projection to this corridor's end plane (>= 0)."""
        m = self.metrics(points)
        return np.clip(self.centerline_length - m.progress, 0.0, self.centerline_length)

    def point_at(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Centre-line point and unit tangent (global) at arc length ``s`` (m) from the start plane."""
        kind, length, major, angle, _ = self._kernel_params()
        point, tangent = centerline_local(s, kind, length, major, angle)
        return self.frame.to_global(point), self.frame.vector_to_global(tangent)

    def start_plane_basis(self) -> np.ndarray:
        """Two orthonormal global vectors spanning the start plane, (2, 3): local x and y for cylinders,
        outward radial and ring axis for tori."""
        raise NotImplementedError

    @property
    def start_center(self) -> np.ndarray:
        raise NotImplementedError

    @property
    def end_center(self) -> np.ndarray:
        raise NotImplementedError

    @property
    def start_tangent(self) -> np.ndarray:
        raise NotImplementedError

    @property
    def end_tangent(self) -> np.ndarray:
        raise NotImplementedError


class Cylinder(_Corridor):
    """Truncated cylinder (horizontal lane): anchor = centre, unit orientation = flight direction,
    full length ``length`` (Eq. 4 uses l/2 on each side of the anchor), tube ``radius``."""

    kind = CYLINDER

    def __init__(
        self, anchor, orientation, length: float, radius: float = DEFAULT_SCENARIO.tube_radius, roll=None
    ):
        self._set(
            _finite_vector("anchor", anchor),
            _unit_vector("orientation", orientation),
            _positive("length", length),
            _positive("radius", radius),
            None if roll is None else _finite_vector("roll", roll),
        )

    @classmethod
    def _generated(
        cls,
        anchor: np.ndarray,
        orientation: np.ndarray,
        length: float,
        radius: float,
        roll: np.ndarray | None,
    ) -> Cylinder:
        """The constructor without its input checks, for parameters valid by construction (Route.generate)."""
        cylinder = cls.__new__(cls)
        cylinder._set(anchor, orientation / _norm(orientation), length, radius, roll)
        return cylinder

    def _set(self, anchor, orientation, length, radius, roll) -> None:
        self.anchor, self.orientation, self.length = anchor, orientation, length
        self.radius = self.tube_radius = radius
        if roll is None:
            x_axis = _any_perpendicular(orientation)
        else:
            x_axis = roll - orientation * float(roll @ orientation)
            if _norm(x_axis) < 1e-9:
                raise ValueError("roll must not be parallel to orientation")
            x_axis /= _norm(x_axis)
        y_axis = cross3(orientation, x_axis)
        self.frame = RigidTransform.from_axes(anchor, x_axis, y_axis, orientation)

    def _kernel_params(self):
        return CYLINDER, self.length, 0.0, 0.0, self.radius

    @property
    def centerline_length(self) -> float:
        return self.length

    def start_plane_basis(self):
        return self.frame.rotation[:, :2].T.copy()

    @property
    def start_center(self):
        return self.anchor - 0.5 * self.length * self.orientation

    @property
    def end_center(self):
        return self.anchor + 0.5 * self.length * self.orientation

    @property
    def start_tangent(self):
        return self.orientation

    @property
    def end_tangent(self):
        return self.orientation

    def __repr__(self) -> str:
        return (
            f"Cylinder(anchor={self.anchor.round(3).tolist()}, orientation="
            f"{self.orientation.round(4).tolist()}, length={self.length:.3f}, radius={self.radius})"
        )


class Torus(_Corridor):
    """Partial torus (on-off ramp): anchor = ring centre, unit orientation = ring axis (flight runs
    counter-clockwise about it), tube ``radius``, ``end_center`` of the end plane and arc ``angle`` (rad)."""

    kind = TORUS

    def __init__(self, anchor, orientation, radius: float, end_center, angle: float):
        anchor = _finite_vector("anchor", anchor)
        orientation = _unit_vector("orientation", orientation)
        radius = _positive("radius", radius)
        end_center = _finite_vector("end_center", end_center)
        angle = float(angle)
        if not math.isfinite(angle) or not (0.0 < angle < 2.0 * math.pi):
            raise ValueError(f"angle must lie in (0, 2*pi) rad, got {angle!r}")
        radial = end_center - anchor
        major_radius = _norm(radial)
        if major_radius <= 0.0:
            raise ValueError("end_center must differ from anchor (the ring radius would be zero)")
        if abs(float(radial @ orientation)) > _PERPENDICULAR_TOL * max(1.0, major_radius):
            raise ValueError("end_center - anchor must be perpendicular to orientation (the ring axis)")
        if radius >= major_radius:
            raise ValueError(
                f"radius ({radius}) must be smaller than the ring radius "
                f"|end_center - anchor| = {major_radius:.3f}"
            )
        self._set(anchor, orientation, radius, end_center, angle)

    @classmethod
    def _generated(
        cls, anchor: np.ndarray, orientation: np.ndarray, radius: float, end_center: np.ndarray, angle: float
    ) -> Torus:
        """The constructor without its input checks, for parameters valid by construction (Route.generate)."""
        torus = cls.__new__(cls)
        torus._set(anchor, orientation / _norm(orientation), radius, end_center, angle)
        return torus

    def _set(self, anchor, orientation, radius, end_center, angle) -> None:
        self.anchor, self.orientation, self.end_center_, self.angle = anchor, orientation, end_center, angle
        self.radius = self.tube_radius = radius
        radial = end_center - anchor
        self.major_radius = _norm(radial)
        y_axis = radial / self.major_radius
        x_axis = cross3(y_axis, orientation)
        self.frame = RigidTransform.from_axes(anchor, x_axis, y_axis, orientation)

    def _kernel_params(self):
        return TORUS, 0.0, self.major_radius, self.angle, self.radius

    @property
    def centerline_length(self) -> float:
        return self.major_radius * self.angle

    def _ring_point(self, polar: float) -> np.ndarray:
        return self.frame.to_global(self.major_radius * np.array([math.cos(polar), math.sin(polar), 0.0]))

    def _ring_tangent(self, polar: float) -> np.ndarray:
        return self.frame.vector_to_global(np.array([-math.sin(polar), math.cos(polar), 0.0]))

    def start_plane_basis(self):
        polar = 0.5 * math.pi - self.angle
        radial = self.frame.vector_to_global(np.array([math.cos(polar), math.sin(polar), 0.0]))
        return np.stack([radial, self.orientation])

    @property
    def start_center(self):
        return self._ring_point(0.5 * math.pi - self.angle)

    @property
    def end_center(self):
        return self.end_center_

    @property
    def start_tangent(self):
        return self._ring_tangent(0.5 * math.pi - self.angle)

    @property
    def end_tangent(self):
        return self._ring_tangent(0.5 * math.pi)

    def __repr__(self) -> str:
        return (
            f"Torus(anchor={self.anchor.round(3).tolist()}, "
            f"orientation={self.orientation.round(4).tolist()}, "
            f"radius={self.radius}, R={self.major_radius:.3f}, angle={self.angle:.4f})"
        )


Corridor = Cylinder | Torus


# --------------------------------------------------------------------------- routes
def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / _norm(v)


class Route:
    """An ordered list of corridors joined end plane to start plane with a continuous tangent."""

    JUNCTION_TOL = 1e-6

    def __init__(self, corridors: Sequence[Corridor]):
        if len(corridors) == 0:
            raise ValueError("corridors must not be empty")
        for k in range(len(corridors) - 1):
            a, b = corridors[k], corridors[k + 1]
            gap = _norm(a.end_center - b.start_center)
            bend = _norm(a.end_tangent - b.start_tangent)
            if not (gap <= self.JUNCTION_TOL * 10 and bend <= self.JUNCTION_TOL * 10):  # NaN fails too
                raise ValueError(
                    f"corridors {k} and {k + 1} do not join: end/start centres {gap:.3g} m "
                    f"apart, tangents differ by {bend:.3g}"
                )
        self._set_corridors(corridors)

    @classmethod
    def _joined(cls, corridors: Sequence[Corridor]) -> Route:
        """A route of corridors that join by construction (:meth:`generate`), without the junction checks."""
        route = cls.__new__(cls)
        route._set_corridors(corridors)
        return route

    def _set_corridors(self, corridors: Sequence[Corridor]) -> None:
        self.corridors = list(corridors)
        lengths = np.array([c.centerline_length for c in self.corridors])
        # Centre-line length still ahead after the end of corridor k, and where each corridor starts.
        self.lengths_after = np.concatenate([np.cumsum(lengths[::-1])[::-1][1:], [0.0]])
        self.starts = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
        self._lengths = lengths
        params = np.array([c._kernel_params()[:4] for c in self.corridors])
        self._stacked = (
            params[:, 0].astype(int),
            params[:, 1],
            params[:, 2],
            params[:, 3],
            np.array([c.frame.origin for c in self.corridors]),
            np.array([c.frame.rotation for c in self.corridors]),
        )

    def __len__(self) -> int:
        return len(self.corridors)

    def __getitem__(self, k: int) -> Corridor:
        return self.corridors[k]

    @property
    def pattern(self) -> str:
        return "".join("t" if c.kind == TORUS else "c" for c in self.corridors)

    @property
    def total_length(self) -> float:
        return float(self.lengths_after[0] + self.corridors[0].centerline_length)

    def remaining_length(self, points, index: int) -> np.ndarray:
        """Centre-line arc length from the point (in corridor ``index``) to the route's end (m)."""
        return self.corridors[index].remaining_length(points) + self.lengths_after[index]

    def point_at(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Centre-line points and tangents (global, (..., 3)) at arc lengths ``s`` (...) from the route's
        start; clipped to the route."""
        s = np.asarray(s, dtype=float)
        flat = np.clip(s.reshape(-1), 0.0, self.total_length)
        k = np.clip(np.searchsorted(self.starts, flat, side="right") - 1, 0, len(self) - 1)
        kind, length, major, angle, origin, rot = self._stacked
        along = np.clip(flat - self.starts[k], 0.0, self._lengths[k])
        p_local, t_local = centerline_local(along, kind[k], length[k], major[k], angle[k])
        points = np.matmul(rot[k], p_local[:, :, None])[:, :, 0] + origin[k]
        tangents = np.matmul(rot[k], t_local[:, :, None])[:, :, 0]
        return points.reshape(s.shape + (3,)), tangents.reshape(s.shape + (3,))

    @classmethod
    def generate(
        cls,
        pattern: str,
        zeta: float = 1.0,
        rng: np.random.Generator | int | None = None,
        scenario: Scenario = DEFAULT_SCENARIO,
        start=None,
        direction=None,
    ) -> Route:
        """Random route of the given type string (e.g. ``"cttcttc"``) at curriculum complexity ``zeta``.

        Cylinder length ~ U(l_min, l_min + delta_l * zeta); torus angle ~ (pi/2) U(max(0.1, zeta - 0.1),
        zeta + 0.1); torus ring radius ~ U(5, 10) m, shared by consecutive tori; bend directions uniform
        about the tangent; start point and direction random unless given.
        """
        if not pattern or set(pattern) - {"c", "t"}:
            raise ValueError(f"pattern must be a non-empty string of 'c' and 't', got {pattern!r}")
        zeta = float(zeta)
        if not (math.isfinite(zeta) and 0.0 < zeta <= 1.0 + 1e-9):
            raise ValueError(f"zeta must lie in (0, 1], got {zeta!r}")
        rng = np.random.default_rng(rng)
        s = scenario
        pos = rng.uniform(-50.0, 50.0, size=3) if start is None else _finite_vector("start", start)
        tangent = _random_unit(rng) if direction is None else _unit_vector("direction", direction)

        specs = []  # first pass: (kind, params) so cylinders can take their roll from a neighbouring torus
        major = None
        for ch in pattern:
            if ch == "c":
                specs.append(("c", s.cylinder_min_length + rng.uniform(0.0, s.cylinder_length_span * zeta)))
                major = None
            else:
                if major is None:
                    major = rng.uniform(*s.torus_major_radius_range)
                mu = 0.5 * math.pi * rng.uniform(max(0.1, zeta - 0.1), zeta + 0.1)
                specs.append(("t", (major, mu, rng.uniform(0.0, 2.0 * math.pi))))

        corridors: list = []
        pending_cylinders: list[tuple[int, float, np.ndarray, np.ndarray]] = []
        last_torus_bend = None
        for k, (ch, param) in enumerate(specs):
            if ch == "c":
                length = param
                pending_cylinders.append((k, length, pos.copy(), tangent.copy()))
                corridors.append(None)
                pos = pos + tangent * length
                continue
            major, mu, phase = param
            base = _any_perpendicular(tangent)
            bend = base * math.cos(phase) + cross3(tangent, base) * math.sin(phase)  # toward the ring centre
            centre = pos + major * bend
            axis = cross3(tangent, bend)
            radial_end = -bend * math.cos(mu) + tangent * math.sin(mu)
            end = centre + major * radial_end
            new_tangent = tangent * math.cos(mu) + bend * math.sin(mu)
            corridors.append(Torus._generated(centre, axis, s.tube_radius, end, mu))
            # Cylinders waiting for a roll take this torus's bend at its start (cylinder just before it).
            for kc, length, p0, t0 in pending_cylinders:
                roll = bend if kc == k - 1 else (last_torus_bend if last_torus_bend is not None else bend)
                corridors[kc] = Cylinder._generated(p0 + t0 * 0.5 * length, t0, length, s.tube_radius, roll)
            pending_cylinders = []
            pos, tangent = end, new_tangent
            last_torus_bend = (centre - end) / major  # bend at the torus's end, perpendicular to its tangent
        for kc, length, p0, t0 in pending_cylinders:
            roll = last_torus_bend if last_torus_bend is not None else None
            corridors[kc] = Cylinder._generated(p0 + t0 * 0.5 * length, t0, length, s.tube_radius, roll)
        return cls._joined(corridors)

    def __repr__(self) -> str:
        return f"Route({self.pattern!r}, length={self.total_length:.1f} m)"


# --------------------------------------------------------------------------- batched routes
@dataclass
class RouteArrays:
    """Routes of E environments padded to K corridors, for vectorised simulation.

    Padding rows (k >= n_corridors[e]) carry ``kind = -1`` and identity frames.
    """

    kind: np.ndarray  # (E, K) int8: CYLINDER, TORUS or -1
    origin: np.ndarray  # (E, K, 3) local-frame origin in global coordinates
    rotation: np.ndarray  # (E, K, 3, 3) local axes as columns
    length: np.ndarray  # (E, K) cylinder full length (0 for tori)
    major_radius: np.ndarray  # (E, K) torus ring radius (0 for cylinders)
    angle: np.ndarray  # (E, K) torus arc angle (0 for cylinders)
    tube_radius: np.ndarray  # (E, K)
    centerline_length: np.ndarray  # (E, K)
    lengths_after: np.ndarray  # (E, K) centre-line length after corridor k to the route end
    n_corridors: np.ndarray  # (E,)
    params: np.ndarray  # (E, K, CORRIDOR_PARAMS) global-frame parameter rows (see corridor_params)

    @classmethod
    def stack(cls, routes: Sequence[Route], k_max: int | None = None) -> RouteArrays:
        e = len(routes)
        k = max(len(r) for r in routes) if k_max is None else k_max
        out = cls.empty(e, k)
        for i, r in enumerate(routes):
            out.set_route(i, r)
        return out

    @classmethod
    def empty(cls, e: int, k: int) -> RouteArrays:
        rot = np.broadcast_to(np.eye(3), (e, k, 3, 3)).copy()
        z = np.zeros((e, k))
        return cls(
            np.full((e, k), -1, np.int8),
            np.zeros((e, k, 3)),
            rot,
            z.copy(),
            z.copy(),
            z.copy(),
            np.ones((e, k)),
            z.copy(),
            z.copy(),
            np.zeros(e, np.int64),
            np.zeros((e, k, CORRIDOR_PARAMS)),
        )

    def set_route(self, i: int, route: Route) -> None:
        n = len(route)
        if n > self.kind.shape[1]:
            raise ValueError(f"route has {n} corridors, more than the {self.kind.shape[1]} allocated")
        kind, length, major, angle, origin, rotation = route._stacked
        self.kind[i] = -1
        self.kind[i, :n] = kind
        self.rotation[i] = np.eye(3)
        self.rotation[i, :n] = rotation
        self.origin[i] = 0.0
        self.origin[i, :n] = origin
        self.params[i] = 0.0
        self.params[i, :n] = [corridor_params(c) for c in route.corridors]
        self.n_corridors[i] = n
        self.length[i, :n], self.major_radius[i, :n], self.angle[i, :n] = length, major, angle
        self.tube_radius[i, :n] = [c.tube_radius for c in route.corridors]
        self.centerline_length[i, :n] = route._lengths
        self.lengths_after[i, :n] = route.lengths_after

    def remaining_length(self, pos: np.ndarray, corridor: np.ndarray) -> np.ndarray:
        """Centre-line length (m) from each point to its route's end, (E, M), for global positions
        ``pos`` (E, M, 3) m in the corridors ``corridor`` (E, M) of the routes; the progress in the current
        corridor is clipped to [0, its centre-line length] (the batched :meth:`Route.remaining_length`)."""
        e, k = np.arange(len(self.kind))[:, None], corridor
        x, y, z = np.moveaxis(rotate_into(pos - self.origin[e, k], self.rotation[e, k]), -1, 0)
        progress, span, _ = span_and_wall(
            x,
            y,
            z,
            self.kind[e, k],
            self.length[e, k],
            self.major_radius[e, k],
            self.angle[e, k],
            self.tube_radius[e, k],
        )
        return self.lengths_after[e, k] + span - np.clip(progress, 0.0, span)


def route_membership(
    arrays: RouteArrays, route: np.ndarray, corridor: np.ndarray, motion: np.ndarray, powers: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The simulator's route rule: membership of sampled motions along their routes, and the hand-over.

    ``route`` (n,) rows of ``arrays`` and ``corridor`` (n,) the current corridor of n moving points;
    ``motion`` (n, 3, 3) their global motion rows [p, v, a] (m, m/s, m/s^2; ``kinematics.motion_rows``,
    a fixed point is [p, 0, 0]) and ``powers`` (S, 3) the rows [1, t, t^2/2] of the S sample instants
    (``kinematics.time_powers``).  A sample is tested against the current corridor
    and up to ``HANDOVER_LOOKAHEAD - 1`` after it, looking one corridor further only for points with some
    sample past a corridor's end plane (``progress > span_length``).

    Returns ``inside`` (n, S): inside one of those corridors (:func:`inside_corridor`, GEOMETRY_TOL);
    ``arrived`` (n, S): past the route's final end plane, within the last tube's wall; ``passed`` (n,):
    how many end planes in a row, from the current corridor's, the last sample is past - the hand-over:
    the next corridor index is ``corridor + passed`` (``>= n_corridors`` once the route is complete).
    """
    n_slots, n_samples = arrays.kind.shape[1], len(powers)
    inside = np.zeros((len(route), n_samples), bool)
    arrived = np.zeros((len(route), n_samples), bool)
    passed = np.zeros(len(route), np.int64)
    points = np.arange(len(route))  # the points still to look at, the corridor each looks at, its last one
    k = np.asarray(corridor)
    last = arrays.n_corridors[route] - 1
    chain = np.ones(len(route), bool)
    for _ in range(HANDOVER_LOOKAHEAD):
        keep = k <= last
        points, k, last, chain = points[keep], k[keep], last[keep], chain[keep]
        if points.size == 0:
            break
        slot = route[points] * n_slots + k  # row in the route arrays flattened over (route, corridor)
        # Cylinders first, then tori, so that each kind's formulas run on its own rows only.
        slot_kind = arrays.kind.reshape(-1)[slot]
        order = np.argsort(slot_kind, kind="stable")
        points, k, last, chain, slot = points[order], k[order], last[order], chain[order], slot[order]
        n_cylinders = np.count_nonzero(slot_kind != TORUS)
        # Shift and rotate the motion rows into the corridor frame, then sample them there, component-major:
        # x, y, z (n, S) each.
        local_rows = motion[points]
        local_rows[:, 0] -= arrays.origin.reshape(-1, 3)[slot]
        local_rows = np.matmul(local_rows, arrays.rotation.reshape(-1, 3, 3)[slot])
        xyz = np.matmul(local_rows.transpose(2, 0, 1), powers.T)
        params = [
            a.reshape(-1)[slot, None]
            for a in (arrays.kind, arrays.length, arrays.major_radius, arrays.angle, arrays.tube_radius)
        ]
        groups = [
            span_and_wall(*xyz[:, rows_of_kind], *(p[rows_of_kind] for p in params))
            for rows_of_kind in (slice(None, n_cylinders), slice(n_cylinders, None))
        ]
        progress, span, wall = (np.concatenate(parts) for parts in zip(*groups))
        in_wall, beyond = within_wall(wall), progress > span
        inside[points] |= within_span(progress, span) & in_wall
        arrived[points] |= (k == last)[:, None] & beyond & in_wall
        chain &= beyond[:, -1]
        passed[points] += chain
        # Only points with some sample past this corridor's end plane look one corridor further.
        further = beyond.any(axis=-1) & (k < last)
        points, k, last, chain = points[further], k[further] + 1, last[further], chain[further]
    return inside, arrived, passed


# Global-frame parameter row of one corridor: what the observation encoder moves into a UAV's frame.
# [is_cylinder, is_torus, anchor(3), orientation(3), tube_radius, cylinder_length, end_center(3),
#  torus_angle, torus_major_radius].  End centre is the end-plane centre for both kinds.
CORRIDOR_PARAMS = 15
PARAM_ANCHOR = slice(2, 5)
PARAM_ORIENTATION = slice(5, 8)
PARAM_END = slice(10, 13)


def corridor_params(c: Corridor) -> np.ndarray:
    row = np.zeros(CORRIDOR_PARAMS)
    row[0 if c.kind == CYLINDER else 1] = 1.0
    row[PARAM_ANCHOR] = c.anchor
    row[PARAM_ORIENTATION] = c.orientation
    row[8] = c.tube_radius
    row[9] = c.length if c.kind == CYLINDER else 0.0
    row[PARAM_END] = c.end_center
    if c.kind == TORUS:
        row[13], row[14] = c.angle, c.major_radius
    return row
