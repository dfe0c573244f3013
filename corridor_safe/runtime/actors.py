"""Actors: what proposes the nominal acceleration of one UAV inside
:class:`~corridor_safe.runtime.policy.SafePolicy`.

An actor is any object with ``act(encoded, context) -> accel`` (the :class:`Actor` protocol): ``encoded``
is the model input of this one UAV (:class:`~corridor_safe.core.observation.EncodedObservation` without
batch dimensions: self_state (6,), corridors (4, 15), corridor_valid (4,), objects (K, 10), object_valid
(K,); add a batch axis with ``encoded.reshape(1)``), ``context`` an :class:`ActorContext` with the
validated global-frame view, and the return value the *global-frame* nominal acceleration (3,) in m/s^2.
Optionally an actor declares ``object_capacity`` (the number of object tokens its model takes), used when
SafePolicy is not given one.

* :class:`ScriptedActor` wraps :class:`corridor_safe.core.controllers.ScriptedController`, which works on
  the global state (context.observation, context.route_arrays, all sensed objects) and ignores
  ``encoded``.
* Learned actors subclass :class:`BetaActor` and implement only ``beta_action(encoded) -> (3,)`` in
  [0, 1]^3 (the Beta sample or mean); BetaActor maps it with
  :func:`corridor_safe.core.kinematics.policy_action_to_local_accel` (paper Eq. 12) and rotates it into
  the global frame with the current corridor's frame, exactly as the simulator does.
  :class:`corridor_safe.runtime.onnx_actor.OnnxActor` runs an exported ``.onnx`` file; other file
  formats plug in through :func:`register_actor_loader` (suffix -> ``loader(path) -> Actor``), which
  :func:`load_actor` (and so :meth:`SafePolicy.load`) consults.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from corridor_safe.core.controllers import ScriptedController
from corridor_safe.core.errors import ActorError, PolicyFileError, PolicyUnavailableError
from corridor_safe.core.geometry import RouteArrays
from corridor_safe.core.kinematics import policy_action_to_local_accel
from corridor_safe.core.observation import EncodedObservation
from corridor_safe.core.scenario import Scenario

from .flight import FlightObservation

__all__ = [
    "ActorContext",
    "Actor",
    "BetaActor",
    "ScriptedActor",
    "register_actor_loader",
    "load_actor",
    "actor_output",
]

_BETA_TOL = 1e-6  # Beta actions may exceed [0, 1] by this much (rounding); clipped
_LOADERS: dict[str, Callable[[Path], Any]] = {}


@dataclass(frozen=True)
class ActorContext:
    """What an actor may use besides the model input.  Global frame, validated.

    observation:    the validated :class:`FlightObservation` (numpy arrays, ``route`` a Route).
    route_arrays:   the route as one row of :class:`~corridor_safe.core.geometry.RouteArrays` (E = 1;
                    read-only, shared between calls).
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
    unbatched model input (see :func:`~corridor_safe.runtime.flight.encode_flight`); ``context`` the
    global view (:class:`ActorContext`).  Learned actors subclass :class:`BetaActor`; the scripted
    controller is :class:`ScriptedActor`.  An actor may also define ``object_capacity`` (int or None):
    the object tokens its model takes.
    """

    def act(self, encoded: EncodedObservation, context: ActorContext) -> np.ndarray: ...


class BetaActor(ABC):
    """Base of learned actors: the model maps the encoded observation to a Beta-domain action in [0, 1]^3
    (a sample or the Beta mean); this class turns it into the global-frame acceleration exactly as the
    simulator does (paper Eq. 12 in the current corridor's frame, then rotated to global).

    :class:`corridor_safe.runtime.onnx_actor.OnnxActor` is one; others implement :meth:`beta_action` and,
    for a file format, register a loader with :func:`register_actor_loader`.
    """

    object_capacity: int | None = None

    @abstractmethod
    def beta_action(self, encoded: EncodedObservation) -> np.ndarray:
        """(3,) action in [0, 1]^3 for one UAV's unbatched model input."""

    def act(self, encoded: EncodedObservation, context: ActorContext) -> np.ndarray:
        u = _three_finite(self.beta_action(encoded), "beta_action", "3 finite numbers in [0, 1]")
        values = u.tolist()
        low, high = min(values), max(values)
        if not (low >= -_BETA_TOL and high <= 1.0 + _BETA_TOL):
            raise ActorError(f"beta_action must lie in [0, 1]^3, got {values}")
        if not (low >= 0.0 and high <= 1.0):  # (np.clip leaves values in [0, 1] as they are, -0.0 included)
            u = np.clip(u, 0.0, 1.0)
        local = policy_action_to_local_accel(u, context.scenario)
        return context.frame_rotation @ local


@dataclass
class ScriptedActor:
    """The scripted corridor follower as an actor.  It uses the global state (context) and every sensed
    object, as :class:`~corridor_safe.core.controllers.ScriptedController` does in the simulator; it
    ignores the encoded observation."""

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


def register_actor_loader(suffix: str, loader: Callable[[Path], Any]) -> None:
    """Let :func:`load_actor` read files ending in ``suffix`` (e.g. ``".pt"``) with
    ``loader(path) -> Actor`` (``".onnx"``: :class:`~corridor_safe.runtime.onnx_actor.OnnxActor`)."""
    if not suffix.startswith("."):
        raise ValueError(f"suffix must start with '.', got {suffix!r}")
    _LOADERS[suffix.lower()] = loader


def load_actor(path) -> Any:
    """The actor in a model file, read by the loader registered for its suffix.  Raises
    :class:`~corridor_safe.core.errors.PolicyFileError` for a missing file and
    :class:`~corridor_safe.core.errors.PolicyUnavailableError` for a format without a loader."""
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
    return loader(p)


def _three_finite(raw, source: str, expected: str) -> np.ndarray:
    """``raw`` as 3 finite floats, or ActorError saying what ``source`` returned instead of ``expected``."""
    if type(raw) is np.ndarray and raw.shape == (3,) and raw.dtype.kind == "f":  # (the usual case: fast)
        a = raw.astype(float, copy=False)
        if all(map(math.isfinite, a.tolist())):
            return a
    try:
        a = np.asarray(raw, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ActorError(f"{source} returned {type(raw).__name__}, not {expected} ({exc})") from None
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ActorError(f"{source} must return {expected}, got {a.tolist()}")
    return a


def actor_output(raw) -> np.ndarray:
    """An actor's return value as a finite (3,) float array; :class:`ActorError` otherwise."""
    return _three_finite(raw, "actor", "a finite (3,) global acceleration")
