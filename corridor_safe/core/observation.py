"""The one observation encoder, shared by the simulator, the trainer and the onboard runtime.

Inputs are global-frame quantities; outputs are in the standard local frame of the UAV's current corridor
(see :mod:`corridor_safe.core.geometry`), scaled to O(1), as float32 arrays with any leading batch shape:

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

from .geometry import CORRIDOR_PARAMS, PARAM_ANCHOR, PARAM_END, PARAM_ORIENTATION, RouteArrays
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
    "encode_self",
    "encode_corridors",
    "corridor_token_slots",
    "route_corridor_tokens",
    "object_weights",
    "object_features",
    "select_sensed",
    "sensed_order",
    "nearest_first",
    "trim_objects",
    "concat_observations",
]

OBS_SPEC_VERSION = 1
SELF_DIM = 6
CORRIDOR_TOKENS = 4
CORRIDOR_DIM = CORRIDOR_PARAMS
OBJECT_DIM = 10

POSITION_SCALE = 10.0  # m
LENGTH_SCALE = 20.0  # m
TUBE_SCALE = 2.0  # m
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
_SELF_SCALE = np.repeat([1.0 / POSITION_SCALE, 1.0 / SPEED_SCALE], 3)


@dataclass
class EncodedObservation:
    """Model input for a batch of UAVs (see module docstring for layout and units)."""

    self_state: np.ndarray
    corridors: np.ndarray
    corridor_valid: np.ndarray
    objects: np.ndarray
    object_valid: np.ndarray

    def reshape(self, *lead: int) -> EncodedObservation:
        """Same data with new leading dimensions (e.g. flatten (E, M) to (E*M,))."""
        return EncodedObservation(
            self.self_state.reshape(*lead, SELF_DIM),
            self.corridors.reshape(*lead, CORRIDOR_TOKENS, CORRIDOR_DIM),
            self.corridor_valid.reshape(*lead, CORRIDOR_TOKENS),
            self.objects.reshape(*lead, self.objects.shape[-2], OBJECT_DIM),
            self.object_valid.reshape(*lead, self.object_valid.shape[-1]),
        )

    def __getitem__(self, index) -> EncodedObservation:
        return EncodedObservation(
            self.self_state[index],
            self.corridors[index],
            self.corridor_valid[index],
            self.objects[index],
            self.object_valid[index],
        )

    def as_dict(self) -> dict[str, np.ndarray]:
        return {
            "self_state": self.self_state,
            "corridors": self.corridors,
            "corridor_valid": self.corridor_valid,
            "objects": self.objects,
            "object_valid": self.object_valid,
        }


def encode(
    self_pos,
    self_vel,
    frame_origin,
    frame_rotation,
    corridor_tokens,
    corridor_valid,
    object_offsets,
    object_velocity_rows,
    object_distances,
    object_valid,
    object_weights=None,
) -> EncodedObservation:
    """The model input from global-frame quantities: the one encoder of the simulator
    (:meth:`~corridor_safe.core.env.CorridorEnv.observe`) and the onboard runtime
    (:meth:`~corridor_safe.runtime.policy.SafePolicy.act`).

    Shapes, any leading batch shape (...):

    * self_pos (..., 3) m, self_vel (..., 3) m/s, frame_origin (..., 3) m: the UAV and the origin of its
      current corridor's standard local frame; frame_rotation (..., 3, 3): that frame's axes as columns;
    * corridor_tokens (..., 4, 15) float32 and corridor_valid (..., 4): the ``corridors`` and
      ``corridor_valid`` fields as :func:`route_corridor_tokens` encodes them for the current corridor
      (passed through: callers cache them per route);
    * the sensed objects in their model slots, nearest first, every array zero in padding slots:
      object_offsets (..., K, 3) m, the object's global position minus the UAV's; object_velocity_rows
      (..., K, 4), rows [global velocity (m/s), 1]; object_distances (..., K) m, the norms of the offsets;
      object_valid (..., K) bool;
    * object_weights: None, or :func:`object_weights` of ``frame_rotation`` (callers may cache it per
      corridor, as the tokens).
    """
    return EncodedObservation(
        encode_self(self_pos, self_vel, frame_origin, frame_rotation),
        corridor_tokens,
        corridor_valid,
        object_features(
            object_offsets, object_velocity_rows, object_distances, self_vel, frame_rotation, object_weights
        ),
        object_valid,
    )


def encode_self(self_pos, self_vel, frame_origin, frame_rotation) -> np.ndarray:
    """The ``self_state`` field (..., 6) float32."""
    vel = np.asarray(self_vel, dtype=float)
    rows = np.empty(vel.shape[:-1] + (2, 3))  # [position - origin, velocity] rows
    np.subtract(np.asarray(self_pos, dtype=float), frame_origin, out=rows[..., 0, :])
    rows[..., 1, :] = vel
    local = np.matmul(rows, np.asarray(frame_rotation, dtype=float)).reshape(rows.shape[:-2] + (SELF_DIM,))
    return (local * _SELF_SCALE).astype(np.float32)


def encode_corridors(frame_origin, frame_rotation, corridor_params, corridor_valid):
    """The ``corridors`` (..., 4, 15) float32 and ``corridor_valid`` (..., 4) fields."""
    origin = np.asarray(frame_origin, dtype=float)[..., None, :]
    params = np.asarray(corridor_params, dtype=float)
    cvalid = np.asarray(corridor_valid, dtype=bool)
    n = CORRIDOR_TOKENS
    # Points relative to the frame origin in float64 (global coordinates can be large), then one rotation of
    # [n anchors, n end centres, n orientations].
    rows = np.concatenate(
        [params[..., PARAM_ANCHOR] - origin, params[..., PARAM_END] - origin, params[..., PARAM_ORIENTATION]],
        axis=-2,
    )
    local = np.matmul(rows, np.asarray(frame_rotation, dtype=float))
    tokens = params.copy()
    tokens[..., PARAM_ANCHOR] = local[..., :n, :]
    tokens[..., PARAM_END] = local[..., n : 2 * n, :]
    tokens[..., PARAM_ORIENTATION] = local[..., 2 * n :, :]
    tokens *= _INV_PARAM_SCALE * cvalid[..., None]
    return tokens.astype(np.float32), cvalid


def corridor_token_slots(current, n_corridors):
    """Route indices (..., 4) of the corridor tokens pre, cur, next, next2 seen from corridor(s) ``current``,
    clipped into the route, and their validity (..., 4) (False where the slot lies before the first or
    after the last of the route's ``n_corridors``)."""
    slots = np.asarray(current)[..., None] + np.arange(-1, CORRIDOR_TOKENS - 1)
    return np.clip(slots, 0, n_corridors - 1), (slots >= 0) & (slots < n_corridors)


def route_corridor_tokens(route_arrays: RouteArrays, e: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``corridors`` (K, 4, 15) float32 and ``corridor_valid`` (K, 4) fields seen from each corridor
    slot k of route ``e`` of ``route_arrays`` (a UAV's corridor tokens depend on its current corridor
    alone, so they are encoded once per route)."""
    ra = route_arrays
    index, valid = corridor_token_slots(np.arange(ra.kind.shape[1]), int(ra.n_corridors[e]))
    return encode_corridors(ra.origin[e], ra.rotation[e], ra.params[e, index], valid)


def object_weights(frame_rotation) -> tuple[np.ndarray, np.ndarray]:
    """The parts of :func:`object_features`' matrices that depend on the frame alone: the position weights
    (..., 3, 3) float32 (the rotation over the sensing scale) and the velocity weights (..., 4, 6) float32
    ([velocity, 1] rows -> [velocity, relative velocity], rotated and scaled) with their last row, the
    UAV's own velocity, zero."""
    rot = np.asarray(frame_rotation, dtype=float)
    w_vel = np.zeros(rot.shape[:-2] + (4, 6), np.float32)
    w_vel[..., :3, :3] = w_vel[..., :3, 3:] = rot * (1.0 / SPEED_SCALE)
    return (rot * (1.0 / SENSING_SCALE)).astype(np.float32), w_vel


def object_features(rel_pos, velocity_rows, distance, self_vel, frame_rotation, weights=None) -> np.ndarray:
    """The ``objects`` field (..., K, 10) float32 from the objects' global positions relative to the UAV
    (..., K, 3), their rows [global velocity, 1] (..., K, 4) and their distances (..., K) to the UAV; all
    zero for padding slots, which then encode as zeros.  ``weights``: None or :func:`object_weights` of
    ``frame_rotation`` (read only).

    The features are linear in those rows: batched matmuls with per-UAV matrices (the frame rotation with
    the scales, and the UAV's own velocity) write them straight into the output (no large temporaries).
    """
    f32 = np.float32
    rot = np.asarray(frame_rotation, dtype=float)
    if weights is None:
        w_pos, w_vel = object_weights(rot)
    else:
        w_pos, w_vel = weights[0], weights[1].copy()
    w_vel[..., 3, 3:] = np.matmul(np.asarray(self_vel, dtype=float)[..., None, :], rot)[..., 0, :] * (
        -1.0 / SPEED_SCALE
    )
    rel_pos = np.asarray(rel_pos, dtype=f32)
    objects = np.empty(rel_pos.shape[:-1] + (OBJECT_DIM,), f32)
    np.matmul(rel_pos, w_pos, out=objects[..., 0:3])
    np.matmul(np.asarray(velocity_rows, dtype=f32), w_vel, out=objects[..., 3:9])
    objects[..., 9] = distance * (1.0 / SENSING_SCALE)
    return objects


def select_sensed(
    self_pos,
    body_pos,
    body_valid,
    sensing_radius: float = DEFAULT_SCENARIO.sensing_radius,
    capacity: int | None = None,
):
    """Pick the sensed bodies of each UAV, nearest first.

    self_pos (..., 3); body_pos (..., B, 3); body_valid (..., B) (False for the UAV itself, removed UAVs
    and padding).  Returns ``(index, valid)`` of shape (..., K) where K = ``capacity`` or, if None, the
    largest sensed count in the batch.  Rule beyond capacity: the nearest ``capacity`` objects are kept and
    the rest are dropped from the *policy* input (the shield always sees every sensed object).
    """
    rel = body_pos - np.asarray(self_pos)[..., None, :]
    index, valid, _ = nearest_first(dot3(rel, rel), body_valid, sensing_radius, capacity)
    return index, valid


STABLE_SORT_BODIES = 4096  # up to this many bodies one UAV's stable sort beats the unstable sort + tie pass


def nearest_first(
    d2, body_valid, sensing_radius: float = DEFAULT_SCENARIO.sensing_radius, capacity: int | None = None
):
    """:func:`select_sensed` from the squared distances ``d2`` (..., B) to the bodies; also returns the
    squared distance of each selected body (..., K) (0 in invalid slots)."""
    d2 = np.asarray(d2, dtype=float)
    sensed = np.asarray(body_valid, dtype=bool) & (d2 <= sensing_radius**2)
    count = sensed.sum(axis=-1)  # (np.count_nonzero with an axis is several times slower)
    k = int(count.max(initial=0)) if capacity is None else int(capacity)
    b = d2.shape[-1]
    # Bodies not sensed get distinct keys above every sensed one, increasing with their index, so that the
    # fast unstable sort orders all bodies as a stable sort would, except in rows where two keys tie: those
    # are sorted again, stably.
    key = np.where(sensed, d2, 2.0 * sensing_radius**2 + 1.0 + np.arange(b))
    if key.ndim == 1 and b <= STABLE_SORT_BODIES:  # one UAV among few bodies: the stable sort is cheapest
        order = np.argsort(key, kind="stable")[None]
        ranked = key[order]
    else:
        key = key.reshape(count.size, b)
        order = np.argsort(key, axis=-1)
        ranked = key.reshape(-1).take(order + b * np.arange(len(key))[:, None])
        tied = np.flatnonzero((ranked[:, 1:] == ranked[:, :-1]).any(axis=-1))
        if tied.size:
            order[tied] = np.argsort(key[tied], axis=-1, kind="stable")
            ranked[tied] = np.take_along_axis(key[tied], order[tied], axis=-1)
    order = order[:, :k].reshape(d2.shape[:-1] + (-1,))
    ranked = ranked[:, :k].reshape(order.shape)
    if k > b:  # capacity larger than the number of bodies: pad
        pad = np.zeros(order.shape[:-1] + (k - b,), order.dtype)
        order, ranked = np.concatenate([order, pad], axis=-1), np.concatenate([ranked, pad], axis=-1)
    # Sensed bodies sort before the others, so the first ``count`` slots are the valid ones.
    valid = np.arange(k) < count[..., None]
    return order, valid, np.where(valid, ranked, 0.0)


def sensed_order(
    d2, sensing_radius: float = DEFAULT_SCENARIO.sensing_radius, nearest: int | None = None
) -> np.ndarray:
    """Indices (S,) of one UAV's sensed bodies from its squared distances ``d2`` (B,) m^2 to bodies that
    are all valid: the ``nearest`` nearest first in :func:`nearest_first`'s order (ties in index order),
    then the others in index order (None: all of them nearest first).  Only what is needed is sorted:
    beyond :data:`STABLE_SORT_BODIES` bodies by the faster unstable sort, sorted again stably when two
    distances tie; for ``nearest`` fewer than S, the nearest are found by a partition first."""
    d2 = np.asarray(d2, dtype=float)
    near = (d2 <= sensing_radius**2).nonzero()[0]
    every = len(near) == len(d2)  # (then near is arange(B))
    key = d2 if every else d2[near]
    if nearest is not None and nearest < len(key):
        # The nearest: every key below the nearest-th smallest, then those equal to it in index order.
        kth = np.partition(key, nearest - 1)[nearest - 1] if nearest > 0 else -np.inf
        chosen = np.flatnonzero(key < kth)
        chosen = np.concatenate([chosen, np.flatnonzero(key == kth)[: nearest - len(chosen)]])
        first = chosen[_stable_order(key[chosen])]
        rest = np.ones(len(key), bool)
        rest[first] = False
        order = np.concatenate([first, np.flatnonzero(rest)])
    else:
        order = _stable_order(key)
    return order if every else near[order]


def _stable_order(key: np.ndarray) -> np.ndarray:
    """argsort(key, kind="stable"), by the unstable sort beyond STABLE_SORT_BODIES keys when none tie."""
    if len(key) <= STABLE_SORT_BODIES:
        return np.argsort(key, kind="stable")
    order = np.argsort(key)
    ranked = key[order]
    if (ranked[1:] == ranked[:-1]).any():
        order = np.argsort(key, kind="stable")
    return order


def trim_objects(obs: EncodedObservation) -> EncodedObservation:
    """Drop object columns beyond the batch's largest valid count (objects are nearest-first, valid first),
    so no compute is spent on padding; the model output does not change (padding is masked)."""
    k = int(obs.object_valid.sum(axis=-1).max(initial=0))
    return EncodedObservation(
        obs.self_state, obs.corridors, obs.corridor_valid, obs.objects[..., :k, :], obs.object_valid[..., :k]
    )


def concat_observations(parts: list[EncodedObservation]) -> EncodedObservation:
    """Concatenate flat batches (N_i, ...) into one, padding object columns (invalid) to the largest K."""
    k = max(p.objects.shape[1] for p in parts)

    def pad(a, fill):
        return np.pad(a, [(0, 0), (0, k - a.shape[1])] + [(0, 0)] * (a.ndim - 2), constant_values=fill)

    return EncodedObservation(
        np.concatenate([p.self_state for p in parts]),
        np.concatenate([p.corridors for p in parts]),
        np.concatenate([p.corridor_valid for p in parts]),
        np.concatenate([pad(p.objects, 0.0) for p in parts]),
        np.concatenate([pad(p.object_valid, False) for p in parts]),
    )
