"""Double-integrator dynamics and in-step closest-approach geometry (pure functions, any batch shape)."""

from __future__ import annotations

import numpy as np

from .scenario import DEFAULT_SCENARIO, Scenario

__all__ = [
    "dot3",
    "norm3",
    "cross3",
    "clip_norm",
    "integrate",
    "motion_rows",
    "time_powers",
    "sample_motion",
    "positions_in_step",
    "segment_min_distance",
    "first_true",
    "policy_action_to_local_accel",
    "beta_action_from_local_accel",
    "linear_braking",
    "fail_safe_braking",
]


def dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product over a last axis of length 3 (much faster than a reduction over it)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def norm3(v: np.ndarray) -> np.ndarray:
    """Row-wise Euclidean norm over a last axis of length 3."""
    return np.sqrt(dot3(v, v))


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of 3-vectors (3,) or of rows (n, 3); the arithmetic of np.cross without its per-call
    overhead (route generation makes many)."""
    a0, a1, a2 = a.T
    b0, b1, b2 = b.T
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0]).T


def clip_norm(vectors: np.ndarray, limit: float) -> np.ndarray:
    """Scale each row of ``vectors`` (..., 3) down to norm ``limit``, keeping its direction."""
    norm = norm3(vectors)[..., None]
    return vectors * np.minimum(1.0, limit / np.maximum(norm, 1e-300))


def integrate(pos, vel, accel, scenario: Scenario = DEFAULT_SCENARIO):
    """One step of the paper's model (section III-A) with v clipped to v_max keeping its direction.

    Returns ``(pos_next, vel_next, accel_effective)`` where ``accel_effective = (v+ - v)/dt`` is the
    constant acceleration that reproduces the step exactly: p(tau) = p + v tau + a_eff tau^2 / 2.
    """
    dt = scenario.dt
    vel_next = clip_norm(vel + accel * dt, scenario.v_max)
    pos_next = pos + 0.5 * (vel + vel_next) * dt
    return pos_next, vel_next, (vel_next - vel) / dt


def motion_rows(pos, vel, accel_eff) -> np.ndarray:
    """The motion of a step as rows (..., 3, 3) = [p, v, a]: p(t) = [1, t, t^2/2] @ rows.

    The motion is linear in its rows, so rows can be differenced (relative motion) or rotated and shifted
    (another frame) before sampling them with :func:`sample_motion`.
    """
    return np.stack([pos, vel, accel_eff], axis=-2)


def time_powers(taus: np.ndarray, dt: float = 1.0) -> np.ndarray:
    """(S+1, 3) rows [1, t, t^2/2] at fractions ``taus`` (S+1,) of the step (t in s for a step of ``dt`` s):
    positions = powers @ motion rows."""
    t = np.asarray(taus, dtype=float) * dt
    return np.stack([np.ones_like(t), t, 0.5 * t * t], axis=-1)


def sample_motion(rows, taus: np.ndarray, dt: float = 1.0) -> np.ndarray:
    """Positions (..., S+1, 3) at fractions ``taus`` (S+1,) of the step from motion rows (..., 3, 3)."""
    return np.matmul(time_powers(taus, dt), rows)


def positions_in_step(pos, vel, accel_eff, taus: np.ndarray, dt: float = 1.0) -> np.ndarray:
    """Positions at fractions ``taus`` (S+1,) of the step: (..., 3) -> (..., S+1, 3)."""
    return sample_motion(motion_rows(pos, vel, accel_eff), taus, dt)


def segment_min_distance(rel: np.ndarray) -> np.ndarray:
    """Minimum norm over each straight segment of a sampled relative trajectory.

    rel (..., S+1, 3) -> (..., S).  Between samples the true relative motion is quadratic; the chord
    deviates from it by at most |a_rel| (dt/S)^2 / 8 (under 1.2 mm for S = 8 at |a_rel| <= 0.6 m/s^2).
    """
    d0 = rel[..., :-1, :]
    w = rel[..., 1:, :] - d0
    t = np.clip(-dot3(d0, w) / np.maximum(dot3(w, w), 1e-300), 0.0, 1.0)
    return norm3(d0 + t[..., None] * w)


def first_true(mask: np.ndarray, axis: int = -1) -> np.ndarray:
    """Index of the first True along ``axis``; ``mask.shape[axis]`` where there is none."""
    n = mask.shape[axis]
    return np.where(mask.any(axis=axis), np.argmax(mask, axis=axis), n)


def policy_action_to_local_accel(action: np.ndarray, scenario: Scenario = DEFAULT_SCENARIO) -> np.ndarray:
    """Paper Eq. 12: Beta-domain action (..., 3) in [0, 1]^3 -> acceleration (..., 3) in m/s^2 in the
    current corridor's standard local frame.

    rho = u0 in [0, 1], theta = -pi + 2 pi u1 in [-pi, pi], phi = pi u2 in [0, pi]; all three are used.
    """
    u = np.asarray(action, dtype=float)
    rho, theta, phi = u[..., 0], np.pi * (2.0 * u[..., 1] - 1.0), np.pi * u[..., 2]
    planar = rho * np.sin(theta)
    return scenario.a_max * np.stack(
        [planar * np.cos(phi), planar * np.sin(phi), rho * np.cos(theta)], axis=-1
    )


def beta_action_from_local_accel(
    accel_local: np.ndarray, scenario: Scenario = DEFAULT_SCENARIO
) -> np.ndarray:
    """Inverse of paper Eq. 12: local-frame acceleration (..., 3) in m/s^2 -> Beta-domain action (..., 3)
    in [0, 1]^3.

    rho = |a| / a_max (clipped to 1); theta in [-pi, pi] takes the sign of a_y so that phi = the azimuth
    stays in [0, pi] (sin(phi) >= 0): (theta, phi) and (-theta, phi + pi) are the same direction.
    """
    a = np.asarray(accel_local, dtype=float) / scenario.a_max
    r = norm3(a)
    theta = np.arccos(np.clip(a[..., 2] / np.maximum(r, 1e-12), -1.0, 1.0))
    sign = np.where(a[..., 1] < 0.0, -1.0, 1.0)
    phi = np.arctan2(np.abs(a[..., 1]), sign * a[..., 0])
    return np.stack([np.minimum(r, 1.0), 0.5 * (sign * theta / np.pi + 1.0), phi / np.pi], axis=-1)


def linear_braking(vel: np.ndarray, kappa: float) -> np.ndarray:
    """The shield's backup policy B(v) = -kappa v: acceleration (..., 3) in m/s^2, in the frame of ``vel``
    (..., 3) in m/s, for a braking gain ``kappa`` in 1/s.  Under it a UAV stops on a straight line."""
    return -kappa * vel


def fail_safe_braking(velocity, accel_limit: float, dt: float = DEFAULT_SCENARIO.dt) -> np.ndarray:
    """The bounded fail-safe brake ``-v/|v| * min(accel_limit, |v|/dt)`` (m/s^2, frame of ``velocity``):
    full braking along -v, never reversing within a step of ``dt`` seconds.

    ``velocity`` is a 3-vector in m/s of any provenance: zeros if it is not a finite 3-vector or is zero.
    The result is always finite with norm <= ``accel_limit`` (m/s^2), also for huge finite speeds.
    """
    try:
        raw = np.asarray(velocity)
        v = raw.astype(float) if raw.dtype.kind in "fiu" else None  # no bools, complex or objects
    except (TypeError, ValueError):
        return np.zeros(3)
    if v is None or v.shape != (3,) or not np.all(np.isfinite(v)):
        return np.zeros(3)
    scale = float(np.max(np.abs(v)))
    if scale == 0.0:
        return np.zeros(3)
    unit = v / scale  # scaled first: no overflow for huge finite speeds
    length = float(np.sqrt(unit @ unit))
    speed = scale * length  # may be inf for absurd speeds: min() below still finite
    direction = unit / length
    return -direction * min(float(accel_limit), speed / dt)
