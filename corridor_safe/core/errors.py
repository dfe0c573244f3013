"""Errors raised by the onboard runtime (:mod:`corridor_safe.runtime.policy`).

Every error names *what* was wrong in terms flight-software engineers use: the observation field (as
written in :class:`corridor_safe.runtime.flight.FlightObservation`, with indices such as
``route[2].radius`` or ``objects_velocity[17]``) and the reason in plain words.
"""

from __future__ import annotations

__all__ = [
    "ObservationError",
    "ActorError",
    "ShieldError",
    "ShieldInputError",
    "PolicyUnavailableError",
    "PolicyFileError",
]


class ObservationError(ValueError):
    """A :class:`~corridor_safe.runtime.flight.FlightObservation` violates the input contract of ``act()``.

    Attributes:
        field:  the offending field, e.g. ``"velocity"``, ``"objects_position[3]"``, ``"route[1].radius"``.
        reason: what is wrong with it, e.g. ``"contains NaN"``.

    ``str(err)`` reads ``"observation.<field>: <reason>"``.
    """

    def __init__(self, field: str, reason: str):
        self.field = str(field)
        self.reason = str(reason)
        super().__init__(f"observation.{self.field}: {self.reason}")

    def __reduce__(self):  # picklable across processes (multiprocessing, logging handlers)
        return (type(self), (self.field, self.reason))


class ActorError(RuntimeError):
    """The actor (policy network or scripted controller) returned something that is not a finite (3,)
    acceleration or Beta action, so there is no nominal command to shield."""


class ShieldError(RuntimeError):
    """The shield returned a command that is not a finite acceleration inside the a_max ball (a shield bug:
    ``SafePolicy`` never flies such a command)."""


class ShieldInputError(ValueError):
    """The shield (:class:`corridor_safe.shields.CBFShield`) was handed a state it cannot shield: a NaN or
    infinity in the UAV's position or velocity or in a sensed object's position or velocity, or numbers so
    large that a row of its QP overflows.  A caller error, never answered with a command (``SafePolicy``
    validates its observation first, so there it is an :class:`ObservationError`).  A non-finite *nominal*
    command is no error: the shield brakes (status ``backup_braking`` or ``backup_emergency``).

    Attributes:
        argument: the offending argument as the shield's method names it, e.g. ``"vel"``, ``"obj_pos[2]"``,
                  ``"body_vel[0, 5]"`` (filter_batch: the TrafficState field and its indices).
        reason:   what is wrong with it, e.g. ``"contains NaN or infinity"``.

    ``str(err)`` reads ``"shield input <argument>: <reason>"``.
    """

    def __init__(self, argument: str, reason: str):
        self.argument = str(argument)
        self.reason = str(reason)
        super().__init__(f"shield input {self.argument}: {self.reason}")

    def __reduce__(self):
        return (type(self), (self.argument, self.reason))


class PolicyUnavailableError(RuntimeError):
    """No policy can be loaded: no shipped model file, or no loader for the requested file (yet)."""


class PolicyFileError(PolicyUnavailableError):
    """A model file cannot be used: missing, truncated, not ONNX, or mismatched with this corridor_safe
    (observation-spec version, input or output names, metadata, SHA-256).

    Attributes: ``path`` (the file) and ``reason``; ``str(err)`` reads ``"<path>: <reason>"``.
    """

    def __init__(self, path, reason: str):
        self.path = str(path)
        self.reason = str(reason)
        super().__init__(f"{self.path}: {self.reason}")

    def __reduce__(self):
        return (type(self), (self.path, self.reason))
