"""Evaluation grids: many settings of ``corridor-safe evaluate`` in one TOML file (``evaluate --grid``).

A grid file holds the settings shared by every cell at the top level and ``[[cells]]`` blocks, each
expanded to the product of its lists::

    episodes = 300            # seeded episodes per setting (default 300)
    seed = 0                  # base seed (default 0); episode i is seeded from (seed, i) alone
    batch = 50                # episodes simulated together (default 50; results do not depend on it)
    static_ncfos = 4          # defaults: the scenario's 4 static and 3 mobile NCFOs, in-step incidents
    mobile_ncfos = 3
    incident_check = "in_step"

    [[cells]]
    controller = ["default"]  # scripted | random | full-thrust | default (the shipped policy) | FILE.onnx
    precision = ["int8", "fp32"]   # only with "default": which shipped file (default ["int8"])
    shield = [false, true]
    path = ["cttcttc", "cttcttcttc"]
    uavs = [12, 36]

Every setting is one file ``OUT/<label>_<shield|no-shield>_<path>_<uavs>.json`` in the form ``evaluate
--json`` writes; the label is the controller's name, ``default-int8`` / ``default-fp32``, or an ONNX file's
stem.  A setting whose file exists is not flown again (its recorded episodes and seed must match the grid),
so an interrupted grid resumes; a setting cut off mid-way resumes from its finished batches.
"""

from __future__ import annotations

import argparse
import tomllib
from dataclasses import dataclass
from pathlib import Path

from corridor_safe.core.arguments import did_you_mean, route_type, uav_count
from corridor_safe.core.env import INCIDENT_CHECKS
from corridor_safe.core.scenario import DEFAULT_SCENARIO

from .controllers import BUILT_IN_CONTROLLERS, is_controller_name

__all__ = ["Grid", "GridSetting", "load_grid"]

PRECISIONS = ("int8", "fp32")
_CELL_KEYS = ("controller", "precision", "shield", "path", "uavs")
_SHARED_INTEGERS = {"episodes": 1, "seed": 0, "batch": 1, "static_ncfos": 0, "mobile_ncfos": 0}  # key: least
_TOP_KEYS = (*_SHARED_INTEGERS, "incident_check", "cells")


@dataclass(frozen=True)
class GridSetting:
    """One evaluation setting of a grid.  ``controller`` is what ``evaluate --controller`` takes (a built-in
    name or an ONNX file); ``precision`` is the shipped file's for ``default``, else None."""

    label: str
    controller: str
    precision: str | None
    shield: bool
    path: str
    uavs: int

    @property
    def file_name(self) -> str:
        return f"{self.label}_{'shield' if self.shield else 'no-shield'}_{self.path}_{self.uavs}.json"


@dataclass(frozen=True)
class Grid:
    """The settings of a grid file, in file order without repeats, and what they share."""

    settings: tuple[GridSetting, ...]
    episodes: int = 300
    seed: int = 0
    batch: int = 50
    static_ncfos: int = DEFAULT_SCENARIO.static_ncfos
    mobile_ncfos: int = DEFAULT_SCENARIO.mobile_ncfos
    incident_check: str = "in_step"


class GridError(ValueError):
    """A grid file that cannot be used; the message names the file and the field."""


def _integer(where: str, value, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise GridError(f"{where} must be an integer >= {low}, got {value!r}")
    return value


def _list(where: str, value) -> list:
    values = value if isinstance(value, list) else [value]
    if not values:
        raise GridError(f"{where} is an empty list")
    return values


def _unknown(where: str, table: dict, known: tuple[str, ...]) -> None:
    for key in table:
        if key not in known:
            raise GridError(f"{where}: unknown key {key!r}{did_you_mean(key, known)}")


def _cell_settings(where: str, cell) -> list[GridSetting]:
    if not isinstance(cell, dict):
        raise GridError(f"{where} must be a table ([[cells]]), got {cell!r}")
    _unknown(where, cell, _CELL_KEYS)
    for key in ("controller", "shield", "path", "uavs"):
        if key not in cell:
            raise GridError(f"{where}: missing key {key!r}")
    controllers = _list(f"{where}.controller", cell["controller"])
    for c in controllers:
        if not isinstance(c, str) or not is_controller_name(c):
            raise GridError(
                f"{where}.controller: {c!r} is not one of {', '.join(BUILT_IN_CONTROLLERS)} or an .onnx file"
                f"{did_you_mean(str(c), BUILT_IN_CONTROLLERS)}"
            )
    precisions = _list(f"{where}.precision", cell.get("precision", ["int8"]))
    for p in precisions:
        if p not in PRECISIONS:
            raise GridError(f"{where}.precision: {p!r} is not one of {', '.join(PRECISIONS)}")
    if "precision" in cell and controllers != ["default"]:
        raise GridError(f"{where}.precision applies to controller 'default' (the shipped files) only")
    shields = _list(f"{where}.shield", cell["shield"])
    if not all(isinstance(s, bool) for s in shields):
        raise GridError(f"{where}.shield must hold true/false, got {cell['shield']!r}")
    paths = _list(f"{where}.path", cell["path"])
    uav_values = _list(f"{where}.uavs", cell["uavs"])
    for p in paths:
        try:
            route_type(p if isinstance(p, str) else "")
        except argparse.ArgumentTypeError as exc:
            raise GridError(f"{where}.path: {p!r}: {exc}") from None
    uavs = []
    for n in uav_values:
        try:
            uavs.append(uav_count(str(_integer(f"{where}.uavs", n, 1))))
        except argparse.ArgumentTypeError as exc:
            raise GridError(f"{where}.uavs: {exc}") from None
    out = []
    for c in controllers:
        for precision in precisions if c == "default" else [None]:
            label = f"default-{precision}" if c == "default" else c
            if c.lower().endswith(".onnx"):
                label = Path(c).stem
            for shield in shields:
                for path in paths:
                    for n in uavs:
                        out.append(GridSetting(label, c, precision, shield, path, n))
    return out


def load_grid(path: str | Path) -> Grid:
    """The grid in ``path`` (TOML, see the module docstring); a :class:`GridError` (a ValueError) naming the
    file and the field for anything that cannot be used, before anything is flown."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise GridError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise GridError(f"{path}: not a TOML file ({exc})") from None
    _unknown(str(path), data, _TOP_KEYS)
    cells = data.get("cells")
    if not isinstance(cells, list) or not cells:
        raise GridError(f"{path}: no [[cells]] blocks")
    settings: dict[GridSetting, None] = {}
    for k, cell in enumerate(cells):
        for s in _cell_settings(f"{path}: cells[{k}]", cell):
            settings.setdefault(s)
    labels: dict[str, str] = {}
    for s in settings:
        if labels.setdefault(s.label, s.controller) != s.controller:
            raise GridError(
                f"{path}: controllers {labels[s.label]!r} and {s.controller!r} share the label {s.label!r}"
            )
    shared: dict = {}
    for key, low in _SHARED_INTEGERS.items():  # (absent keys keep Grid's defaults)
        if key in data:
            shared[key] = _integer(f"{path}: {key}", data[key], low)
    if "incident_check" in data:
        if data["incident_check"] not in INCIDENT_CHECKS:
            raise GridError(
                f"{path}: incident_check must be one of {', '.join(INCIDENT_CHECKS)}, "
                f"got {data['incident_check']!r}"
            )
        shared["incident_check"] = data["incident_check"]
    return Grid(tuple(settings), **shared)
