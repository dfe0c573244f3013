"""The one observation encoder, shared by the simulator, the trainer and the onboard runtime.

Inputs are global-frame quantities; outputs are in the standard local frame of the UAV's current corridor
(see :mod:`corridor_safe.geometry`), scaled to O(1), as float32 arrays with any leading batch shape:

* ``self_state``      (..., 6):  position / 10 m, velocity / v_max.
* ``corridors``       (..., 4, 15): tokens for the previous, current, next and next-but-one corridor:
  [is_cylinder, is_torus, anchor/10 m (3), orientation (3), tube radius/2 m, cylinder length/20 m,
  end-plane centre/10 m (3), torus angle/pi, torus ring radius/10 m]; absent corridors are zero rows.
* ``corridor_valid``  (..., 4) bool.
* ``objects``         (..., K, 10): sensed objects nearest first: [relative position/6 m (3),
  velocity/v_max (3), relative velocity/v_max (3), distance/6 m]; padding rows are zero.
* ``object_valid``    (..., K) bool.  The self token is always present in the model, so a UAV that senses
  nothing still has one valid attention key.

The policy does not see whether an object is a cooperative UAV or not (as in the paper).
Bump ``OBS_SPEC_VERSION`` whenever anything here changes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import CORRIDOR_PARAMS, PARAM_ANCHOR, PARAM_END, PARAM_ORIENTATION
from .kinematics import dot3
from .scenario import DEFAULT_SCENARIO

__all__ = [
    "OBS_SPEC_VERSION",
    "SELF_DIM",
    "CORRIDOR_TOKENS",
    "CORRIDOR_DIM",
    "OBJECT_DIM",
    "EncodedObservation",
    "encode",
    "select_sensed",
]

OBS_SPEC_VERSION = 1
SELF_DIM = 6
CORRIDOR_TOKENS = 4
CORRIDOR_DIM = CORRIDOR_PARAMS
OBJECT_DIM = 10

POSITION_SCALE = 10.0   # m
LENGTH_SCALE = 20.0     # m
TUBE_SCALE = 2.0        # m
SENSING_SCALE = DEFAULT_SCENARIO.sensing_radius
SPEED_SCALE = DEFAULT_SCENARIO.v_max

_PARAM_SCALE = np.ones(CORRIDOR_PARAMS)
_PARAM_SCALE[PARAM_ANCHOR] = POSITION_SCALE
_PARAM_SCALE[8] = TUBE_SCALE
_PARAM_SCALE[9] = LENGTH_SCALE
_PARAM_SCALE[PARAM_END] = POSITION_SCALE
_PARAM_SCALE[13] = np.pi
_PARAM_SCALE[14] = POSITION_SCALE
_INV_PARAM_SCALE = 1.0 / _PARAM_SCALE


@dataclass
class EncodedObservation:
    """Model input for a batch of UAVs (see module docstring for layout and units)."""

    self_state: np.ndarray
    corridors: np.ndarray
    corridor_valid: np.ndarray
    objects: np.ndarray
    object_valid: np.ndarray

    def reshape(self, *lead: int) -> "EncodedObservation":
        """Same data with new leading dimensions (e.g. flatten (E, M) to (E*M,))."""
        return EncodedObservation(
            self.self_state.reshape(*lead, SELF_DIM),
            self.corridors.reshape(*lead, CORRIDOR_TOKENS, CORRIDOR_DIM),
            self.corridor_valid.reshape(*lead, CORRIDOR_TOKENS),
            self.objects.reshape(*lead, self.objects.shape[-2], OBJECT_DIM),
            self.object_valid.reshape(*lead, self.object_valid.shape[-1]),
        )

    def __getitem__(self, index) -> "EncodedObservation":
        return EncodedObservation(self.self_state[index], self.corridors[index], self.corridor_valid[index],
                                  self.objects[index], self.object_valid[index])

    def as_dict(self) -> dict[str, np.ndarray]:
        return {"self_state": self.self_state, "corridors": self.corridors,
                "corridor_valid": self.corridor_valid, "objects": self.objects,
                "object_valid": self.object_valid}


def encode(self_pos, self_vel, frame_origin, frame_rotation, corridor_params, corridor_valid,
           object_pos, object_vel, object_valid) -> EncodedObservation:
    """Encode global-frame quantities into the model input.

    Shapes: self_pos, self_vel, frame_origin (..., 3); frame_rotation (..., 3, 3) with the current
    corridor's local axes as columns; corridor_params (..., 4, 15) global rows from
    :func:`corridor_safe.geometry.corridor_params`; corridor_valid (..., 4); object_pos, object_vel
    (..., K, 3); object_valid (..., K).
    """
    f32 = np.float32
    n = CORRIDOR_TOKENS
    origin = np.asarray(frame_origin, dtype=float)
    self_pos = np.asarray(self_pos, dtype=float)
    self_vel = np.asarray(self_vel, dtype=float)
    params = np.asarray(corridor_params, dtype=float)
    k = np.shape(object_pos)[-2]
    # Differences in float64 (global coordinates can be large), then one float32 rotation of everything:
    # [self position, self velocity, n anchors, n end centres, n orientations, K rel. positions, K rel. velocities].
    rows = np.concatenate([
        (self_pos - origin)[..., None, :], self_vel[..., None, :],
        params[..., PARAM_ANCHOR] - origin[..., None, :], params[..., PARAM_END] - origin[..., None, :],
        params[..., PARAM_ORIENTATION],
        np.asarray(object_pos, dtype=float) - self_pos[..., None, :],
        np.asarray(object_vel, dtype=float) - self_vel[..., None, :]], axis=-2).astype(f32)
    local = np.matmul(rows, np.asarray(frame_rotation, dtype=f32))
    vel_l = local[..., 1, :]
    self_state = np.concatenate([local[..., 0, :] * f32(1.0 / POSITION_SCALE),
                                 vel_l * f32(1.0 / SPEED_SCALE)], axis=-1)

    cvalid = np.asarray(corridor_valid, dtype=bool)
    corridors = params.astype(f32)
    corridors[..., PARAM_ANCHOR] = local[..., 2:2 + n, :]
    corridors[..., PARAM_END] = local[..., 2 + n:2 + 2 * n, :]
    corridors[..., PARAM_ORIENTATION] = local[..., 2 + 2 * n:2 + 3 * n, :]
    corridors *= (_INV_PARAM_SCALE.astype(f32) * cvalid[..., None])

    ovalid = np.asarray(object_valid, dtype=bool)
    rel_p = local[..., 2 + 3 * n:2 + 3 * n + k, :]
    rel_v = local[..., 2 + 3 * n + k:, :]
    dist = np.sqrt(rel_p[..., 0:1] ** 2 + rel_p[..., 1:2] ** 2 + rel_p[..., 2:3] ** 2)
    objects = np.concatenate([rel_p * f32(1.0 / SENSING_SCALE), (rel_v + vel_l[..., None, :]) * f32(1.0 / SPEED_SCALE),
                              rel_v * f32(1.0 / SPEED_SCALE), dist * f32(1.0 / SENSING_SCALE)], axis=-1)
    objects *= ovalid[..., None]
    return EncodedObservation(self_state, corridors, cvalid, objects, ovalid)


def select_sensed(self_pos, body_pos, body_valid, sensing_radius: float = DEFAULT_SCENARIO.sensing_radius,
                  capacity: int | None = None):
    """Pick the sensed bodies of each UAV, nearest first.

    self_pos (..., 3); body_pos (..., B, 3); body_valid (..., B) (False for the UAV itself, removed UAVs
    and padding).  Returns ``(index, valid)`` of shape (..., K) where K = ``capacity`` or, if None, the
    largest sensed count in the batch.  Rule beyond capacity: the nearest ``capacity`` objects are kept and
    the rest are dropped from the *policy* input (the shield always sees every sensed object).
    """
    rel = body_pos - np.asarray(self_pos)[..., None, :]
    d2 = dot3(rel, rel)
    sensed = np.asarray(body_valid, dtype=bool) & (d2 <= sensing_radius ** 2)
    count = int(sensed.sum(axis=-1).max(initial=0))
    k = count if capacity is None else int(capacity)
    order = np.argsort(np.where(sensed, d2, np.inf), axis=-1, kind="stable")[..., :k]
    valid = np.take_along_axis(sensed, order, axis=-1)
    if k > order.shape[-1]:  # capacity larger than the number of bodies: pad
        pad = k - order.shape[-1]
        order = np.concatenate([order, np.zeros(order.shape[:-1] + (pad,), order.dtype)], axis=-1)
        valid = np.concatenate([valid, np.zeros(valid.shape[:-1] + (pad,), bool)], axis=-1)
    return order, valid
