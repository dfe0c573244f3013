"""Onboard runtime: ``SafePolicy`` = an actor behind the CBF-QP shield, fed by the flight-software view.

One call per UAV per control period::

    policy = SafePolicy(ScriptedActor(), CBFShield())          # or a learned actor (runtime.actors)
    action = policy.act(FlightObservation(position, velocity, route, corridor_index,
                                          objects_position, objects_velocity, objects_cooperative))
    fly(action.accel)                                          # global frame, m/s^2, |accel| <= a_max

Pipeline of :meth:`SafePolicy.act`
----------------------------------
0. **Track** (with ``act(observation, tracker=RouteTracker(route))``,
   :mod:`corridor_safe.runtime.tracker`): the tracker advances the corridor index from the position by the
   simulator's rule and the call uses it (``corridor_index=None`` takes it).  A position inconsistent with
   the index is ``fault:corridor_index`` (strict: ObservationError); once the route is complete the status
   is ``"route_complete"`` and the command the bounded brake below (no actor or shield call).
1. **Validate** the :class:`~corridor_safe.runtime.flight.FlightObservation` (its input contract).
   ``mode="strict"`` (default) raises :class:`~corridor_safe.core.errors.ObservationError` naming the
   field and the reason; ``mode="fail_safe"`` returns the braking command below with
   ``status = "fault:<field>"``.
2. **Encode** with the simulator's own encoder (:func:`corridor_safe.core.observation.encode`, through
   :func:`~corridor_safe.runtime.flight.encode_validated`), so the model sees in flight what it saw in
   training.
3. **Actor** (:mod:`corridor_safe.runtime.actors`) proposes the nominal global-frame acceleration (timed:
   ``inference_us``).
4. **Shield** (:class:`corridor_safe.shields.CBFShield`) filters it against the corridor and every sensed
   object (timed: ``shield_us``).  Its status is passed through (``nominal``, ``solved``, ...,
   ``recovery`` for a UAV already outside its corridor: a bounded acceleration back toward the centre
   line).  Without a shield (``shield=None``) the nominal command, limited to the a_max ball, is flown and
   the status is ``"no_shield"``.

Fail-safe braking (``mode="fail_safe"``, and for faults of the actor or the shield)
----------------------------------------------------------------------------------
:func:`corridor_safe.core.kinematics.fail_safe_braking`: ``a = -v/|v| * min(h_a, |v|/dt)`` with
``h_a = shield.config.accel_offset`` (the inradius of the acceleration polytope, inside the a_max ball),
using the reported velocity; ``a = 0`` when the velocity is not a finite 3-vector or is zero.  Always
finite with |a| <= h_a <= a_max; it stops without reversing.  ``status`` is ``"fault:<field>"`` (e.g.
``"fault:velocity"``, ``"fault:route[2].radius"``), or ``"fault:actor"`` (the actor raised, an onnxruntime
error included, or returned no finite (3,) command) or ``"fault:shield"`` (the shield raised or returned a
command that is not finite or leaves the a_max ball).  In strict mode those raise
:class:`~corridor_safe.core.errors.ActorError` / :class:`~corridor_safe.core.errors.ShieldError`; an
exception raised inside the actor or the shield (an onnxruntime error such as a failed allocation
included) is raised as one of them, naming its type and message, with the original as ``__cause__``.

Faults in flight (tests/safety/test_faults.py)
----------------------------------------------
* The shield's guarantee rests on complete, current objects.  A step with an object missing (a sensor
  dropout) is shielded against the walls only, and a cooperative neighbour's state one step old is taken
  as current: either can cost the separation (a centre distance under 0.4 m was measured for each against
  an actor thrusting at the object).  Through a dropout pass the last objects seen, moved on at their last
  velocities; advance a late neighbour's state by its last committed step
  (:func:`corridor_safe.core.kinematics.integrate`).
* A QP solve that fails (OSQP not solved, or an answer that misses a row; the linear-braking safe set,
  as the braking-path default decides in its C core without a solver) takes the shield's fallback order
  (:mod:`corridor_safe.shields`): ``backup_braking`` from a safe state, else ``relaxed``, else
  ``backup_emergency``.  A solver that raises is a shield fault (``fault:shield``; strict: ShieldError).
* A missing, truncated or corrupt model file: :meth:`SafePolicy.load` raises
  :class:`~corridor_safe.core.errors.PolicyFileError`, one line naming the file and what is wrong.

Logging: the logger ``corridor_safe.runtime.policy`` (no handler added) gets a WARNING for each fault of
fail_safe mode (``"SafePolicy fault:<field>: <reason>; fail-safe braking (occurrence n)"``; strict mode
raises instead) and for each ``backup_emergency`` of the shield, rate-limited per status: at its 1st, 10th
and 100th occurrence, then every :data:`LOG_EVERY`-th (``SafePolicy.event_counts`` counts every one).

Nothing here imports torch.  A SafePolicy (its shield holds OSQP workspaces) is not thread-safe: use one
per thread or per UAV.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from corridor_safe.core.errors import ActorError, ObservationError, ShieldError
from corridor_safe.core.geometry import Route
from corridor_safe.core.kinematics import clip_norm, fail_safe_braking
from corridor_safe.core.scenario import Scenario
from corridor_safe.shields import CBFShield, ShieldConfig, intervened, mobile_flags
from corridor_safe.shields.constraints import check_control_period

from .actors import ActorContext, ScriptedActor, actor_output, load_actor
from .flight import FlightObservation, check_capacity, encode_validated, validate_flight
from .onnx_actor import OnnxActor
from .shipped import load_shipped_actor
from .tracker import RouteTracker

__all__ = ["MODES", "SafeAction", "SafePolicy"]

MODES = ("strict", "fail_safe")
_NOMINAL_TOL = 1e-9  # relative slack on the a_max ball when checking the shield's output
LOG_EVERY = 1000  # a status logged at its 1st, 10th and 100th occurrence, then every LOG_EVERY-th

logger = logging.getLogger(__name__)


@dataclass
class SafeAction:
    """What :meth:`SafePolicy.act` decided.  Accelerations in the global frame (ENU: x east, y north, z up;
    kinematic, gravity excluded - :mod:`corridor_safe.core.frames`), m/s^2; times in microseconds.

    accel:        the acceleration to fly (finite, |accel| <= a_max).
    nominal:      the actor's proposal (zeros when there was none: a fault).
    intervened:   the command flown differs from the nominal by more than the shields' threshold,
                  |accel - nominal| > INTERVENTION_THRESHOLD = 0.01 m/s^2
                  (:func:`corridor_safe.shields.intervened`), whatever changed it: the shield, a fault's
                  braking, or the a_max limit without a shield.
    slack:        slack the shield used on soft (mobile-NCFO) rows.
    status:       the shield's status (:data:`corridor_safe.shields.STATUSES`), ``"no_shield"``,
                  ``"route_complete"`` (a RouteTracker says the route is flown), or ``"fault:<field>"``
                  (fail_safe mode; see the module docstring).
    inference_us: time in the actor; shield_us: time in ``CBFShield.filter`` (rows, QP, re-check);
                  encode_us: validation and encoding.
    state_safe:   False where the shield found the current state outside its safe set (checked only when
                  no QP answer was accepted; see ShieldResult); None without a shield.
    objects_sensed / objects_to_model: sensed objects (all go to the shield) / those given to the model.
    solve_us:     time inside the QP solver(s), part of shield_us.
    committed:    the step this UAV commits to (m/s^2): ``accel`` as the dynamics fly it (the braking-path
                  shield clips a nominal beyond the a_max ball or v_max as the simulator does).  Pass it to
                  the UAVs deciding after this one (``FlightObservation.objects_committed_accel``).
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
    committed: np.ndarray | None = None

    def __post_init__(self):
        if self.committed is None:
            self.committed = self.accel

    @property
    def fault(self) -> str | None:
        """The faulty field ("velocity", "route[2].radius", "actor", ...) or None."""
        return self.status[len("fault:") :] if self.status.startswith("fault:") else None


def _shield_argument(shield):
    """``"default"`` -> a fresh ``CBFShield()``; anything else (a shield, or None) as given."""
    return CBFShield() if shield == "default" else shield


class SafePolicy:
    """An actor behind the CBF-QP shield (see the module docstring).

    ``SafePolicy(actor, shield=None, mode="strict", object_capacity=None)``: ``shield=None`` flies the
    actor unshielded (status ``"no_shield"``); ``mode`` "strict" raises on malformed input, "fail_safe"
    brakes; ``object_capacity`` the model's object tokens (None: the actor's ``object_capacity``, else all
    sensed).  ``event_counts``: how often each logged status ("fault:<field>", "backup_emergency") occurred.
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
        self.object_capacity = check_capacity(object_capacity)
        self.object_limit = check_capacity(getattr(actor, "object_limit", None))  # nearest given, no padding
        # (without a shield, the default settings give the braking authority of the fail-safe command)
        config = shield.config if shield is not None else ShieldConfig()
        self.scenario: Scenario = config.scenario
        check_control_period(self.scenario)  # (a shield other than CBFShield may carry any scenario)
        self.braking_accel = float(config.accel_offset)  # h_a, inside the a_max ball
        # A runtime.flightlog.FlightRecorder logging every act() call (it attaches itself), or None.
        self.recorder = None
        self.event_counts: dict[str, int] = {}

    # ------------------------------------------------------------------ constructors
    @classmethod
    def scripted(cls, shield: Any = "default", mode: str = "strict") -> SafePolicy:
        """The scripted controller under the shield (``shield="default"``: ``CBFShield()``)."""
        return cls(ScriptedActor(), _shield_argument(shield), mode)

    @classmethod
    def load(
        cls,
        path,
        shield: Any = "default",
        mode: str = "strict",
        object_capacity: int | None = None,
        expected_sha256: str | None = None,
    ) -> SafePolicy:
        """A policy from a model file (:func:`~corridor_safe.runtime.actors.load_actor`; ``.onnx``:
        :class:`~corridor_safe.runtime.onnx_actor.OnnxActor`, which checks the file's content digest),
        under ``CBFShield()`` unless ``shield`` is given (None: unshielded).  ``expected_sha256``: the
        SHA-256 the whole ``.onnx`` file must have (also lets a file without a content digest load).

        Raises :class:`~corridor_safe.core.errors.PolicyFileError` for a missing, unreadable, mismatched or
        tampered file and :class:`~corridor_safe.core.errors.PolicyUnavailableError` for a format without a
        loader.
        """
        if expected_sha256 is None:
            actor = load_actor(path)
        elif Path(path).suffix.lower() == ".onnx":
            actor = OnnxActor(path, expected_sha256=expected_sha256)
        else:
            raise ValueError(f"expected_sha256 is checked for .onnx files, not {str(path)!r}")
        return cls(actor, _shield_argument(shield), mode, object_capacity)

    @classmethod
    def default(cls, shield: Any = "default", mode: str = "strict", precision: str = "int8") -> SafePolicy:
        """The shipped policy (:func:`~corridor_safe.runtime.shipped.load_shipped_actor`, ``precision``
        "int8" or "fp32") under the shield; raises :class:`~corridor_safe.core.errors.PolicyFileError`
        naming the file and what is wrong."""
        return cls(load_shipped_actor(precision), _shield_argument(shield), mode)

    # ------------------------------------------------------------------ one control period
    def act(self, observation: FlightObservation, tracker: RouteTracker | None = None) -> SafeAction:
        """The acceleration to fly for one UAV (see the module docstring for every step and status); with
        a recorder attached (:class:`~corridor_safe.runtime.flightlog.FlightRecorder`) the call is logged."""
        if tracker is not None:  # step 0: the tracker's corridor index
            tracked = self._tracked(observation, tracker)
            if isinstance(tracked, SafeAction):
                return tracked
            observation = tracked
        if self.recorder is not None:
            return self.recorder.record_act(self, observation)
        return self._act(observation)

    def _act(self, observation: FlightObservation) -> SafeAction:
        """:meth:`act` without the recorder."""
        strict = self.mode == "strict"
        t0 = time.perf_counter()
        try:
            obs, route = validate_flight(observation)
        except ObservationError as err:
            if strict:
                raise
            return self._fault(observation, err.field, t0, str(err))
        prepared = encode_validated(obs, route, self.object_capacity, self.scenario, self.object_limit)
        context = ActorContext(
            obs, route.arrays, prepared.frame_origin, prepared.frame_rotation, prepared.sensed, self.scenario
        )
        t1 = time.perf_counter()
        encode_us = (t1 - t0) * 1e6
        counts = dict(objects_sensed=len(prepared.sensed), objects_to_model=prepared.to_model)
        try:
            nominal = actor_output(self.actor.act(prepared.encoded, context))
        except Exception as exc:
            if strict:
                if isinstance(exc, ActorError):
                    raise
                raise ActorError(f"actor raised {_one_line(exc)}") from exc
            return self._fault(observation, "actor", t0, _one_line(exc), encode_us=encode_us, **counts)
        t2 = time.perf_counter()
        inference_us = (t2 - t1) * 1e6
        a_max = self.scenario.a_max
        if self.shield is None:
            accel = clip_norm(nominal, a_max)
            return SafeAction(
                accel,
                nominal,
                bool(intervened(accel, nominal)),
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
                mobile_flags(obj_vel, coop),
                None if obs.objects_committed_accel is None else obs.objects_committed_accel[idx],
            )
            accel = np.asarray(result.accel, dtype=float).reshape(-1)
            if accel.shape != (3,) or not math.sqrt(accel @ accel) <= a_max * (
                1.0 + _NOMINAL_TOL
            ):  # (NaN fails)
                raise ShieldError(
                    f"shield returned {accel.tolist()} (status {result.status!r}): not a finite "
                    f"acceleration within |a| <= a_max = {a_max}"
                )
        except Exception as exc:
            if strict:
                if isinstance(exc, ShieldError):
                    raise
                raise ShieldError(f"shield raised {_one_line(exc)}") from exc
            return self._fault(
                observation,
                "shield",
                t0,
                _one_line(exc),
                nominal=nominal,
                encode_us=encode_us,
                inference_us=inference_us,
                **counts,
            )
        shield_us = (time.perf_counter() - t2) * 1e6
        if result.status == "backup_emergency":
            self._log_event("backup_emergency", "outside the shield's safe set, emergency braking")
        return SafeAction(
            accel,
            nominal,
            bool(intervened(accel, nominal)),
            float(result.slack),
            str(result.status),
            inference_us,
            shield_us,
            bool(result.state_safe),
            encode_us,
            **counts,
            solve_us=float(getattr(result, "solve_us", 0.0)),
            committed=np.asarray(getattr(result, "committed", accel), dtype=float).reshape(3),
        )

    def _tracked(self, observation, tracker: RouteTracker) -> FlightObservation | SafeAction:
        """The observation with the tracker's corridor index (the tracker advanced from its position), or
        the action that ends the call: ``fault:<field>`` (fail_safe mode; strict raises) or
        ``route_complete``."""
        t0 = time.perf_counter()
        try:
            if not isinstance(observation, FlightObservation):
                raise ObservationError(
                    "<observation>", f"expected a FlightObservation, got {type(observation).__name__}"
                )
            route = tracker.route if observation.route is None else observation.route
            corridors = route.corridors if isinstance(route, Route) else route
            if not isinstance(corridors, list | tuple) or list(map(id, corridors)) != list(
                map(id, tracker.route.corridors)
            ):
                raise ObservationError(
                    "route", "is not the tracker's route (pass None or the tracker's route)"
                )
            index = tracker.update(observation.position)
            given = observation.corridor_index
            if given is not None and (isinstance(given, bool) or given != index):
                raise ObservationError(
                    "corridor_index", f"is {given!r} but the tracker puts the position in corridor {index}"
                )
        except ObservationError as err:
            if self.mode == "strict":
                raise
            return self._fault(observation, err.field, t0, str(err))
        if tracker.route_complete:
            accel = fail_safe_braking(observation.velocity, self.braking_accel, self.scenario.dt)
            elapsed_us = (time.perf_counter() - t0) * 1e6
            return SafeAction(accel, accel.copy(), False, 0.0, "route_complete", 0.0, 0.0, None, elapsed_us)
        return replace(observation, route=route, corridor_index=index)

    def _fault(
        self,
        observation,
        name: str,
        t0: float,
        reason: str,
        nominal=None,
        encode_us: float | None = None,
        inference_us: float = 0.0,
        objects_sensed: int = 0,
        objects_to_model: int = 0,
    ) -> SafeAction:
        self._log_event(f"fault:{name}", f"{reason}; fail-safe braking")
        velocity = getattr(observation, "velocity", None)
        accel = fail_safe_braking(velocity, self.braking_accel, self.scenario.dt)
        if encode_us is None:
            encode_us = (time.perf_counter() - t0) * 1e6
        nominal = np.zeros(3) if nominal is None else nominal
        return SafeAction(
            accel,
            nominal,
            bool(intervened(accel, nominal)),
            0.0,
            f"fault:{name}",
            inference_us,
            0.0,
            False,
            encode_us,
            objects_sensed,
            objects_to_model,
        )

    def _log_event(self, status: str, detail: str) -> None:
        """Count ``status``; log a WARNING at its 1st, 10th and 100th occurrence, then every LOG_EVERY-th."""
        count = self.event_counts.get(status, 0) + 1
        self.event_counts[status] = count
        if count in (1, 10, 100) or count % LOG_EVERY == 0:
            logger.warning("SafePolicy %s: %s (occurrence %d)", status, detail, count)


def _one_line(exc: Exception) -> str:
    """``exc`` as one line: its type and the first line of its message, at most 200 characters."""
    lines = str(exc).splitlines()
    return f"{type(exc).__name__}: {lines[0][:200] if lines else ''}"
