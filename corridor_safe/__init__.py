"""corridor_safe: many UAVs through 3D air corridors with a learned policy and a CBF-QP safety shield."""

from .env import CorridorEnv, EpisodeOutcome, StepResult
from .errors import ObservationError
from .geometry import Cylinder, Route, Torus
from .observation import OBS_SPEC_VERSION, EncodedObservation, encode
from .policy import FlightObservation, SafeAction, SafePolicy, ScriptedActor, encode_flight
from .scenario import DEFAULT_SCENARIO, Scenario

__all__ = [
    "CorridorEnv",
    "EpisodeOutcome",
    "StepResult",
    "Cylinder",
    "Torus",
    "Route",
    "OBS_SPEC_VERSION",
    "EncodedObservation",
    "encode",
    "Scenario",
    "DEFAULT_SCENARIO",
    "ObservationError",
    "FlightObservation",
    "SafeAction",
    "SafePolicy",
    "ScriptedActor",
    "encode_flight",
]
__version__ = "0.1.0"
