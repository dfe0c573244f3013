"""Episode metrics shared by evaluation, training, the demo and the tests (paper Fig. 3-4 quantities)."""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from .env import ARRIVED, BREACHED, COLLIDED_NCFO, COLLIDED_UAV, TIMED_OUT, EpisodeOutcome

__all__ = ["summarize", "TABLE_COLUMNS", "format_table"]


def summarize(outcomes: Iterable[EpisodeOutcome], **setting) -> dict:
    """Aggregate finished episodes into the DESIGN.md record.

    ``arrival_rate`` is arrived UAVs / participating UAVs; incident fields count UAVs; travel time (s) and
    speed (m/s, path length over travel time) are means over arrived UAVs (None when none arrived), summed
    exactly (``math.fsum``), so they do not depend on the order of the outcomes.  ``setting`` (path, uavs,
    shield, ...) is copied into the record first.
    """
    outcomes = list(outcomes)
    status = np.concatenate([o.status for o in outcomes]) if outcomes else np.zeros(0, np.int8)
    travel = np.concatenate([o.travel_time for o in outcomes]) if outcomes else np.zeros(0)
    path = np.concatenate([o.path_length for o in outcomes]) if outcomes else np.zeros(0)
    arrived = status == ARRIVED
    record = dict(setting)
    record.update(
        episodes=len(outcomes),
        uav_flights=int(status.size),
        arrival_rate=float(arrived.mean()) if status.size else 0.0,
        collisions_uav=int((status == COLLIDED_UAV).sum()),
        collisions_ncfo=int((status == COLLIDED_NCFO).sum()),
        breaches=int((status == BREACHED).sum()),
        timeouts=int((status == TIMED_OUT).sum()),
        mean_travel_time=_exact_mean(travel[arrived]),
        mean_speed=_exact_mean(path[arrived] / travel[arrived]),
    )
    record.setdefault("shield", False)
    return record


def _exact_mean(values: np.ndarray) -> float | None:
    """The mean of ``values`` from their correctly rounded sum (None for no values)."""
    return math.fsum(values) / len(values) if len(values) else None


TABLE_COLUMNS = (
    "path",
    "uavs",
    "episodes",
    "shield",
    "arrival_rate",
    "collisions_uav",
    "collisions_ncfo",
    "breaches",
    "timeouts",
    "mean_travel_time",
    "mean_speed",
    "shield_intervention_rate",
    "shield_backups",
    "deadlocks",
)


def format_table(records: list[dict], columns=TABLE_COLUMNS) -> str:
    """Plain fixed-width table of evaluation records."""

    def cell(v):
        if isinstance(v, float):
            return f"{v:.3f}"
        return "-" if v is None else str(v)

    rows = [[c for c in columns]] + [[cell(r.get(c)) for c in columns] for r in records]
    widths = [max(len(row[i]) for row in rows) for i in range(len(columns))]
    lines = ["  ".join(v.rjust(w) for v, w in zip(row, widths)) for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
