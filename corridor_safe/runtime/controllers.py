"""The controllers commands fly by name (``evaluate --controller``, grid files, the soak), in one place.

* ``scripted``, ``full-thrust``, ``random``: :mod:`corridor_safe.core.controllers`;
* ``default``: the shipped int8 policy, and any ``*.onnx`` file: the actor flown one ONNX call per UAV, as on
  board (:class:`~corridor_safe.core.controllers.LearnedController` with ``one_at_a_time``).

A torch checkpoint is flown by the CLI, which may import the train extra; this floor never does.
"""

from __future__ import annotations

from collections.abc import Callable

from corridor_safe.core.controllers import (
    FullThrustController,
    LearnedController,
    RandomController,
    ScriptedController,
)

from .onnx_actor import OnnxActor
from .shipped import load_shipped_actor

__all__ = ["BUILT_IN_CONTROLLERS", "is_controller_name", "load_named_actor", "controller_factory"]

BUILT_IN_CONTROLLERS = ("scripted", "random", "full-thrust", "default")


def is_controller_name(name: str) -> bool:
    """A built-in controller's name or an ONNX file's (by its suffix)."""
    return name in BUILT_IN_CONTROLLERS or name.lower().endswith(".onnx")


def load_named_actor(name: str) -> OnnxActor:
    """The shipped int8 actor for ``default``, else the ONNX file ``name`` (PolicyFileError or
    PolicyUnavailableError for a file that cannot be flown)."""
    return load_shipped_actor() if name == "default" else OnnxActor(name)


def controller_factory(name: str, seed: int = 0) -> Callable[..., Callable]:
    """``make(seed=seed)``, a factory of a fresh controller for :func:`is_controller_name` ``name`` (an ONNX
    actor is loaded here, once for every controller made); ``seed`` seeds the random controller (its
    streams are per episode, see RandomController).  Raises ValueError for another name, and
    :class:`~corridor_safe.core.errors.PolicyFileError` or ``PolicyUnavailableError`` for an ONNX file
    that cannot be flown."""
    if name == "scripted":
        return lambda seed=seed: ScriptedController()
    if name == "full-thrust":
        return lambda seed=seed: FullThrustController()
    if name == "random":
        return lambda seed=seed: RandomController(seed=seed)
    if is_controller_name(name):
        actor = load_named_actor(name)
        return lambda seed=seed: LearnedController(actor.action_mean_batch, one_at_a_time=True)
    names = ", ".join(BUILT_IN_CONTROLLERS)
    raise ValueError(f"controller must be one of {names} or an .onnx file, got {name!r}")
