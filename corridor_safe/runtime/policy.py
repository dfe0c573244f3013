"""Onboard runtime: ``SafePolicy`` = an actor behind the CBF-QP shield, fed by the flight-software view.

One call per UAV per control period::

    policy = SafePolicy(ScriptedActor(), CBFShield())          # or a learned actor (see "Actors")
    action = policy.act(FlightObservation(position, velocity, route, corridor_index,
                                          objects_position, objects_velocity, objects_cooperative))
    fly(action.accel)                                          # global frame, m/s^2, |accel| <= a_max

Pipeline of :meth:`SafePolicy.act`
----------------------------------
1. **Validate** the :class:`FlightObservation` (the input contract, below).  ``mode="strict"`` (default)
   raises :class:`~corridor_safe.core.errors.ObservationError` naming the field and the reason;
   ``mode="fail_safe"`` returns the braking command below with ``status = "fault:<field>"``.
2. **Encode** with :func:`encode_flight`: the very same :func:`corridor_safe.core.observation.encode` and
   :func:`~corridor_safe.core.observation.select_sensed` the simulator uses, so the model sees in flight exactly
   what it saw in training (tested against :meth:`corridor_safe.core.env.CorridorEnv.observe`).
3. **Actor** proposes the nominal global-frame acceleration (timed: ``inference_us``).
4. **Shield** (:class:`corridor_safe.shields.CBFShield`) filters it against the corridor and every sensed
   object (timed: ``shield_us``).  Its status is passed through (``nominal``, ``solved``, ...,
   ``recovery`` for a UAV already outside its corridor: a bounded acceleration back toward the centre
   line).  Without a shield (``shield=None``) the nominal command, limited to the a_max ball, is flown and
   the status is ``"no_shield"``.

Input contract (checked by :meth:`FlightObservation.validate`)
---------------------------------------------------------------
* ``position``, ``velocity``: real numbers of shape exactly (3,), finite, |coordinate| <= 1e6 m and
  speed <= 1e3 m/s (finite but absurd values are sensor faults; they would overflow the geometry).
* ``route``: a :class:`~corridor_safe.core.geometry.Route` or a non-empty list of
  :class:`~corridor_safe.core.geometry.Cylinder` / :class:`~corridor_safe.core.geometry.Torus` (joined into a Route:
  consecutive corridors must meet end plane to start plane with a continuous tangent).  Every corridor is
  re-checked with the geometry constructors (finite anchors, non-zero orientations, positive lengths and
  radii, torus angle in (0, 2 pi), tube radius below the ring radius, ...) and against its own derived
  frame, so a corridor corrupted after construction is caught too; errors name ``route[k].<parameter>``.
  Corridors are treated as immutable: a validated corridor is remembered by the bytes of its parameters,
  so re-validating an unchanged route costs microseconds.
* ``corridor_index``: an integer (not a bool or a float) with 0 <= index < len(route).
* ``objects_position``, ``objects_velocity``: (K, 3), ``objects_cooperative``: (K,) booleans (True = a UAV
  running this shield, which shares the avoidance; False = a non-cooperative object).  K may be 0 (an
  empty list or a (0, 3) array) or large; all three must agree on K.  Objects need not be pre-filtered:
  those farther than the sensing radius (6 m) are ignored, exactly as in the simulator.

Objects and the model's capacity
--------------------------------
The *sensed* objects are those within the sensing radius, ordered nearest first (ties keep input order).
The shield always gets **all** of them.  The model gets the nearest ``object_capacity`` (``None``: all);
beyond the capacity the farthest sensed objects are dropped from the model input only; below it the
object tokens are padded and masked.  This is the rule of :func:`corridor_safe.core.observation.select_sensed`
and of ``CorridorEnv(object_capacity=...)``.

Fail-safe braking (``mode="fail_safe"``, and for faults of the actor or the shield)
----------------------------------------------------------------------------------
``a = -v/|v| * min(h_a, |v|/dt)`` with ``h_a = shield.config.accel_offset`` (the inradius of the
acceleration polytope, inside the a_max ball), using the reported velocity; ``a = 0`` when the velocity
is not a finite 3-vector or is zero.  Always finite with |a| <= h_a <= a_max; it stops without reversing.
``status`` is ``"fault:<field>"`` (e.g. ``"fault:velocity"``, ``"fault:route[2].radius"``), or
``"fault:actor"`` (the actor raised or returned no finite (3,) command) or ``"fault:shield"`` (the shield
raised or returned a command that is not finite or leaves the a_max ball).  In strict mode those raise:
:class:`~corridor_safe.core.errors.ActorError` / :class:`~corridor_safe.core.errors.ShieldError` (exceptions raised
inside the actor or the shield propagate unchanged).

Actors
------
An actor is any object with ``act(encoded, context) -> accel`` (the :class:`Actor` protocol):
``encoded`` is the model input of this one UAV (:class:`EncodedObservation` without batch dimensions:
self_state (6,), corridors (4, 15), corridor_valid (4,), objects (K, 10), object_valid (K,); add a batch
axis with ``encoded.reshape(1)``), ``context`` an :class:`ActorContext` with the validated global-frame
view, and the return value the *global-frame* nominal acceleration (3,) in m/s^2.  Optionally an actor
declares ``object_capacity`` (the number of object tokens its model takes), used when SafePolicy is not
given one.

* :class:`ScriptedActor` wraps :class:`corridor_safe.core.controllers.ScriptedController`, which works on the
  global state (context.observation, context.route_arrays, all sensed objects) and ignores ``encoded``.
* Learned actors subclass :class:`BetaActor` and implement only ``beta_action(encoded) -> (3,)`` in
  [0, 1]^3 (the Beta sample or mean); BetaActor maps it with
  :func:`corridor_safe.core.kinematics.policy_action_to_local_accel` (paper Eq. 12) and rotates it into the global
  frame with the current corridor's frame, exactly as the simulator does.
  :class:`corridor_safe.runtime.onnx_actor.OnnxActor` runs an exported ``.onnx`` file (fp32 or int8) with
  onnxruntime; :meth:`SafePolicy.load` reads such files, and other formats plug in through
  :func:`register_actor_loader` (suffix -> ``loader(path) -> Actor``).

The shipped policy
------------------
``corridor_safe/assets/policy.json`` (the manifest) names the shipped int8 ONNX file and its SHA-256;
:meth:`SafePolicy.default` checks the hash, the observation-spec version and the model's inputs and raises
:class:`~corridor_safe.core.errors.PolicyFileError` naming the file and what is wrong.

Nothing here imports torch; the shield is imported lazily (the core does not depend on it at import).
A SafePolicy (its shield holds OSQP workspaces) is not thread-safe: use one per thread or per UAV.
"""

from __future__ import annotations

import functools
import math
import re
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from corridor_safe.core.controllers import ScriptedController
from corridor_safe.core.errors import ActorError, ObservationError, PolicyUnavailableError, ShieldError
from corridor_safe.core.geometry import Cylinder, Route, RouteArrays, Torus, corridor_params
from corridor_safe.core.kinematics import clip_norm, dot3, fail_safe_braking, policy_action_to_local_accel
from corridor_safe.core.observation import (
    EncodedObservation,
    corridor_token_slots,
    encode_corridors,
    encode_self,
    nearest_first,
    object_features,
    select_sensed,
)
from corridor_safe.core.scenario import DEFAULT_SCENARIO, Scenario

if TYPE_CHECKING:  # the shield is imported lazily at run time
    from corridor_safe.shields import CBFShield

__all__ = [
    "POSITION_LIMIT",
    "SPEED_LIMIT",
    "MODES",
    "ASSETS_DIR",
    "MANIFEST",
    "FlightObservation",
    "encode_flight",
    "sensed_objects",
    "ActorContext",
    "Actor",
    "BetaActor",
    "ScriptedActor",
    "SafeAction",
    "SafePolicy",
    "register_actor_loader",
    "shipped_models",
]

POSITION_LIMIT = 1.0e6  # m: |coordinate| beyond this is a sensor or data fault
SPEED_LIMIT = 1.0e3  # m/s: speeds beyond this are a sensor fault
MODES = ("strict", "fail_safe")
ASSETS_DIR = Path(__file__).resolve().parent.parent / "assets"
_NOMINAL_TOL = 1e-9  # relative slack on the a_max ball when checking the shield's output
_BETA_TOL = 1e-6  # Beta actions may exceed [0, 1] by this much (rounding); clipped


# =========================================================================== the flight-software view
@dataclass
class FlightObservation:
    """What flight software knows about one UAV, in the global frame (SI units).

    position (3,) m; velocity (3,) m/s; route: a Route or a list of Cylinder/Torus; corridor_index: the
    current corridor; objects_position (K, 3) m, objects_velocity (K, 3) m/s and objects_cooperative (K,)
    bool (True = a UAV running this shield, False = a non-cooperative object) of the objects around it
    (K may be 0; those beyond the sensing radius are ignored).  See the module docstring for the contract.
    """

    position: Any
    velocity: Any
    route: Any
    corridor_index: Any
    objects_position: Any = field(default_factory=lambda: np.zeros((0, 3)))
    objects_velocity: Any = field(default_factory=lambda: np.zeros((0, 3)))
    objects_cooperative: Any = field(default_factory=lambda: np.zeros(0, bool))

    def validate(self) -> FlightObservation:
        """Check the input contract; return a normalised copy (float64 / bool numpy arrays, ``route`` a
        :class:`Route`, ``corridor_index`` an int).  Raises :class:`ObservationError` naming the field."""
        return _validate(self)[0]


class _RouteInfo:
    """A validated route with the arrays the encoder and the scripted controller need."""

    __slots__ = ("route", "arrays", "params", "_tokens")

    def __init__(self, route: Route):
        self.route = route
        self.arrays = RouteArrays.stack([route])
        for name in self.arrays.__dataclass_fields__:  # shared by every call: actors get it read-only
            getattr(self.arrays, name).setflags(write=False)
        self.params = self.arrays.params[0]  # (n, 15) global rows, as the simulator's RouteArrays
        self._tokens: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def corridor_tokens(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``corridors`` (4, 15) float32 and ``corridor_valid`` (4,) fields seen from corridor k: the
        tokens pre, cur, next, next2 in corridor k's frame, chosen and encoded as CorridorEnv._set_route
        does (they depend on k alone; read-only, computed once per k)."""
        tokens = self._tokens.get(k)
        if tokens is None:
            index, valid = corridor_token_slots(k, len(self.route))
            tokens = encode_corridors(
                self.arrays.origin[0, k], self.arrays.rotation[0, k], self.params[index], valid
            )
            for a in tokens:
                a.setflags(write=False)
            self._tokens[k] = tokens
        return tokens


_ROUTE_MEMO: dict = {}
_ROUTE_MEMO_SIZE = 64
_PARAM_NAMES = ("anchor", "orientation", "length", "radius", "roll", "end_center", "angle")


def _validate(obs: FlightObservation) -> tuple[FlightObservation, _RouteInfo]:
    if not isinstance(obs, FlightObservation):
        raise ObservationError("<observation>", f"expected a FlightObservation, got {type(obs).__name__}")
    position = _vector3("position", obs.position, POSITION_LIMIT, "m")
    velocity = _vector3("velocity", obs.velocity, SPEED_LIMIT, "m/s", speed=True)
    info = _validate_route(obs.route)
    index = _corridor_index(obs.corridor_index, len(info.route))
    obj_pos = _rows3("objects_position", obs.objects_position, None, POSITION_LIMIT)
    obj_vel = _rows3("objects_velocity", obs.objects_velocity, len(obj_pos), SPEED_LIMIT, speed=True)
    k = len(obj_pos)
    coop = _flags("objects_cooperative", obs.objects_cooperative, k)
    return FlightObservation(position, velocity, info.route, index, obj_pos, obj_vel, coop), info


def _numeric(name: str, value) -> np.ndarray:
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged nested lists and the like
        raise ObservationError(name, f"is not a numeric array ({exc})") from None
    if arr.dtype.kind not in "biuf":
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


def _rows3(name: str, value, k: int | None, limit: float, speed: bool = False) -> np.ndarray:
    """(K, 3) finite rows, each coordinate (or, with ``speed``, each row's norm) within ``limit``."""
    arr = _numeric(name, value)
    if arr.size == 0 and arr.shape in ((0,), (0, 3)):
        arr = arr.reshape(0, 3)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ObservationError(name, f"must have shape (K, 3), got {arr.shape}")
    if k is not None and len(arr) != k:
        raise ObservationError(name, f"has {len(arr)} rows but objects_position has {k}")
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
        raise ObservationError("corridor_index", f"must be an integer, got {type(value).__name__} {value!r}")
    index = int(value)
    if not 0 <= index < n:
        raise ObservationError(
            "corridor_index", f"is {index} but the route has {n} corridor(s) (valid: 0 to {n - 1})"
        )
    return index


def _route_fingerprint(corridors) -> tuple | None:
    """Everything the encoder and the shield read from the corridors, as one hashable value (None: not
    fingerprintable).  Scalars as floats, arrays as the bytes of one concatenation."""
    try:
        kinds, scalars, arrays = [], [], []
        for c in corridors:
            t = type(c)
            kinds.append(t)
            if t is Cylinder:
                scalars += (float(c.length), float(c.radius), float(c.tube_radius))
                arrays += (c.anchor, c.orientation, c.frame.origin, c.frame.rotation)
            elif t is Torus:
                scalars += (float(c.radius), float(c.tube_radius), float(c.angle), float(c.major_radius))
                arrays += (c.anchor, c.orientation, c.end_center_, c.frame.origin, c.frame.rotation)
            else:
                return None
        for a in arrays:
            if type(a) is not np.ndarray or a.dtype != float:
                return None
        return tuple(kinds), tuple(scalars), b"".join([a.tobytes() for a in arrays])
    except Exception:  # attributes replaced by something odd: validate the slow way
        return None


def _validate_route(route) -> _RouteInfo:
    if isinstance(route, Route):
        corridors, given = route.corridors, route
    elif isinstance(route, (list, tuple)):
        corridors, given = route, None
    else:
        raise ObservationError(
            "route", f"expected a Route or a list of Cylinder/Torus corridors, got {type(route).__name__}"
        )
    if not isinstance(corridors, (list, tuple)) or len(corridors) == 0:
        raise ObservationError("route", "is empty (at least the current corridor is needed)")
    prints = _route_fingerprint(corridors)
    key = None
    if prints is not None:
        key = (id(given) if given is not None else None, tuple(map(id, corridors)), prints)
        hit = _ROUTE_MEMO.get(key)
        if hit is not None and (given is None or hit.route is given):
            return hit
    for k, c in enumerate(corridors):
        _validate_corridor(k, c)
    try:
        joined = Route(list(corridors))  # re-checks the junctions, also for a given Route
    except ValueError as exc:
        m = re.search(r"corridors (\d+) and (\d+)", str(exc))
        name = f"route[{m.group(2)}]" if m else "route"
        raise ObservationError(name, f"does not continue the corridor before it ({exc})") from None
    info = _RouteInfo(given if given is not None else joined)
    if key is not None:
        if len(_ROUTE_MEMO) >= _ROUTE_MEMO_SIZE:
            _ROUTE_MEMO.clear()
        _ROUTE_MEMO[key] = info  # holds the corridors, so their ids stay theirs while memoised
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


# =========================================================================== encoding
@dataclass
class _Prepared:
    encoded: EncodedObservation
    frame_origin: np.ndarray
    frame_rotation: np.ndarray
    sensed: np.ndarray  # (S,) every sensed object, nearest first (indices into the observation)
    to_model: int  # how many of them the model sees


def _prepare(obs: FlightObservation, info: _RouteInfo, capacity: int | None, scenario: Scenario) -> _Prepared:
    k = obs.corridor_index
    ra = info.arrays
    origin, rot = ra.origin[0, k], ra.rotation[0, k]
    corridors, cvalid = info.corridor_tokens(k)
    # Sensed objects: all of them for the shield, the nearest ``capacity`` for the model.
    n_obj = len(obs.objects_position)
    offsets = obs.objects_position - obs.position  # (global frame)
    d2 = dot3(offsets, offsets)
    order, ok, _ = nearest_first(d2, np.ones(n_obj, bool), scenario.sensing_radius)  # (select_sensed's rule)
    sensed = order[ok]
    # The model's slots: the nearest ``capacity`` (select_sensed's rule; its order is the same for any
    # capacity), padding slots pointing at an extra all-zero row (there may be no object at all).
    slots = len(sensed) if capacity is None else capacity
    to_model = min(slots, len(sensed))
    rows = np.full(slots, n_obj)
    rows[:to_model] = sensed[:to_model]
    ok = np.arange(slots) < to_model
    # As CorridorEnv.observe composes the fields: each slot's offset from the UAV, [velocity, 1] row (global
    # frame) and squared distance, gathered from a table whose extra last row is all zero.
    table = np.zeros((n_obj + 1, 8))
    table[:n_obj, :3] = offsets
    table[:n_obj, 3:6] = obs.objects_velocity
    table[:n_obj, 6] = 1.0
    table[:n_obj, 7] = d2
    picked = table[rows]
    objects = object_features(picked[:, :3], picked[:, 3:7], np.sqrt(picked[:, 7]), obs.velocity, rot)
    encoded = EncodedObservation(
        encode_self(obs.position, obs.velocity, origin, rot), corridors.copy(), cvalid.copy(), objects, ok
    )  # (copies: an actor may write to its input, never to the cache)
    return _Prepared(encoded, origin, rot, sensed, to_model)


def encode_flight(
    obs: FlightObservation, capacity: int | None = None, scenario: Scenario = DEFAULT_SCENARIO
) -> EncodedObservation:
    """The model input for one UAV (no batch dimensions), built from the flight-software view with the
    simulator's own encoder: frame of the current corridor, corridor tokens pre/cur/next/next2 with
    validity, sensed objects (within ``scenario.sensing_radius``) nearest first, the nearest ``capacity``
    of them kept (None: all sensed).  Validates ``obs`` first (raises :class:`ObservationError`)."""
    valid, info = _validate(obs)
    return _prepare(valid, info, _check_capacity(capacity), scenario).encoded


def sensed_objects(obs: FlightObservation, scenario: Scenario = DEFAULT_SCENARIO) -> np.ndarray:
    """Indices into ``obs.objects_*`` of every object the UAV senses, nearest first (what the shield gets)."""
    valid, _ = _validate(obs)
    present = np.ones(len(valid.objects_position), bool)
    order, ok = select_sensed(valid.position, valid.objects_position, present, scenario.sensing_radius, None)
    return order[ok]


def _check_capacity(capacity) -> int | None:
    if capacity is None:
        return None
    if isinstance(capacity, bool) or not isinstance(capacity, (int, np.integer)) or capacity < 0:
        raise ValueError(f"object_capacity must be None or an integer >= 0, got {capacity!r}")
    return int(capacity)


# =========================================================================== actors
@dataclass(frozen=True)
class ActorContext:
    """What an actor may use besides the model input.  Global frame, validated.

    observation:    the validated :class:`FlightObservation` (numpy arrays, ``route`` a Route).
    route_arrays:   the route as one row of :class:`~corridor_safe.core.geometry.RouteArrays` (E = 1; read-only,
                    shared between calls).
    frame_origin:   (3,) origin of the current corridor's standard local frame.
    frame_rotation: (3, 3) its local axes as columns: ``global = frame_rotation @ local`` for vectors.
    sensed:         (S,) indices into ``observation.objects_*`` of every sensed object, nearest first.
    scenario:       the scenario parameters (a_max, dt, ...).
    """

    observation: FlightObservation
    route_arrays: RouteArrays
    frame_origin: np.ndarray
    frame_rotation: np.ndarray
    sensed: np.ndarray
    scenario: Scenario


@runtime_checkable
class Actor(Protocol):
    """Proposes the nominal acceleration of one UAV.

    ``act(encoded, context)`` returns the global-frame acceleration (3,) in m/s^2.  ``encoded`` is the
    unbatched model input (see :func:`encode_flight`); ``context`` the global view (:class:`ActorContext`).
    Learned actors subclass :class:`BetaActor`; the scripted controller is :class:`ScriptedActor`.
    An actor may also define ``object_capacity`` (int or None): the object tokens its model takes.
    """

    def act(self, encoded: EncodedObservation, context: ActorContext) -> np.ndarray: ...


class BetaActor(ABC):
    """Base of learned actors: the model maps the encoded observation to a Beta-domain action in [0, 1]^3
    (a sample or the Beta mean); this class turns it into the global-frame acceleration exactly as the
    simulator does (paper Eq. 12 in the current corridor's frame, then rotated to global).

    :class:`corridor_safe.runtime.onnx_actor.OnnxActor` is one; others implement :meth:`beta_action` and, for a
    file format, register a loader with :func:`register_actor_loader`.
    """

    object_capacity: int | None = None

    @abstractmethod
    def beta_action(self, encoded: EncodedObservation) -> np.ndarray:
        """(3,) action in [0, 1]^3 for one UAV's unbatched model input."""

    def act(self, encoded: EncodedObservation, context: ActorContext) -> np.ndarray:
        u = _three_finite(self.beta_action(encoded), "beta_action", "3 finite numbers in [0, 1]")
        if not (u.min() >= -_BETA_TOL and u.max() <= 1.0 + _BETA_TOL):
            raise ActorError(f"beta_action must lie in [0, 1]^3, got {u.tolist()}")
        local = policy_action_to_local_accel(np.clip(u, 0.0, 1.0), context.scenario)
        return context.frame_rotation @ local


@dataclass
class ScriptedActor:
    """The scripted corridor follower as an actor.  It uses the global state (context) and every sensed
    object, as :class:`~corridor_safe.core.controllers.ScriptedController` does in the simulator; it ignores the
    encoded observation."""

    controller: ScriptedController = field(default_factory=ScriptedController)
    object_capacity: int | None = None

    def act(self, encoded: EncodedObservation, context: ActorContext) -> np.ndarray:
        obs = context.observation
        idx = context.sensed
        accel = self.controller.act_arrays(
            obs.position[None, None],
            obs.velocity[None, None],
            context.route_arrays,
            np.array([[obs.corridor_index]]),
            obs.objects_position[idx][None, None],
            obs.objects_velocity[idx][None, None],
            np.ones((1, 1, len(idx)), bool),
        )
        return accel[0, 0]


# =========================================================================== the runtime
@dataclass
class SafeAction:
    """What :meth:`SafePolicy.act` decided.  Accelerations global frame, m/s^2; times in microseconds.

    accel:        the acceleration to fly (finite, |accel| <= a_max).
    nominal:      the actor's proposal (zeros when there was none: a fault).
    intervened:   the shield changed the command (or a fault replaced it by braking).
    slack:        slack the shield used on soft (mobile-NCFO) rows.
    status:       the shield's status (:data:`corridor_safe.shields.STATUSES`), ``"no_shield"``, or
                  ``"fault:<field>"`` (fail_safe mode; see the module docstring).
    inference_us: time in the actor; shield_us: time in ``CBFShield.filter`` (rows, QP, re-check);
                  encode_us: validation and encoding.
    state_safe:   the shield found the current state in its safe set (None without a shield).
    objects_sensed / objects_to_model: sensed objects (all go to the shield) / those given to the model.
    solve_us:     time inside the QP solver(s), part of shield_us.
    """

    accel: np.ndarray
    nominal: np.ndarray
    intervened: bool
    slack: float
    status: str
    inference_us: float
    shield_us: float
    state_safe: bool | None
    encode_us: float = 0.0
    objects_sensed: int = 0
    objects_to_model: int = 0
    solve_us: float = 0.0

    @property
    def fault(self) -> str | None:
        """The faulty field ("velocity", "route[2].radius", "actor", ...) or None."""
        return self.status[len("fault:") :] if self.status.startswith("fault:") else None


def _load_onnx(path: Path):
    from .onnx_actor import OnnxActor

    return OnnxActor(path)


_LOADERS: dict[str, Callable[[Path], Any]] = {".onnx": _load_onnx}
MANIFEST = "policy.json"


def shipped_models() -> dict[str, tuple[Path, str]]:
    """The shipped model files from the manifest ``assets/policy.json``: precision label -> (file, SHA-256).
    Raises :class:`~corridor_safe.core.errors.PolicyFileError` naming the manifest when it is missing or bad."""
    import json

    from corridor_safe.core.errors import PolicyFileError

    manifest = ASSETS_DIR / MANIFEST
    try:
        entries = json.loads(manifest.read_text())["models"]
        return {label: (ASSETS_DIR / e["file"], str(e["sha256"])) for label, e in entries.items()}
    except FileNotFoundError:
        raise PolicyFileError(manifest, "does not exist: this installation ships no policy") from None
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise PolicyFileError(manifest, f"is not a valid manifest ({exc!r})") from None


def register_actor_loader(suffix: str, loader: Callable[[Path], Any]) -> None:
    """Let :meth:`SafePolicy.load` read files ending in ``suffix`` (e.g. ``".pt"``) with
    ``loader(path) -> Actor`` (``".onnx"`` is built in)."""
    if not suffix.startswith("."):
        raise ValueError(f"suffix must start with '.', got {suffix!r}")
    _LOADERS[suffix.lower()] = loader


def _shield_argument(shield):
    """``"default"`` -> a fresh ``CBFShield()``; anything else (a shield, or None) as given."""
    if shield != "default":
        return shield
    from corridor_safe.shields import CBFShield

    return CBFShield()


class SafePolicy:
    """An actor behind the CBF-QP shield (see the module docstring).

    ``SafePolicy(actor, shield=None, mode="strict", object_capacity=None)``: ``shield=None`` flies the
    actor unshielded (status ``"no_shield"``); ``mode`` "strict" raises on malformed input, "fail_safe"
    brakes; ``object_capacity`` the model's object tokens (None: the actor's ``object_capacity``, else all
    sensed).
    """

    def __init__(
        self,
        actor,
        shield: CBFShield | None = None,
        mode: str = "strict",
        object_capacity: int | None = None,
    ):
        if not callable(getattr(actor, "act", None)):
            raise TypeError(
                f"actor must have act(encoded, context) (the Actor protocol), got {type(actor).__name__}"
            )
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if shield is not None and not callable(getattr(shield, "filter", None)):
            raise TypeError(
                f"shield must be a CBFShield (or None for no shield), got {type(shield).__name__}"
            )
        self.actor = actor
        self.shield = shield
        self.mode = mode
        if object_capacity is None:
            object_capacity = getattr(actor, "object_capacity", None)
        self.object_capacity = _check_capacity(object_capacity)
        if shield is not None:
            config = shield.config
        else:
            from corridor_safe.shields import (
                ShieldConfig,
            )  # only for the braking authority of the fail-safe command

            config = ShieldConfig()
        self.scenario: Scenario = config.scenario
        self.braking_accel = float(config.accel_offset)  # h_a, inside the a_max ball

    # ------------------------------------------------------------------ constructors
    @classmethod
    def scripted(cls, shield: Any = "default", mode: str = "strict") -> SafePolicy:
        """The scripted controller under the shield (``shield="default"``: ``CBFShield()``)."""
        return cls(ScriptedActor(), _shield_argument(shield), mode)

    @classmethod
    def load(
        cls, path, shield: Any = "default", mode: str = "strict", object_capacity: int | None = None
    ) -> SafePolicy:
        """A policy from a model file (``.onnx``: :class:`~corridor_safe.runtime.onnx_actor.OnnxActor`), under
        ``CBFShield()`` unless ``shield`` is given (None: unshielded).

        Raises :class:`~corridor_safe.core.errors.PolicyFileError` for a missing, unreadable or mismatched file
        and :class:`PolicyUnavailableError` for a format without a loader.
        """
        from corridor_safe.core.errors import PolicyFileError

        p = Path(path)
        if not p.is_file():
            raise PolicyFileError(p, "does not exist")
        loader = _LOADERS.get(p.suffix.lower())
        if loader is None:
            raise PolicyUnavailableError(
                f"cannot load policy file {str(p)!r}: no loader for {p.suffix or 'suffix-less'!r} files "
                f"(registered formats: {', '.join(sorted(_LOADERS))}). Export a checkpoint with "
                f"'corridor-safe export', or use SafePolicy(actor, shield) with your own Actor."
            )
        return cls(loader(p), _shield_argument(shield), mode, object_capacity)

    @classmethod
    def default(cls, shield: Any = "default", mode: str = "strict", precision: str = "int8") -> SafePolicy:
        """The shipped policy (``corridor_safe/assets/``, ``precision`` "int8" or "fp32") under the shield.

        Reads the manifest ``policy.json``, checks the model file's SHA-256 against it, then its metadata
        and inputs (:class:`~corridor_safe.runtime.onnx_actor.OnnxActor`); raises
        :class:`~corridor_safe.core.errors.PolicyFileError` naming the file and what is wrong.
        """
        from corridor_safe.core.errors import PolicyFileError
        from .onnx_actor import OnnxActor

        models = shipped_models()
        if precision not in models:
            raise PolicyFileError(
                ASSETS_DIR / MANIFEST,
                f"has no entry for precision {precision!r} (shipped: {', '.join(models)})",
            )
        file, digest = models[precision]
        actor = OnnxActor(file, expected_sha256=digest)
        return cls(actor, _shield_argument(shield), mode)

    # ------------------------------------------------------------------ one control period
    def act(self, observation: FlightObservation) -> SafeAction:
        """The acceleration to fly for one UAV (see the module docstring for every step and status)."""
        strict = self.mode == "strict"
        t0 = time.perf_counter()
        try:
            obs, info = _validate(observation)
        except ObservationError as err:
            if strict:
                raise
            return self._fault(observation, err.field, t0)
        prepared = _prepare(obs, info, self.object_capacity, self.scenario)
        context = ActorContext(
            obs, info.arrays, prepared.frame_origin, prepared.frame_rotation, prepared.sensed, self.scenario
        )
        t1 = time.perf_counter()
        encode_us = (t1 - t0) * 1e6
        counts = dict(objects_sensed=len(prepared.sensed), objects_to_model=prepared.to_model)
        try:
            nominal = _actor_output(self.actor.act(prepared.encoded, context))
        except Exception:
            if strict:
                raise
            return self._fault(observation, "actor", t0, encode_us=encode_us, **counts)
        t2 = time.perf_counter()
        inference_us = (t2 - t1) * 1e6
        a_max = self.scenario.a_max
        if self.shield is None:
            return SafeAction(
                clip_norm(nominal, a_max),
                nominal,
                False,
                0.0,
                "no_shield",
                inference_us,
                0.0,
                None,
                encode_us,
                **counts,
            )
        idx = prepared.sensed
        obj_vel = obs.objects_velocity[idx]
        coop = obs.objects_cooperative[idx]
        try:
            result = self.shield.filter(
                obs.position,
                obs.velocity,
                nominal,
                obs.route,
                obs.corridor_index,
                obs.objects_position[idx],
                obj_vel,
                coop,
                _mobile_flags()(obj_vel, coop),
            )
            accel = np.asarray(result.accel, dtype=float).reshape(-1)
            if accel.shape != (3,) or not math.sqrt(accel @ accel) <= a_max * (
                1.0 + _NOMINAL_TOL
            ):  # (NaN fails)
                raise ShieldError(
                    f"shield returned {accel.tolist()} (status {result.status!r}): not a finite "
                    f"acceleration within |a| <= a_max = {a_max}"
                )
        except Exception:
            if strict:
                raise
            return self._fault(
                observation,
                "shield",
                t0,
                nominal=nominal,
                encode_us=encode_us,
                inference_us=inference_us,
                **counts,
            )
        shield_us = (time.perf_counter() - t2) * 1e6
        return SafeAction(
            accel,
            nominal,
            bool(result.intervened),
            float(result.slack),
            str(result.status),
            inference_us,
            shield_us,
            bool(result.state_safe),
            encode_us,
            **counts,
            solve_us=float(getattr(result, "solve_us", 0.0)),
        )

    def _fault(
        self,
        observation,
        name: str,
        t0: float,
        nominal=None,
        encode_us: float | None = None,
        inference_us: float = 0.0,
        objects_sensed: int = 0,
        objects_to_model: int = 0,
    ) -> SafeAction:
        velocity = getattr(observation, "velocity", None)
        accel = fail_safe_braking(velocity, self.braking_accel, self.scenario.dt)
        if encode_us is None:
            encode_us = (time.perf_counter() - t0) * 1e6
        return SafeAction(
            accel,
            np.zeros(3) if nominal is None else nominal,
            True,
            0.0,
            f"fault:{name}",
            inference_us,
            0.0,
            False,
            encode_us,
            objects_sensed,
            objects_to_model,
        )


@functools.cache
def _mobile_flags():
    """:func:`corridor_safe.shields.mobile_flags` (the core does not import the shield at import time)."""
    from corridor_safe.shields import mobile_flags

    return mobile_flags


def _three_finite(raw, source: str, expected: str) -> np.ndarray:
    """``raw`` as 3 finite floats, or ActorError saying what ``source`` returned instead of ``expected``."""
    try:
        a = np.asarray(raw, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ActorError(f"{source} returned {type(raw).__name__}, not {expected} ({exc})") from None
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ActorError(f"{source} must return {expected}, got {a.tolist()}")
    return a


def _actor_output(raw) -> np.ndarray:
    return _three_finite(raw, "actor", "a finite (3,) global acceleration")
