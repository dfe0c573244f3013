"""The flight-software view of one UAV (:class:`FlightObservation`), its input contract and its encoding.

Input contract (checked by :meth:`FlightObservation.validate`)
---------------------------------------------------------------
* ``position``, ``velocity``: real numbers (integer or floating dtypes; booleans, complex numbers,
  strings and objects refused) of shape exactly (3,), finite, |coordinate| <= 1e6 m and
  speed <= 1e3 m/s (finite but absurd values are sensor faults; they would overflow the geometry).
* ``route``: a :class:`~corridor_safe.core.geometry.Route` or a non-empty list of
  :class:`~corridor_safe.core.geometry.Cylinder` / :class:`~corridor_safe.core.geometry.Torus` (joined
  into a Route: consecutive corridors must meet end plane to start plane with a continuous tangent).
  Every corridor is re-checked with the geometry constructors (finite anchors, non-zero orientations,
  positive lengths and radii, torus angle in (0, 2 pi), tube radius below the ring radius, ...) and
  against its own derived frame, so a corridor corrupted after construction is caught too; errors name
  ``route[k].<parameter>``.  Corridors are treated as immutable: a validated corridor is remembered by
  the bytes of its parameters, so an unchanged route is not validated again.
* ``corridor_index``: an integer (not a bool or a float) with 0 <= index < len(route); ``None`` when a
  :class:`~corridor_safe.runtime.tracker.RouteTracker` supplies it (``SafePolicy.act(obs, tracker=...)``).
* ``objects_position``, ``objects_velocity``: (K, 3) real numbers (as ``position``),
  ``objects_cooperative``: (K,) booleans (True = a UAV running this shield, which shares the avoidance;
  False = a non-cooperative object).  K may be 0 (an empty list or a (0, 3) array) or large; all three
  must agree on K (a disagreement names the field out of step with the other two).  Objects need not be
  pre-filtered: those farther than the sensing radius (6 m) are ignored, exactly as in the simulator.
* ``objects_committed_accel``: None, or (K, 3) real numbers (m/s^2): the step each cooperative object
  has committed to for this control period (its ``SafeAction.committed``), a row holding a NaN where it
  has not decided yet; finite values within +-1e3.  The braking-path shield's guarantee between
  cooperative UAVs rests on this order (module :mod:`corridor_safe.shields`): UAVs decide one after the
  other, each passing the steps committed before it; one not yet decided is assumed to fly its backup.

Objects and the model's capacity
--------------------------------
The *sensed* objects are those within the sensing radius, ordered nearest first (ties keep input order).
The shield always gets **all** of them.  The model gets the nearest ``capacity`` (``None``: all);
beyond the capacity the farthest sensed objects are dropped from the model input only; below it the
object tokens are padded and masked.  A model with an object *limit* (the shipped one: the manifest's
``object_capacity``, :class:`~corridor_safe.runtime.onnx_actor.OnnxActor`'s ``object_limit``) gets at
most the nearest ``limit`` sensed objects, unpadded, so its cost is bounded at any object count.  The
capacity is the rule of :func:`corridor_safe.core.observation.select_sensed` and of
``CorridorEnv(object_capacity=...)``; the fields are encoded by the simulator's own
:func:`corridor_safe.core.observation.encode`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from corridor_safe.core.errors import ObservationError
from corridor_safe.core.geometry import Cylinder, Route, RouteArrays, Torus, corridor_params
from corridor_safe.core.observation import (
    EncodedObservation,
    encode,
    object_weights,
    route_corridor_tokens,
    sensed_order,
)
from corridor_safe.core.scenario import DEFAULT_SCENARIO, Scenario

__all__ = [
    "POSITION_LIMIT",
    "SPEED_LIMIT",
    "FlightObservation",
    "FlightRoute",
    "FlightEncoding",
    "validate_flight",
    "validate_position",
    "check_capacity",
    "encode_validated",
    "encode_flight",
    "sensed_objects",
]

POSITION_LIMIT = 1.0e6  # m: |coordinate| beyond this is a sensor or data fault
SPEED_LIMIT = 1.0e3  # m/s: speeds beyond this are a sensor fault
COMMAND_LIMIT = 1e3  # m/s^2: a committed acceleration beyond it is a fault
_F64, _BOOL = np.dtype(np.float64), np.dtype(bool)  # (native dtypes are singletons: compared with ``is``)


@dataclass
class FlightObservation:
    """What flight software knows about one UAV, in the global frame: ENU (x east, y north, z up;
    :mod:`corridor_safe.core.frames` converts from NED), SI units.

    position (3,) m; velocity (3,) m/s; route: a Route or a list of Cylinder/Torus; corridor_index: the
    current corridor (None: a RouteTracker's, see the module docstring); objects_position (K, 3) m,
    objects_velocity (K, 3) m/s and objects_cooperative (K,) bool (True = a UAV running this shield, False
    = a non-cooperative object) of the objects around it (K may be 0; those beyond the sensing radius are
    ignored).  See the module docstring for the contract.
    """

    position: npt.ArrayLike
    velocity: npt.ArrayLike
    route: Route | Sequence[Cylinder | Torus] | None
    corridor_index: int | np.integer | None
    objects_position: npt.ArrayLike = field(default_factory=lambda: np.zeros((0, 3)))
    objects_velocity: npt.ArrayLike = field(default_factory=lambda: np.zeros((0, 3)))
    objects_cooperative: npt.ArrayLike = field(default_factory=lambda: np.zeros(0, bool))
    objects_committed_accel: npt.ArrayLike | None = None

    def validate(self) -> FlightObservation:
        """Check the input contract; return a normalised copy (float64 / bool numpy arrays, ``route`` a
        :class:`Route`, ``corridor_index`` an int).  Raises :class:`ObservationError` naming the field."""
        return validate_flight(self)[0]


class FlightRoute:
    """A validated route with what the encoder and the scripted controller need: the route as one row of
    :class:`~corridor_safe.core.geometry.RouteArrays` and its corridor tokens seen from each corridor
    (:func:`~corridor_safe.core.observation.route_corridor_tokens`), all read-only and shared by every
    call on this route; and each corridor's object-feature weights
    (:func:`~corridor_safe.core.observation.object_weights`)."""

    __slots__ = ("route", "arrays", "tokens", "token_valid", "object_weights")

    def __init__(self, route: Route):
        self.route = route
        self.arrays = RouteArrays.stack([route])
        self.tokens, self.token_valid = route_corridor_tokens(self.arrays, 0)  # (n, 4, 15), (n, 4)
        w_pos, w_vel = object_weights(self.arrays.rotation[0])  # (n, 3, 3), (n, 4, 6)
        for a in [getattr(self.arrays, name) for name in self.arrays.__dataclass_fields__] + [
            self.tokens,
            self.token_valid,
            w_pos,
            w_vel,
        ]:
            a.setflags(write=False)
        self.object_weights = list(zip(w_pos, w_vel))


_ROUTE_MEMO: dict = {}
_ROUTE_MEMO_SIZE = 64
_PARAM_NAMES = ("anchor", "orientation", "length", "radius", "roll", "end_center", "angle")


def validate_flight(obs: FlightObservation) -> tuple[FlightObservation, FlightRoute]:
    """Check the input contract (module docstring); return the normalised copy and its validated route.
    Raises :class:`~corridor_safe.core.errors.ObservationError` naming the field."""
    if not isinstance(obs, FlightObservation):
        raise ObservationError("<observation>", f"expected a FlightObservation, got {type(obs).__name__}")
    position = validate_position(obs.position)
    velocity = _vector3("velocity", obs.velocity, SPEED_LIMIT, "m/s", speed=True)
    info = _validate_route(obs.route)
    index = _corridor_index(obs.corridor_index, len(info.route))
    obj_pos = _rows3("objects_position", obs.objects_position, POSITION_LIMIT)
    obj_vel = _rows3("objects_velocity", obs.objects_velocity, SPEED_LIMIT, speed=True)
    k = len(obj_pos)
    if len(obj_vel) != k:
        # The field out of step with the other two is the wrong one.
        if _length(obs.objects_cooperative) == len(obj_vel):
            raise ObservationError(
                "objects_position",
                f"has {k} rows but objects_velocity and objects_cooperative have {len(obj_vel)}",
            )
        raise ObservationError("objects_velocity", f"has {len(obj_vel)} rows but objects_position has {k}")
    coop = _flags("objects_cooperative", obs.objects_cooperative, k)
    committed = _committed("objects_committed_accel", obs.objects_committed_accel, k)
    return FlightObservation(position, velocity, info.route, index, obj_pos, obj_vel, coop, committed), info


def _committed(name: str, value, k: int) -> np.ndarray | None:
    """None, or (K, 3) float64 rows: finite within +-COMMAND_LIMIT, or holding a NaN (not decided)."""
    if value is None:
        return None
    arr = _numeric(name, value)
    if arr.size == 0 and arr.shape in ((0,), (0, 3)):
        arr = arr.reshape(0, 3)
    if arr.shape != (k, 3):
        raise ObservationError(name, f"must have shape ({k}, 3) like objects_position, got {arr.shape}")
    decided = ~np.isnan(arr).any(axis=1)
    wild = decided & ~(np.abs(arr) <= COMMAND_LIMIT).all(axis=1)
    if wild.any():
        i = int(np.flatnonzero(wild)[0])
        raise ObservationError(
            f"{name}[{i}]", f"must be finite within +-{COMMAND_LIMIT:.0e} m/s^2 or hold a NaN"
        )
    return arr


def _length(value) -> int | None:
    """len(value) of a sequence or array, None when it has none."""
    try:
        return len(value)
    except TypeError:
        return None


def _holds_bool(value) -> bool:
    """A list or tuple (of lists or tuples) holding a bool anywhere: numpy would read True as 1.0."""
    if isinstance(value, (bool, np.bool_)):
        return True
    return isinstance(value, (list, tuple)) and any(map(_holds_bool, value))


def validate_position(value) -> np.ndarray:
    """A global position (3,) m by the input contract (real, finite, |coordinate| <= POSITION_LIMIT), as
    float64; raises :class:`ObservationError` on ``position`` otherwise."""
    return _vector3("position", value, POSITION_LIMIT, "m")


def _numeric(name: str, value) -> np.ndarray:
    """``value`` as a float64 array of real numbers: integer or floating dtypes only (booleans, complex
    numbers, strings and objects are refused naming the field)."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged nested lists and the like
        raise ObservationError(name, f"is not a numeric array ({exc})") from None
    if arr.dtype.kind == "b" or (
        arr.dtype.kind in "iuf" and isinstance(value, (list, tuple)) and _holds_bool(value)
    ):
        raise ObservationError(name, f"must hold real numbers, got booleans ({type(value).__name__})")
    if arr.dtype.kind not in "iuf":
        raise ObservationError(
            name, f"must hold real numbers, got dtype {arr.dtype} ({type(value).__name__})"
        )
    return arr.astype(float, copy=False)


def _check_finite(name: str, arr: np.ndarray, rows: bool) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        where = np.argwhere(bad)[0]
        what = "NaN" if np.isnan(arr[tuple(where)]) else "infinity"
        if rows:
            raise ObservationError(f"{name}[{where[0]}]", f"contains {what}")
        raise ObservationError(name, f"contains {what} (component {where[0]})")


def _vector3(name: str, value, limit: float, unit: str, speed: bool = False) -> np.ndarray:
    if type(value) is np.ndarray and value.dtype is _F64 and value.shape == (3,):
        # Fast path (a float64 3-vector, what flight software passes): three comparisons in Python.
        x, y, z = value.tolist()
        if -limit <= x <= limit and -limit <= y <= limit and -limit <= z <= limit:  # (NaN fails)
            if not speed or math.sqrt(value @ value) <= limit:
                return value
    arr = _numeric(name, value)
    if arr.shape != (3,):
        raise ObservationError(name, f"must have shape (3,), got {arr.shape}")
    size = float(np.abs(arr).max())  # NaN or infinity fail the comparison below
    if speed and size <= limit:  # (no overflow in the square)
        size = math.sqrt(arr @ arr)
    if not size <= limit:
        _check_finite(name, arr, rows=False)
        what = "speed" if speed else "coordinate"
        raise ObservationError(
            name, f"{what} {size:.3g} {unit} is beyond the plausibility limit {limit:.0e} {unit}"
        )
    return arr


def _rows3(name: str, value, limit: float, speed: bool = False) -> np.ndarray:
    """(K, 3) finite rows, each coordinate (or, with ``speed``, each row's norm) within ``limit``."""
    if type(value) is np.ndarray and value.dtype is _F64 and value.ndim == 2 and value.shape[1] == 3:
        arr = value
    else:
        arr = _numeric(name, value)
        if arr.size == 0 and arr.shape in ((0,), (0, 3)):
            arr = arr.reshape(0, 3)
        if arr.ndim != 2 or arr.shape[1] != 3:
            raise ObservationError(name, f"must have shape (K, 3), got {arr.shape}")
    # Fast path: every coordinate within limit / sqrt(3) bounds every norm by the limit.
    if not float(np.abs(arr).max(initial=0.0)) <= (limit / math.sqrt(3.0) if speed else limit):
        _check_finite(name, arr, rows=True)
        beyond = np.any(np.abs(arr) > limit, axis=1)  # checked first: no overflow in the squares
        if speed:
            tame = np.where(beyond[:, None], 0.0, arr)
            beyond |= np.einsum("ij,ij->i", tame, tame) > limit**2
        if beyond.any():
            i = int(np.flatnonzero(beyond)[0])
            what = (
                f"speed beyond the plausibility limit {limit:.0e} m/s"
                if speed
                else f"coordinate beyond the plausibility limit +-{limit:.0e} m"
            )
            raise ObservationError(f"{name}[{i}]", what)
    return arr


def _flags(name: str, value, k: int) -> np.ndarray:
    if type(value) is np.ndarray and value.dtype is _BOOL and value.shape == (k,):
        return value
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ObservationError(name, f"is not an array of booleans ({exc})") from None
    if arr.size == 0 and arr.ndim == 1:
        arr = arr.astype(bool)
    if arr.ndim != 1:
        raise ObservationError(name, f"must have shape (K,), got {arr.shape}")
    if len(arr) != k:
        raise ObservationError(name, f"has {len(arr)} entries but objects_position has {k} rows")
    if arr.dtype.kind in "iu" and np.all((arr == 0) | (arr == 1)):
        arr = arr.astype(bool)
    if arr.dtype.kind != "b":
        raise ObservationError(name, f"must be booleans (True = cooperative UAV), got dtype {arr.dtype}")
    return arr


def _corridor_index(value, n: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ObservationError(
            "corridor_index",
            f"must be an integer (None only with act(..., tracker=RouteTracker(route))), "
            f"got {type(value).__name__} {value!r}",
        )
    index = int(value)
    if not 0 <= index < n:
        raise ObservationError(
            "corridor_index", f"is {index} but the route has {n} corridor(s) (valid: 0 to {n - 1})"
        )
    return index


def _route_fingerprint(corridors) -> tuple | None:
    """Everything the encoder and the shield read from the corridors, as one hashable value (None: not
    fingerprintable).  Scalars as floats, arrays (float64 ndarrays only) as the bytes of each in turn."""
    try:
        kinds, scalars, arrays = [], [], []
        for c in corridors:
            t = type(c)
            kinds.append(t)
            frame = c.frame
            if t is Cylinder:
                scalars += (float(c.length), float(c.radius), float(c.tube_radius))
                arrays += (c.anchor, c.orientation, frame.origin, frame.rotation)
            elif t is Torus:
                scalars += (float(c.radius), float(c.tube_radius), float(c.angle), float(c.major_radius))
                arrays += (c.anchor, c.orientation, c.end_center_, frame.origin, frame.rotation)
            else:
                return None
        chunks = []
        for a in arrays:
            if type(a) is not np.ndarray or a.dtype is not _F64:
                return None
            chunks.append(a.tobytes())
        return tuple(kinds), tuple(scalars), b"".join(chunks)
    except Exception:  # attributes replaced by something odd: validate the slow way
        return None


def _validate_route(route) -> FlightRoute:
    if isinstance(route, Route):
        corridors = route.corridors
    elif isinstance(route, (list, tuple)):
        corridors = route
    else:
        raise ObservationError(
            "route", f"expected a Route or a list of Cylinder/Torus corridors, got {type(route).__name__}"
        )
    if not isinstance(corridors, (list, tuple)) or len(corridors) == 0:
        raise ObservationError("route", "is empty (at least the current corridor is needed)")
    prints = _route_fingerprint(corridors)
    key = None
    if prints is not None:
        key = tuple(map(id, corridors))
        hit = _ROUTE_MEMO.get(key)
        if hit is not None and hit[0] == prints:
            return hit[1]
    for k, c in enumerate(corridors):
        _validate_corridor(k, c)
    try:
        joined = Route(list(corridors))  # re-checks the junctions, also for a given Route
    except ValueError as exc:
        m = re.search(r"corridors (\d+) and (\d+)", str(exc))
        name = f"route[{m.group(2)}]" if m else "route"
        raise ObservationError(name, f"does not continue the corridor before it ({exc})") from None
    info = FlightRoute(joined)
    if key is not None:
        if len(_ROUTE_MEMO) >= _ROUTE_MEMO_SIZE:
            _ROUTE_MEMO.clear()
        _ROUTE_MEMO[key] = (prints, info)  # info holds the corridors: their ids stay theirs while memoised
    return info


def _validate_corridor(k: int, c) -> None:
    name = f"route[{k}]"
    if not isinstance(c, (Cylinder, Torus)):
        raise ObservationError(name, f"is a {type(c).__name__}, expected a Cylinder or a Torus")
    try:
        if isinstance(c, Cylinder):
            rebuilt = Cylinder(c.anchor, c.orientation, c.length, c.radius, roll=c.frame.rotation[:, 0])
        else:
            rebuilt = Torus(c.anchor, c.orientation, c.radius, c.end_center, c.angle)
    except ValueError as exc:
        m = re.match(r"\s*([A-Za-z_]+)", str(exc))
        param = m.group(1) if m and m.group(1) in _PARAM_NAMES else None
        raise ObservationError(f"{name}.{param}" if param else name, str(exc)) from None
    except (TypeError, AttributeError, IndexError) as exc:
        raise ObservationError(name, f"is malformed ({exc})") from None
    # Plausible sizes, then agreement with what the corridor derived at construction (a corridor whose
    # attributes were changed afterwards has a stale frame).
    for param in ("anchor", "end_center"):
        if np.max(np.abs(getattr(rebuilt, param))) > POSITION_LIMIT:
            raise ObservationError(
                f"{name}.{param}", f"coordinate beyond the plausibility limit +-{POSITION_LIMIT:.0e} m"
            )
    for param in ("length", "radius"):
        if float(getattr(rebuilt, param, 0.0)) > POSITION_LIMIT:
            raise ObservationError(f"{name}.{param}", f"beyond the plausibility limit {POSITION_LIMIT:.0e} m")
    orientation = np.asarray(c.orientation, dtype=float)
    if not np.allclose(orientation, rebuilt.orientation, rtol=0.0, atol=1e-9):
        raise ObservationError(
            f"{name}.orientation", f"is not a unit vector (|orientation| = {np.linalg.norm(orientation):.6g})"
        )
    try:
        tube = float(c.tube_radius)
    except (TypeError, ValueError, AttributeError) as exc:
        raise ObservationError(f"{name}.radius", f"tube radius is malformed ({exc})") from None
    if tube != rebuilt.radius:
        raise ObservationError(
            f"{name}.radius", f"radius {rebuilt.radius} and tube_radius {c.tube_radius} disagree"
        )
    same = (
        np.allclose(c.frame.rotation, rebuilt.frame.rotation, rtol=0.0, atol=1e-9)
        and np.allclose(c.frame.origin, rebuilt.frame.origin, rtol=0.0, atol=1e-9)
        and np.allclose(corridor_params(c), corridor_params(rebuilt), rtol=1e-12, atol=1e-9)
    )
    if not same:
        raise ObservationError(
            name,
            "parameters disagree with the corridor's frame (was it modified after "
            "construction? build corridors with the Cylinder/Torus constructors)",
        )


def check_capacity(capacity) -> int | None:
    """``capacity`` (the model's object tokens) as None or an int >= 0; ValueError otherwise."""
    if capacity is None:
        return None
    if isinstance(capacity, bool) or not isinstance(capacity, (int, np.integer)) or capacity < 0:
        raise ValueError(f"object_capacity must be None or an integer >= 0, got {capacity!r}")
    return int(capacity)


@dataclass
class FlightEncoding:
    """One UAV's model input and the frame and sensing it was built from (global frame).

    encoded: the unbatched model input; frame_origin (3,) m and frame_rotation (3, 3) (axes as columns):
    the current corridor's standard local frame; sensed (S,): indices into the observation's objects of
    every sensed object, the to_model the model sees first (nearest first), then the others in index
    order; to_model: how many of them the model sees.
    """

    encoded: EncodedObservation
    frame_origin: np.ndarray
    frame_rotation: np.ndarray
    sensed: np.ndarray
    to_model: int


def encode_validated(
    obs: FlightObservation,
    route: FlightRoute,
    capacity: int | None,
    scenario: Scenario = DEFAULT_SCENARIO,
    limit: int | None = None,
) -> FlightEncoding:
    """The encoding of a validated observation (:func:`validate_flight`) for a model taking ``capacity``
    object tokens (None: every sensed object, at most the nearest ``limit`` of them when ``limit`` is
    given; fewer are not padded)."""
    k = obs.corridor_index
    origin, rot = route.arrays.origin[0, k], route.arrays.rotation[0, k]
    # Sensed objects: all of them for the shield (in any order: the braking-path shield's command does
    # not depend on it), the nearest ``capacity`` (or ``limit``) for the model, sorted only that far.
    offsets, d2, sensed = _sense(obs, scenario.sensing_radius, capacity if capacity is not None else limit)
    # The model's slots: the nearest ``capacity`` (select_sensed's rule; its order is the same for any
    # capacity), padding slots all zero (there may be no object at all).
    slots = capacity if capacity is not None else len(sensed) if limit is None else min(len(sensed), limit)
    to_model = min(slots, len(sensed))
    near = sensed[:to_model]
    # Each slot's offset from the UAV, [velocity, 1] row (global frame) and distance; padding slots zero.
    velocity_rows = np.ones((slots, 4))
    velocity_rows[:to_model, :3] = obs.objects_velocity[near]
    if to_model == slots:
        slot_offsets, distances, valid = offsets[near], np.sqrt(d2[near]), np.ones(slots, bool)
    else:
        velocity_rows[to_model:] = 0.0
        slot_offsets = np.zeros((slots, 3))
        slot_offsets[:to_model] = offsets[near]
        distances = np.zeros(slots)
        np.sqrt(d2[near], out=distances[:to_model])
        valid = np.arange(slots) < to_model
    encoded = encode(
        obs.position,
        obs.velocity,
        origin,
        rot,
        route.tokens[k].copy(),  # (copies: an actor may write to its input, never to the cache)
        route.token_valid[k].copy(),
        slot_offsets,
        velocity_rows,
        distances,
        valid,
        route.object_weights[k],
    )
    return FlightEncoding(encoded, origin, rot, sensed, to_model)


def encode_flight(
    obs: FlightObservation, capacity: int | None = None, scenario: Scenario = DEFAULT_SCENARIO
) -> EncodedObservation:
    """The model input for one UAV (no batch dimensions): frame of the current corridor, corridor tokens
    pre/cur/next/next2 with validity, sensed objects (within ``scenario.sensing_radius``) nearest first,
    the nearest ``capacity`` of them kept (None: all sensed).  Validates ``obs`` first (raises
    :class:`ObservationError`)."""
    valid, route = validate_flight(obs)
    return encode_validated(valid, route, check_capacity(capacity), scenario).encoded


def sensed_objects(obs: FlightObservation, scenario: Scenario = DEFAULT_SCENARIO) -> np.ndarray:
    """Indices into ``obs.objects_*`` of every object the UAV senses, nearest first (what the shield gets)."""
    return _sense(validate_flight(obs)[0], scenario.sensing_radius)[2]


def _sense(
    obs: FlightObservation, sensing_radius: float, nearest: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Offsets (K, 3) m of a validated observation's objects from the UAV (global frame), their squared
    distances (K,) m^2, and the indices of the sensed ones, the ``nearest`` nearest first (None: all of
    them), then the others in index order (select_sensed's rule:
    :func:`~corridor_safe.core.observation.sensed_order`)."""
    offsets = obs.objects_position - obs.position
    squares = offsets * offsets
    d2 = squares[:, 0] + squares[:, 1] + squares[:, 2]  # (dot3's products and order, in fewer calls)
    return offsets, d2, sensed_order(d2, sensing_radius, nearest)
