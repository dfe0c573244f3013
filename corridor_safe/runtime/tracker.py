"""The corridor index of one UAV, advanced from its own position by the simulator's rule.

:class:`RouteTracker` keeps ``corridor_index`` for flight software: each :meth:`RouteTracker.update`
with the UAV's global position (ENU, m; :mod:`corridor_safe.core.frames`) applies
:func:`corridor_safe.core.geometry.route_membership`, the function the simulator
(:class:`~corridor_safe.core.env.CorridorEnv`) steps with, to that point:

* **hand-over**: the index moves past every end plane (``progress > span_length`` along the centre line)
  the position is past, in a row from the current corridor, at most ``HANDOVER_LOOKAHEAD`` (3) corridors
  per update - the simulator's step-end rule, so along a simulated flight the tracker and the simulator
  agree on the index at every step (the simulator tests its step's motion at the step's end, the tracker
  the position it is given: the same point, up to rounding);
* **route complete**: past the final end plane inside the last tube's extension (the simulator's
  arrival); the index then stays on the last corridor and :attr:`RouteTracker.route_complete` is True;
* **consistency**: after the hand-over the position must be nearest the indexed corridor, to within
  ``tolerance`` (m): its distance outside corridor k (0 inside; the excess beyond the tube wall and the
  start or end plane, combined as a hypotenuse) at most ``tolerance`` more than its distance outside any
  other corridor of the route.  A position inside another corridor, or closer to one by more than that,
  means the index is wrong (a wrong start index, a position jump, a skipped stretch of route): ``update``
  raises :class:`~corridor_safe.core.errors.ObservationError` on ``corridor_index`` and keeps its state.
  A position outside every corridor but nearest the indexed one is consistent: the shield's ``recovery``
  steers it back.

``SafePolicy.act(observation, tracker=tracker)`` runs the tracker first: its index goes into the
observation (``corridor_index=None`` takes it), an inconsistent position is ``fault:corridor_index`` in
``fail_safe`` mode (an ObservationError in ``strict``), and a completed route returns status
``route_complete``.  A tracker holds one UAV's state: use one per UAV (not thread-safe).
"""

from __future__ import annotations

import math

import numpy as np

from corridor_safe.core.errors import ObservationError
from corridor_safe.core.geometry import Route, RouteArrays, route_membership, span_and_wall

from .flight import validate_position

__all__ = ["DEFAULT_INDEX_TOLERANCE", "RouteTracker"]

DEFAULT_INDEX_TOLERANCE = 1.0  # m: how much nearer another corridor may be before the index is wrong
_FIXED_POINT = np.array([[1.0, 0.0, 0.0]])  # time powers [1, t, t^2/2] of one sample of a fixed point


class RouteTracker:
    """One UAV's corridor index along ``route`` (a Route, or a list of corridors joined into one),
    starting at ``corridor_index``; see the module docstring for the rule."""

    def __init__(self, route, corridor_index: int = 0, tolerance: float = DEFAULT_INDEX_TOLERANCE):
        self.route = route if isinstance(route, Route) else Route(list(route))
        tolerance = float(tolerance)
        if not (math.isfinite(tolerance) and tolerance >= 0.0):
            raise ValueError(f"tolerance must be a finite distance >= 0 m, got {tolerance!r}")
        self.tolerance = tolerance
        self._arrays = RouteArrays.stack([self.route])
        self.reset(corridor_index)

    def reset(self, corridor_index: int = 0) -> None:
        """Start again at ``corridor_index`` (route not complete)."""
        n = len(self.route)
        if isinstance(corridor_index, bool) or not isinstance(corridor_index, int | np.integer):
            raise ValueError(f"corridor_index must be an integer, got {corridor_index!r}")
        if not 0 <= corridor_index < n:
            raise ValueError(
                f"corridor_index must lie in [0, {n - 1}] for a route of {n}, got {corridor_index}"
            )
        self._index = int(corridor_index)
        self._complete = False

    @property
    def corridor_index(self) -> int:
        """The current corridor (0 to len(route) - 1; the last one once the route is complete)."""
        return self._index

    @property
    def route_complete(self) -> bool:
        """The UAV has passed the route's final end plane inside the last tube's extension."""
        return self._complete

    def update(self, position) -> int:
        """Advance from the UAV's global position (3,) m and return the corridor index.

        Raises :class:`ObservationError`: ``position`` when it is not a finite 3-vector within the
        plausibility limit, ``corridor_index`` when the position is inconsistent with the index (the state
        is then unchanged).  Once the route is complete the index stays and ``position`` is only checked.
        """
        p = validate_position(position)
        if self._complete:
            return self._index
        motion = np.zeros((1, 3, 3))
        motion[0, 0] = p
        _, arrived, passed = route_membership(
            self._arrays, np.zeros(1, np.int64), np.array([self._index]), motion, _FIXED_POINT
        )
        if arrived[0, 0]:
            self._index, self._complete = len(self.route) - 1, True
            return self._index
        index = min(self._index + int(passed[0]), len(self.route) - 1)
        outside = self.distances_outside(p)
        nearest = int(np.argmin(outside))
        if outside[index] > outside[nearest] + self.tolerance:
            where = "inside it" if outside[nearest] == 0.0 else f"{outside[nearest]:.2f} m outside it"
            raise ObservationError(
                "corridor_index",
                f"is {index} but the position {np.round(p, 3).tolist()} is {outside[index]:.2f} m outside "
                f"corridor {index} and nearest corridor {nearest} ({where}); tolerance {self.tolerance} m",
            )
        self._index = index
        return index

    def distances_outside(self, position) -> np.ndarray:
        """Distance (m) of a global position (3,) outside each corridor of the route, (n,): 0 inside, else
        the hypotenuse of the excess beyond the tube wall and beyond the start or the end plane (measured
        along the centre line)."""
        ra = self._arrays
        n = len(self.route)
        local = np.einsum("kj,kji->ki", np.asarray(position, float) - ra.origin[0, :n], ra.rotation[0, :n])
        progress, span, wall = span_and_wall(
            local[:, 0],
            local[:, 1],
            local[:, 2],
            ra.kind[0, :n],
            ra.length[0, :n],
            ra.major_radius[0, :n],
            ra.angle[0, :n],
            ra.tube_radius[0, :n],
        )
        along = np.maximum(np.maximum(-progress, progress - span), 0.0)
        return np.hypot(np.maximum(-wall, 0.0), along)
