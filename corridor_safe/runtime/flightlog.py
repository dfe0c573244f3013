"""Flight logs: every :meth:`SafePolicy.act() <corridor_safe.runtime.policy.SafePolicy.act>` call recorded
to an MCAP file, and replayed bit for bit.

Recording::

    with FlightRecorder("flight.mcap", policy):      # attaches itself to the policy
        action = policy.act(observation)              # each call is written to the log

Nothing is written while no recorder is attached (``policy.recorder is None``: one attribute test per
call) and nothing goes to stdout.  The log is written to ``<path>.partial`` and renamed to ``<path>``
when the recorder closes normally; a recording interrupted by an exception is finished (a readable MCAP
of the calls made until then) and left at ``<path>.partial``, so ``<path>`` only ever holds a complete
log.  A process killed while recording leaves an unfinished ``<path>.partial`` (its complete chunks readable)
and nothing at ``<path>``.
Recording costs the time of one validation and encoding more per call (repeated to log the model input)
and the JSON encoding of the message; it is not meant for the tightest loops.

File layout (MCAP, zstd-compressed chunks; one channel per message kind, message encoding ``json`` with
schema encoding ``jsonschema``, MCAP well-known encodings that Foxglove decodes; the schemas keep to the
part of JSON Schema Foxglove's reader takes, see ``_SCHEMAS``)
---------------------------------------------------------------------------------------------------------
* ``/corridor_safe/policy`` (one message, first): the actor (``{"kind": "onnx", "path", "sha256",
  "metadata"}``, ``{"kind": "scripted", "controller": {...}}`` or ``{"kind": "other", "type"}``), the
  shield (``null`` or ``{"backend", "closed_form", "config": {...}}``), the scenario, ``mode``,
  ``object_capacity``, the corridor_safe version.  Also in the file's metadata record
  ``corridor_safe.policy``.
* ``/corridor_safe/route`` (one message per distinct route, before the first call on it):
  ``{"route_id", "given_as_route", "corridors": [...]}``, each corridor with every attribute the encoder
  and the shield read (anchor, orientation, sizes, its frame's rotation and origin), so the replayed
  route is the recorded one bit for bit.
* ``/corridor_safe/act`` (one message per call): ``call`` (0, 1, ...), ``tags`` (e.g. ``env``, ``uav``,
  ``step`` in simulated flights), ``observation`` (the validated FlightObservation: ``position``,
  ``velocity`` [m, m/s, global frame], ``route_id``, ``corridor_index``, ``objects_position``,
  ``objects_velocity``, ``objects_cooperative``) or, when validation failed, ``observation_raw`` (each
  field as ``{"dtype", "value"}`` or, when it is no array, ``{"repr"}``), ``encoded`` (the model input:
  ``self_state``, ``corridors``, ``corridor_valid``, ``objects``, ``object_valid``; null when the
  observation was invalid), ``action`` (``accel``, ``nominal`` [m/s^2, global frame], ``status``,
  ``intervened``, ``slack``, ``state_safe``, ``objects_sensed``, ``objects_to_model``; null when
  ``act`` raised), ``error`` (``{"type", "message"}`` when ``act`` raised, strict mode) and ``timing_us``
  (``encode``, ``inference``, ``shield``, ``solve`` and ``act``, the whole call, in microseconds).

Numbers are JSON numbers written with the shortest representation that reads back to the same float64
(float32 model inputs widen exactly), so a log holds the exact values; a non-finite number (a faulty
sensor reading) is written as the string ``"NaN"``, ``"Infinity"`` or ``"-Infinity"``.  Message log
times are wall-clock nanoseconds since the Unix epoch.

Replay (:func:`replay`, ``corridor-safe replay LOG.mcap``) rebuilds the policy from the policy message
(the model file checked against its recorded SHA-256, or one given with ``--model``; the shield from its
recorded config), feeds that one fresh policy every recorded observation in the recorded order (a
shield's solver workspaces may carry state from one call to the next, as in flight), and compares the
encoded input, the action and the error bit for bit (timings are not compared).  ``evaluate --record``
gives each setting its own fresh policy and log, so each log replays on its own.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.metadata
import json
import logging
import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from corridor_safe.core.controllers import ScriptedController
from corridor_safe.core.errors import ObservationError, PolicyFileError
from corridor_safe.core.geometry import Cylinder, RigidTransform, Route, Torus
from corridor_safe.core.io import atomic_path
from corridor_safe.core.scenario import Scenario
from corridor_safe.shields import BACKUP_STATUSES, CBFShield, ShieldConfig

from .actors import ScriptedActor, load_actor
from .evaluation import SafePolicyController
from .flight import FlightObservation, encode_validated, validate_flight
from .onnx_actor import OnnxActor, file_sha256
from .policy import SafePolicy
from .render import TUBE_ALPHA, TUBE_COLORS, tube_surface

__all__ = [
    "LOG_FORMAT",
    "LOG_VERSION",
    "TOPIC_POLICY",
    "TOPIC_ROUTE",
    "TOPIC_ACT",
    "FlightRecorder",
    "FlightLog",
    "read_flight_log",
    "policy_from_log",
    "Difference",
    "ReplayReport",
    "replay",
    "RecordedEvaluation",
    "record_file",
    "STATUS_COLORS",
    "status_group",
    "describe_policy",
    "write_log_snapshot",
    "add_record_argument",
    "add_render_log_argument",
    "cmd_render_log",
    "add_replay_parser",
    "cmd_replay",
]

logger = logging.getLogger(__name__)

LOG_FORMAT = "corridor_safe.flightlog"
LOG_VERSION = 1
TOPIC_POLICY = "/corridor_safe/policy"
TOPIC_ROUTE = "/corridor_safe/route"
TOPIC_ACT = "/corridor_safe/act"
PARTIAL_SUFFIX = ".partial"
_EXTRA_HINT = "flight logs need the log extra: pip install 'corridor-safe[log]'"

# Message schemas, in the subset of JSON Schema that Foxglove's reader turns into datatypes: one type per
# field ("object" with its "properties", "array" of scalars or objects, "number", "integer", "string",
# "boolean"), so a field that may be null (an invalid observation, a call that raised) is declared by its
# non-null type, and nested arrays ((K, 3) objects, (3, 3) rotations, the (4, 15) corridor tokens) are left
# undeclared: they are in every message, outside the datatypes.  A "number" may hold a non-finite value's
# string ("NaN", "Infinity", "-Infinity").
_NUMBER = {"type": "number"}
_INTEGER = {"type": "integer"}
_STRING = {"type": "string"}
_BOOLEAN = {"type": "boolean"}
_VECTOR = {"type": "array", "items": _NUMBER}
_FLAGS = {"type": "array", "items": _BOOLEAN}


def _object(**properties) -> dict:
    return {"type": "object", "properties": properties}


_SCHEMAS = {
    TOPIC_POLICY: dict(
        title="corridor_safe.flightlog.Policy",
        **_object(
            format=_STRING,
            version=_INTEGER,
            corridor_safe_version=_STRING,
            actor=_object(kind=_STRING, path=_STRING, sha256=_STRING, type=_STRING, metadata=_object()),
            shield=_object(backend=_STRING, closed_form=_BOOLEAN, config=_object()),
            scenario=_object(),
            mode=_STRING,
            object_capacity=_INTEGER,
        ),
    ),
    TOPIC_ROUTE: dict(
        title="corridor_safe.flightlog.Route",
        **_object(
            route_id=_INTEGER,
            given_as_route=_BOOLEAN,
            corridors={
                "type": "array",
                "items": _object(
                    kind=_STRING,
                    anchor=_VECTOR,
                    orientation=_VECTOR,
                    length=_NUMBER,
                    radius=_NUMBER,
                    tube_radius=_NUMBER,
                    end_center=_VECTOR,
                    angle=_NUMBER,
                    major_radius=_NUMBER,
                    frame_origin=_VECTOR,
                ),
            },
        ),
    ),
    TOPIC_ACT: dict(
        title="corridor_safe.flightlog.Act",
        **_object(
            call=_INTEGER,
            tags=_object(),
            observation=_object(
                position=_VECTOR,
                velocity=_VECTOR,
                route_id=_INTEGER,
                corridor_index=_INTEGER,
                objects_cooperative=_FLAGS,
            ),
            observation_raw=_object(),
            encoded=_object(self_state=_VECTOR, corridor_valid=_FLAGS, object_valid=_FLAGS),
            action=_object(
                accel=_VECTOR,
                nominal=_VECTOR,
                status=_STRING,
                intervened=_BOOLEAN,
                slack=_NUMBER,
                state_safe=_BOOLEAN,
                objects_sensed=_INTEGER,
                objects_to_model=_INTEGER,
            ),
            error=_object(type=_STRING, message=_STRING),
            timing_us=_object(act=_NUMBER, encode=_NUMBER, inference=_NUMBER, shield=_NUMBER, solve=_NUMBER),
        ),
    ),
}
_OBSERVATION_FIELDS = tuple(f.name for f in dataclasses.fields(FlightObservation))


def _import_mcap():
    """The ``mcap`` package (an optional extra): its writer, its sequential reader and its records."""
    try:
        from mcap import records
        from mcap.stream_reader import StreamReader
        from mcap.writer import Writer
    except ImportError:
        raise ModuleNotFoundError(_EXTRA_HINT, name="mcap") from None
    return Writer, StreamReader, records


# --------------------------------------------------------------------------- exact JSON values
def _number(x: float) -> float | str:
    if math.isfinite(x):
        return x
    return "NaN" if math.isnan(x) else ("Infinity" if x > 0 else "-Infinity")


def _json_array(a) -> Any:
    """A numpy array or a scalar (None stays None) as nested lists of exact JSON numbers (non-finite ones
    as strings)."""
    if a is None or isinstance(a, str):
        return a
    a = np.asarray(a)
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        return _map_floats(a.tolist())
    return a.tolist()


def _map_floats(value):
    if isinstance(value, list):
        return [_map_floats(v) for v in value]
    return _number(value) if isinstance(value, float) else value


def _floats(value, dtype=float) -> np.ndarray:
    """Nested JSON lists back to an array (the non-finite strings included)."""
    return np.asarray(value, dtype=dtype)


def _same(a, b) -> bool:
    """Bit-for-bit equality of two exact JSON values (-0.0 differs from 0.0; "NaN" equals "NaN")."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b


def _first_mismatch(a, b, where: str) -> str:
    """Where inside two values they first differ, e.g. ``action.accel[1]``."""
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            if not _same(x, y):
                return _first_mismatch(x, y, f"{where}[{i}]")
    if isinstance(a, dict) and isinstance(b, dict) and a.keys() == b.keys():
        for k in a:
            if not _same(a[k], b[k]):
                return _first_mismatch(a[k], b[k], f"{where}.{k}")
    return where


# --------------------------------------------------------------------------- what is logged
def _corridor_record(c) -> dict:
    common = {
        "anchor": _json_array(c.anchor),
        "orientation": _json_array(c.orientation),
        "radius": _number(float(c.radius)),
        "tube_radius": _number(float(c.tube_radius)),
        "frame_rotation": _json_array(c.frame.rotation),
        "frame_origin": _json_array(c.frame.origin),
    }
    if type(c) is Cylinder:
        return {"kind": "cylinder", "length": _number(float(c.length)), **common}
    if type(c) is Torus:
        return {
            "kind": "torus",
            "end_center": _json_array(c.end_center_),
            "angle": _number(float(c.angle)),
            "major_radius": _number(float(c.major_radius)),
            **common,
        }
    raise TypeError(f"not a Cylinder or Torus: {type(c).__name__}")


def _corridor_from_record(r: dict):
    """The recorded corridor with every attribute exactly as recorded (no re-derivation, which could
    move a frame by a rounding step; replayed observations are validated by SafePolicy as in flight)."""
    kind = Cylinder if r["kind"] == "cylinder" else Torus
    c = kind.__new__(kind)
    c.anchor, c.orientation = _floats(r["anchor"]), _floats(r["orientation"])
    c.radius, c.tube_radius = float(r["radius"]), float(r["tube_radius"])
    c.frame = RigidTransform(rotation=_floats(r["frame_rotation"]), origin=_floats(r["frame_origin"]))
    if kind is Cylinder:
        c.length = float(r["length"])
    else:
        c.end_center_, c.angle, c.major_radius = (
            _floats(r["end_center"]),
            float(r["angle"]),
            float(r["major_radius"]),
        )
    return c


def _raw_field(value) -> dict:
    """An observation field that failed validation, as exactly as it can be kept."""
    try:
        arr = np.asarray(value)
        if arr.dtype.kind in "biuf":
            return {"dtype": str(arr.dtype), "value": _json_array(arr)}
    except (TypeError, ValueError):
        pass
    return {"repr": repr(value)[:500]}


def _raw_value(r: dict):
    if "dtype" not in r:
        return None  # (a value that was no array: replayed as None)
    return _floats(r["value"], dtype=np.dtype(r["dtype"]))


def _dataclass_record(obj) -> dict:
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj) if f.init}


def _scenario_record(s: Scenario) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in _dataclass_record(s).items()}


def _scenario_from_record(r: dict) -> Scenario:
    return Scenario(**{k: tuple(v) if isinstance(v, list) else v for k, v in r.items()})


def _actor_record(actor) -> dict:
    if isinstance(actor, OnnxActor):
        meta = {k: v for k, v in actor.metadata.items() if k != "config"}
        return {
            "kind": "onnx",
            "path": str(actor.path.resolve()),
            "sha256": file_sha256(actor.path),
            "metadata": meta,
        }
    if type(actor) is ScriptedActor:
        fields = _dataclass_record(actor.controller)
        fields.pop("scenario")
        return {"kind": "scripted", "controller": fields, "object_capacity": actor.object_capacity}
    return {"kind": "other", "type": f"{type(actor).__module__}.{type(actor).__qualname__}"}


def _policy_record(policy: SafePolicy) -> dict:
    shield = policy.shield
    shield_record = None
    if shield is not None:
        config = _dataclass_record(shield.config)
        config.pop("scenario")
        shield_record = {
            "backend": getattr(shield, "backend", None),
            "closed_form": getattr(shield, "closed_form", None),
            "config": config,
        }
    return {
        "format": LOG_FORMAT,
        "version": LOG_VERSION,
        "corridor_safe_version": importlib.metadata.version("corridor-safe"),
        "actor": _actor_record(policy.actor),
        "shield": shield_record,
        "scenario": _scenario_record(policy.scenario),
        "mode": policy.mode,
        "object_capacity": policy.object_capacity,
    }


def _encoded_record(encoded) -> dict:
    return {name: _json_array(value) for name, value in encoded.as_dict().items()}


def _action_record(action) -> dict:
    """Every field of a SafeAction but its timings (``*_us``, logged apart and not compared on replay)."""
    return {
        f.name: _json_array(getattr(action, f.name))
        for f in dataclasses.fields(action)
        if not f.name.endswith("_us")
    }


def _timing_record(action, act_us: float) -> dict:
    """The call's time and the action's timings (``inference_us`` -> ``inference``), microseconds."""
    timings = {"act": act_us}
    if action is not None:
        timings.update(
            (f.name[: -len("_us")], float(getattr(action, f.name)))
            for f in dataclasses.fields(action)
            if f.name.endswith("_us")
        )
    return timings


def _error_record(exc: BaseException) -> dict:
    return {"type": type(exc).__name__, "message": str(exc)}


# --------------------------------------------------------------------------- recording
class FlightRecorder:
    """Records every ``act()`` call of ``policy`` to the MCAP file ``path`` (see the module docstring).

    A context manager: it attaches itself to ``policy`` (``policy.recorder``) on construction and
    detaches on close.  Messages reach the file a compressed chunk of ``chunk_bytes`` at a time, so a
    killed process loses at most the calls of the chunk being filled (a finished chunk is handed to the
    operating system at once).  ``tag(**values)`` sets labels (JSON-able) written with each
    following call, e.g. the UAV's name.  One recorder per policy; like SafePolicy, not thread-safe.
    """

    def __init__(self, path: str | os.PathLike, policy: SafePolicy, chunk_bytes: int = 64 * 1024):
        writer_class = _import_mcap()[0]
        if getattr(policy, "recorder", None) is not None:
            raise ValueError("this policy already has a recorder attached")
        self.path = Path(path)
        self.partial_path = self.path.with_name(self.path.name + PARTIAL_SUFFIX)
        self.policy = policy
        self.calls = 0  # calls written
        self.failed_calls = 0  # calls that could not be written
        self.tags: dict = {}
        self._routes: dict[int, tuple[object, int]] = {}  # id(validated route) -> (it, route_id)
        self._route_ids: dict[str, int] = {}  # a route's JSON -> its route_id
        self._file = open(self.partial_path, "wb")  # noqa: SIM115 (closed in close())
        self._writer = writer_class(self._file, chunk_size=chunk_bytes)
        self._writer.start(profile="", library=f"corridor_safe {importlib.metadata.version('corridor-safe')}")
        self._channels = {
            topic: self._writer.register_channel(
                topic,
                "json",
                self._writer.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode()),
            )
            for topic, schema in _SCHEMAS.items()
        }
        header = _policy_record(policy)
        self._writer.add_metadata("corridor_safe.policy", {"policy": json.dumps(header)})
        self._write(TOPIC_POLICY, header)
        policy.recorder = self

    def tag(self, **values) -> None:
        """Labels written with every following call (merged into the current ones)."""
        self.tags.update(values)

    def _write(self, topic: str, message: dict) -> None:
        now = time.time_ns()
        data = json.dumps(message, allow_nan=False, separators=(",", ":")).encode()
        self._writer.add_message(self._channels[topic], log_time=now, data=data, publish_time=now)
        self._file.flush()  # (a no-op until the writer has finished a chunk)

    def record_act(self, policy: SafePolicy, observation) -> Any:
        """Run ``policy``'s unrecorded ``act`` on ``observation`` and log the call (SafePolicy.act calls
        this when the recorder is attached).  Returns the action; an exception of ``act`` is logged and
        re-raised.  Recording never fails the call: a call that cannot be written (e.g. a tag that is not
        JSON) is counted in ``failed_calls`` and reported once through :mod:`logging`."""
        t0 = time.perf_counter()
        try:
            action = policy._act(observation)
        except Exception as exc:
            self._record_safely(policy, observation, None, exc, (time.perf_counter() - t0) * 1e6)
            raise
        self._record_safely(policy, observation, action, None, (time.perf_counter() - t0) * 1e6)
        return action

    def _record_safely(self, *call) -> None:
        try:
            self._record(*call)
        except Exception as exc:
            if not self.failed_calls:
                logger.warning(
                    "%s: a call could not be recorded (%s: %s)", self.path, type(exc).__name__, exc
                )
            self.failed_calls += 1

    def _record(self, policy: SafePolicy, observation, action, error, act_us: float) -> None:
        message: dict = {"call": self.calls, "tags": dict(self.tags)}
        try:
            obs, route = validate_flight(observation)
        except ObservationError:
            message["observation"] = None
            raw = {name: _raw_field(getattr(observation, name, None)) for name in _OBSERVATION_FIELDS}
            route_given = getattr(observation, "route", None)
            try:
                corridors = list(getattr(route_given, "corridors", route_given))
                raw["route"] = {"route_id": self._route_id(None, corridors, isinstance(route_given, Route))}
            except (TypeError, AttributeError, ValueError):
                pass  # (kept as its repr)
            message["observation_raw"] = raw
            message["encoded"] = None
        else:
            message["observation"] = {
                "position": _json_array(obs.position),
                "velocity": _json_array(obs.velocity),
                "route_id": self._route_id(route, obs.route.corridors, True),
                "corridor_index": obs.corridor_index,
                "objects_position": _json_array(obs.objects_position),
                "objects_velocity": _json_array(obs.objects_velocity),
                "objects_cooperative": _json_array(obs.objects_cooperative),
                "objects_committed_accel": _json_array(obs.objects_committed_accel),
            }
            encoding = encode_validated(obs, route, policy.object_capacity, policy.scenario)
            message["encoded"] = _encoded_record(encoding.encoded)
        message["action"] = None if action is None else _action_record(action)
        message["error"] = None if error is None else _error_record(error)
        message["timing_us"] = _timing_record(action, act_us)
        self._write(TOPIC_ACT, message)
        self.calls += 1

    def _route_id(self, key, corridors, given_as_route: bool) -> int:
        """The id of this route in the log, writing its route message the first time it is seen.  ``key``:
        the validated route (:class:`~corridor_safe.runtime.flight.FlightRoute`, memoised by content, so
        remembered by identity here) or None (an invalid route: serialised every time)."""
        hit = self._routes.get(id(key)) if key is not None else None
        if hit is not None and hit[0] is key:
            return hit[1]
        record = {"given_as_route": given_as_route, "corridors": [_corridor_record(c) for c in corridors]}
        text = json.dumps(record, sort_keys=True)
        route_id = self._route_ids.get(text)
        if route_id is None:
            route_id = self._route_ids[text] = len(self._route_ids)
            self._write(TOPIC_ROUTE, {"route_id": route_id, **record})
        if key is not None:
            if len(self._routes) >= 256:
                self._routes.clear()
            self._routes[id(key)] = (key, route_id)
        return route_id

    def close(self, complete: bool = True) -> None:
        """Finish the file; ``complete``: rename it to ``path`` (else it stays at ``<path>.partial``)."""
        if self._file.closed:
            return
        if self.policy.recorder is self:
            self.policy.recorder = None
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        if complete:
            os.replace(self.partial_path, self.path)

    def __enter__(self) -> FlightRecorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(complete=exc_type is None)


# --------------------------------------------------------------------------- reading
@dataclass
class FlightLog:
    """A flight log read back: the policy message, the routes by id (rebuilt corridors), the act
    messages in call order (dicts as written, see the module docstring) and whether the file was
    finished (False: its recording process was killed; the calls of its complete chunks are here)."""

    path: Path
    policy: dict
    routes: dict[int, dict]
    calls: list[dict]
    complete: bool = True

    def observation(self, call: dict) -> FlightObservation:
        """The FlightObservation of one recorded call, rebuilt exactly (route objects shared per route)."""
        obs = call["observation"]
        if obs is not None:
            return FlightObservation(
                _floats(obs["position"]),
                _floats(obs["velocity"]),
                self._route(obs["route_id"]),
                obs["corridor_index"],
                _floats(obs["objects_position"]).reshape(-1, 3),
                _floats(obs["objects_velocity"]).reshape(-1, 3),
                np.asarray(obs["objects_cooperative"], dtype=bool),
                None
                if obs.get("objects_committed_accel") is None
                else _floats(obs["objects_committed_accel"]).reshape(-1, 3),
            )
        raw = call["observation_raw"]
        values = {name: _raw_value(raw[name]) for name in raw if name != "route"}
        route = raw["route"]
        values["route"] = self._route(route["route_id"]) if "route_id" in route else _raw_value(route)
        index = values["corridor_index"]
        if index is not None and index.ndim == 0:
            values["corridor_index"] = index[()]
        return FlightObservation(**values)

    def _route(self, route_id: int):
        r = self.routes[route_id]
        if "built" not in r:
            corridors = [_corridor_from_record(c) for c in r["corridors"]]
            try:
                r["built"] = Route(corridors) if r["given_as_route"] else corridors
            except ValueError:
                r["built"] = corridors  # (a route that did not join: SafePolicy reports it as recorded)
        return r["built"]


def read_flight_log(path: str | os.PathLike) -> FlightLog:
    """Read a log written by :class:`FlightRecorder`, also a ``.partial`` one: interrupted (complete) or
    unfinished (the process was killed: its complete chunks are read, ``complete`` is False)."""
    _, stream_reader, records = _import_mcap()
    path = Path(path)
    policy, routes, calls, topics, complete = None, {}, [], {}, False
    with open(path, "rb") as f:
        try:
            for record in stream_reader(f).records:
                if isinstance(record, records.Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, records.Message):
                    data = json.loads(record.data)
                    topic = topics.get(record.channel_id)
                    if topic == TOPIC_POLICY:
                        policy = data
                    elif topic == TOPIC_ROUTE:
                        routes[data["route_id"]] = data
                    elif topic == TOPIC_ACT:
                        calls.append(data)
                elif isinstance(record, records.Footer):
                    complete = True
        except Exception as exc:  # the end of an unfinished file: a truncated record or chunk (mcap's errors)
            if policy is None:
                raise ValueError(
                    f"{path}: not a readable MCAP flight log ({type(exc).__name__}: {exc})"
                ) from None
    if policy is None or policy.get("format") != LOG_FORMAT:
        raise ValueError(f"{path}: not a corridor_safe flight log (no {TOPIC_POLICY} message)")
    if policy["version"] != LOG_VERSION:
        raise ValueError(f"{path}: flight log version {policy['version']}, this reader reads {LOG_VERSION}")
    calls.sort(key=lambda c: c["call"])
    return FlightLog(path, policy, routes, calls, complete)


def policy_from_log(log: FlightLog, model: str | os.PathLike | None = None) -> SafePolicy:
    """A fresh SafePolicy as recorded: the actor from ``model`` if given, else from the recorded file
    (its SHA-256 must match: :class:`~corridor_safe.core.errors.PolicyFileError` otherwise) or the
    recorded scripted controller; the shield built from its recorded config."""
    header = log.policy
    scenario = _scenario_from_record(header["scenario"])
    actor_record = header["actor"]
    if model is not None:
        actor = load_actor(model)
    elif actor_record["kind"] == "onnx":
        actor = OnnxActor(actor_record["path"], expected_sha256=actor_record["sha256"])
    elif actor_record["kind"] == "scripted":
        actor = ScriptedActor(
            ScriptedController(scenario=scenario, **actor_record["controller"]),
            actor_record["object_capacity"],
        )
    else:
        raise PolicyFileError(
            log.path,
            f"records an actor of type {actor_record['type']} that replay cannot rebuild: give --model",
        )
    shield = None
    if header["shield"] is not None:
        s = header["shield"]
        shield = CBFShield(ShieldConfig(scenario=scenario, **s["config"]), s["backend"], s["closed_form"])
    return SafePolicy(actor, shield, header["mode"], header["object_capacity"])


# --------------------------------------------------------------------------- replay
@dataclass(frozen=True)
class Difference:
    """One field of one call that replayed differently: ``where`` the first differing element."""

    call: int
    tags: dict
    field: str
    where: str
    recorded: Any
    replayed: Any

    def line(self) -> str:
        tags = " ".join(f"{k}={v}" for k, v in self.tags.items())
        return (
            f"call {self.call}{f' ({tags})' if tags else ''}: {self.where}: recorded "
            f"{_short(self.recorded)}, replayed {_short(self.replayed)}"
        )


def _short(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 120 else text[:117] + "..."


@dataclass
class ReplayReport:
    """What :func:`replay` found: calls replayed and every difference (empty: identical bit for bit)."""

    calls: int
    differences: list[Difference]
    recorded_act_us: list[float]
    replayed_act_us: list[float]

    def summary(self) -> str:
        differing = len({d.call for d in self.differences})
        p50 = (
            f"; act() p50 {np.percentile(self.recorded_act_us, 50):.0f} us recorded, "
            f"{np.percentile(self.replayed_act_us, 50):.0f} us replayed"
            if self.calls
            else ""
        )
        return f"replayed {self.calls} calls: {len(self.differences)} differences in {differing} calls{p50}"


def _replayed_message(policy: SafePolicy, observation: FlightObservation) -> tuple[dict, float]:
    """What a recorder would write for this call (encoded, action, error), and the call's time in us."""
    message: dict = {}
    try:
        obs, route = validate_flight(observation)
        message["encoded"] = _encoded_record(
            encode_validated(obs, route, policy.object_capacity, policy.scenario).encoded
        )
    except ObservationError:
        message["encoded"] = None
    t0 = time.perf_counter()
    try:
        action = policy.act(observation)
    except Exception as exc:
        message.update(action=None, error=_error_record(exc))
    else:
        message.update(action=_action_record(action), error=None)
    return message, (time.perf_counter() - t0) * 1e6


def replay(log: FlightLog, policy: SafePolicy | None = None) -> ReplayReport:
    """Re-run every recorded call in order on ``policy`` (default: :func:`policy_from_log`) and compare
    the encoded input, the action (every field) and the error bit for bit."""
    policy = policy if policy is not None else policy_from_log(log)
    differences, recorded_us, replayed_us = [], [], []
    for call in log.calls:
        replayed, act_us = _replayed_message(policy, log.observation(call))
        recorded_us.append(call["timing_us"]["act"])
        replayed_us.append(act_us)
        for name, value in replayed.items():
            if not _same(call[name], value):
                where = _first_mismatch(call[name], value, name)
                recorded, again = _at(call[name], where, name), _at(value, where, name)
                differences.append(Difference(call["call"], call["tags"], name, where, recorded, again))
    return ReplayReport(len(log.calls), differences, recorded_us, replayed_us)


def _at(value, where: str, name: str):
    """The element of ``value`` at the path ``where`` (as built by _first_mismatch)."""
    for part in _path_parts(where[len(name) :]):
        value = value[part] if isinstance(value, (list, dict)) else None
    return value


def _path_parts(path: str) -> Iterator[int | str]:
    for token in path.replace("[", ".[").split("."):
        if token:
            yield int(token[1:-1]) if token.startswith("[") else token


# --------------------------------------------------------------------------- simulated flights
def record_file(record: str | os.PathLike, controller: str, path: str, uavs: int, settings: int) -> Path:
    """``evaluate --record``'s log of one setting: ``record`` itself when it ends in ``.mcap`` (then the
    evaluation must have one setting), else ``record/<controller>_<path>_<uavs>uavs.mcap``."""
    target = Path(record)
    if target.suffix == ".mcap":
        if settings != 1:
            raise ValueError(
                f"--record {target} names one file but the evaluation has {settings} settings: "
                f"give a directory"
            )
        target.parent.mkdir(parents=True, exist_ok=True)
        return target
    target.mkdir(parents=True, exist_ok=True)
    return target / f"{Path(controller).stem}_{path}_{uavs}uavs.mcap"


class RecordedEvaluation:
    """The controller factory of one recorded evaluation setting: every UAV flown by its own call of one
    fresh SafePolicy (``controller``: "scripted", "default" (the shipped int8) or an ``.onnx`` file,
    under ``CBFShield()`` when ``shield``), every call logged to ``target``.  Each batch's calls are tagged
    ``batch`` (0, 1, ...), ``env``, ``uav`` and ``step``; ``close()`` completes the log."""

    def __init__(self, controller: str, shield: bool, target: str | os.PathLike):
        shield_argument = "default" if shield else None
        if controller == "scripted":
            policy = SafePolicy.scripted(shield=shield_argument)
        elif controller == "default":
            policy = SafePolicy.default(shield=shield_argument)
        elif controller.lower().endswith(".onnx"):
            policy = SafePolicy.load(controller, shield=shield_argument)
        else:
            raise ValueError(
                f"--record flies the controller through SafePolicy: scripted, default or an .onnx file, "
                f"got {controller!r}"
            )
        self.recorder = FlightRecorder(target, policy)
        self.batches = 0

    def __call__(self) -> SafePolicyController:
        self.recorder.tag(batch=self.batches)
        self.batches += 1
        return SafePolicyController(self.recorder.policy)

    def close(self) -> None:
        self.recorder.close()


# --------------------------------------------------------------------------- drawing a log
STATUS_COLORS = {  # trail colour of each call by what the shield did
    "nominal": "#2ca02c",  # the actor's command flown unchanged
    "modified": "#ff8c00",  # solved_closed_form, solved, solved_polished, relaxed
    "backup": "#d62728",  # backup_braking, backup_emergency, recovery
    "fault": "#000000",  # fault:<field> (fail_safe braking) or act() raised
    "no_shield": "#1f4fd8",
}


def status_group(status: str | None) -> str:
    """The :data:`STATUS_COLORS` key of a recorded status (None: the call raised)."""
    if status is None or status.startswith("fault:"):
        return "fault"
    if status in ("nominal", "no_shield"):
        return status
    return "backup" if status in BACKUP_STATUSES + ("recovery",) else "modified"


def describe_policy(header: dict) -> tuple[str, str]:
    """One-line descriptions of a log's controller and shield, e.g. ("htransrl_t int8 (htransrl_t.int8.onnx,
    sha256 1a2b3c4d5e6f)", "CBF-QP shield (osqp, closed form)")."""
    actor = header["actor"]
    if actor["kind"] == "onnx":
        meta = actor["metadata"]
        controller = (
            f"{meta.get('model_family', 'onnx')} {meta.get('precision', '')} "
            f"({Path(actor['path']).name}, sha256 {actor['sha256'][:12]})"
        )
    elif actor["kind"] == "scripted":
        controller = "scripted controller"
    else:
        controller = actor["type"]
    shield = header["shield"]
    if shield is None:
        return controller, "no shield"
    form = ", closed form" if shield["closed_form"] else ""
    return controller, f"CBF-QP shield ({shield['backend']}{form})"


def write_log_snapshot(log: FlightLog, out_path, episode: tuple | None = None, dpi: int = 100) -> str:
    """Draw one episode of a log to a PNG (written atomically): the route's tubes, each UAV's trail of
    recorded positions (global frame, m) with every call coloured by the shield's status
    (:data:`STATUS_COLORS`), the controller and the shield in the title.  ``episode``: the ``(batch,
    env)`` tags of the calls to draw (default: the first call's; a log without them is one episode).
    Needs matplotlib (the plot extra).  Returns the path written."""
    import mpl_toolkits.mplot3d  # noqa: F401  (registers the 3d projection)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    if os.path.splitext(os.fspath(out_path))[1].lower() != ".png":
        raise ValueError(f"a flight log is drawn as a PNG, got {os.fspath(out_path)!r}")
    calls = [c for c in log.calls if c["observation"] is not None]
    if not calls:
        raise ValueError(f"{log.path}: no call with a valid observation to draw")

    def key(call):
        return call["tags"].get("batch"), call["tags"].get("env")

    chosen = key(calls[0]) if episode is None else tuple(episode)
    calls = [c for c in calls if key(c) == chosen]
    if not calls:
        raise ValueError(f"{log.path}: no calls tagged batch={chosen[0]}, env={chosen[1]}")
    route = log._route(calls[0]["observation"]["route_id"])
    fig = Figure(figsize=(8.0, 6.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=0.9)
    for c in getattr(route, "corridors", route):
        x, y, z = tube_surface(c)
        ax.plot_surface(x, y, z, color=TUBE_COLORS[c.kind], alpha=TUBE_ALPHA, linewidth=0.0, shade=True)
    trails: dict = {}
    for c in calls:
        trails.setdefault(c["tags"].get("uav"), []).append(c)
    for trail in trails.values():
        pos = np.array([c["observation"]["position"] for c in trail], dtype=float)
        ax.plot(pos[:, 0], pos[:, 1], pos[:, 2], color="#9a9a9a", lw=0.6)
        colors = [STATUS_COLORS[status_group(c["action"] and c["action"]["status"])] for c in trail]
        ax.scatter(pos[:, 0], pos[:, 1], pos[:, 2], c=colors, s=5, depthshade=False)
    ax.set_xlabel("x (m)", fontsize=8)
    ax.set_ylabel("y (m)", fontsize=8)
    ax.set_zlabel("z (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    handles = [
        Line2D([], [], ls="none", marker="o", color=color, label=group.replace("_", " "))
        for group, color in STATUS_COLORS.items()
    ]
    fig.legend(handles=handles, loc="upper left", fontsize=7, frameon=False, bbox_to_anchor=(0.01, 0.89))
    controller, shield = describe_policy(log.policy)
    where = "" if chosen == (None, None) else f", batch {chosen[0]} env {chosen[1]}"
    fig.suptitle(
        f"{controller}, {shield}\n{log.path.name}: {len(calls)} calls, {len(trails)} UAV(s){where}",
        fontsize=10,
    )
    with atomic_path(out_path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    return os.fspath(out_path)


# --------------------------------------------------------------------------- command line
def add_record_argument(parser: argparse.ArgumentParser) -> None:
    """``evaluate --record DIR_OR_FILE``."""
    parser.add_argument(
        "--record",
        metavar="DIR_OR_FILE.mcap",
        help="fly every UAV through its own SafePolicy.act() call and log every call (MCAP; one file per "
        "setting in DIR, or FILE.mcap for one setting); replay with 'corridor-safe replay'",
    )


def add_render_log_argument(parser: argparse.ArgumentParser) -> None:
    """``render --log LOG.mcap``."""
    parser.add_argument(
        "--log",
        metavar="LOG.mcap",
        help="draw a flight log instead of flying (one episode: trails coloured by shield status; --out PNG)",
    )


def cmd_render_log(args) -> None:
    """``render --log``: draw the log's first episode to ``args.out``."""
    out = args.out if args.out.lower().endswith(".png") else str(Path(args.out).with_suffix(".png"))
    log = read_flight_log(args.log)
    write_log_snapshot(log, out)
    print(f"wrote {out}: {args.log} drawn")


def add_replay_parser(sub) -> None:
    """The ``replay`` subcommand."""
    p = sub.add_parser("replay", help="re-run a flight log's SafePolicy.act() calls and report differences")
    p.add_argument("log", metavar="LOG.mcap")
    p.add_argument(
        "--model", metavar="FILE.onnx", help="the actor to replay with (default: the recorded file)"
    )
    p.add_argument(
        "--max-lines",
        type=int,
        default=None,
        help="print at most this many differences (all are counted; default: every one)",
    )
    p.set_defaults(func=cmd_replay)


def cmd_replay(args) -> int:
    """Print one line per difference and a summary; returns the exit status, 1 when anything differs."""
    log = read_flight_log(args.log)
    actor = log.policy["actor"]
    if args.model is not None and actor.get("sha256") not in (None, file_sha256(args.model)):
        print(f"note: {args.model} is not the recorded model file (SHA-256 {actor['sha256'][:16]}...)")
    report = replay(log, policy_from_log(log, args.model))
    shown = report.differences if args.max_lines is None else report.differences[: max(args.max_lines, 0)]
    for d in shown:
        print(d.line())
    if len(shown) < len(report.differences):
        print(f"... {len(report.differences) - len(shown)} more differences")
    print(f"{args.log}: {report.summary()}")
    return 1 if report.differences else 0
