"""corridor_safe: many UAVs through 3D air corridors with a learned policy and a CBF-QP safety shield."""

from corridor_safe.core.env import CorridorEnv, EpisodeOutcome, StepResult
from corridor_safe.core.errors import ObservationError
from corridor_safe.core.geometry import Cylinder, Route, Torus
from corridor_safe.core.observation import OBS_SPEC_VERSION, EncodedObservation, encode
from corridor_safe.core.scenario import DEFAULT_SCENARIO, Scenario
from corridor_safe.runtime.actors import ScriptedActor
from corridor_safe.runtime.flight import FlightObservation, encode_flight
from corridor_safe.runtime.policy import SafeAction, SafePolicy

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
