"""Command-line plumbing shared by every ``corridor-safe`` subcommand, whatever floor defines it.

* :class:`CommandParser`: an ``argparse.ArgumentParser`` whose errors are one line on stderr
  (``PROG: error: argument --seed: ...``, exit status 2, no usage block) and whose ``--help`` shows each
  option's default.  Subparsers made with ``add_subparsers().add_parser`` inherit both.
* Argument types that refuse a bad value while the command line is parsed, before any work starts:
  :func:`int_at_least`, :func:`number_in`, :func:`route_type(s) <route_types>`,
  :func:`uav_count(s) <uav_counts>`.
* :func:`require_extra`: a clear error naming the ``pip install`` that provides a missing optional module.
* :func:`one_line`: an error message folded onto one line; :func:`did_you_mean`: the nearest valid name.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import math
from collections.abc import Callable

from .env import release_spots
from .geometry import Route

__all__ = [
    "CommandParser",
    "DefaultsHelpFormatter",
    "did_you_mean",
    "int_at_least",
    "number_in",
    "route_type",
    "route_types",
    "uav_count",
    "uav_counts",
    "require_extra",
    "one_line",
    "EXTRA_OF_MODULE",
]

# The pyproject extra that installs each optional module the commands import (for an import that fails
# deeper down than a command's own require_extra check).
EXTRA_OF_MODULE = {
    "torch": "train",
    "tensorboard": "train",
    "safetensors": "train",
    "tqdm": "train",
    "onnx": "export",
    "onnxscript": "export",
    "matplotlib": "plot",
    "PIL": "plot",
    "mcap": "log",
}


def did_you_mean(word: str, choices) -> str:
    """`` (did you mean 'x'?)`` naming the choice nearest to ``word``, or "" when none is near."""
    close = difflib.get_close_matches(word, list(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def one_line(message) -> str:
    """``message`` with its lines joined by ' ' (an error is one line on stderr)."""
    return " ".join(part.strip() for part in str(message).splitlines() if part.strip())


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` shows ``(default: X)`` after every option that takes a value and has a default (None
    shows nothing; an on/off flag is off unless given)."""

    def _get_help_string(self, action):
        flag = action.nargs == 0 and not isinstance(action, argparse.BooleanOptionalAction)
        if flag or action.default is None or action.help is None or "%(default)" in action.help:
            return action.help
        return super()._get_help_string(action)


class CommandParser(argparse.ArgumentParser):
    """ArgumentParser with one-line errors (exit status 2) and defaults in ``--help``."""

    def __init__(self, *args, formatter_class=DefaultsHelpFormatter, **kwargs):
        super().__init__(*args, formatter_class=formatter_class, **kwargs)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {one_line(message)}\n")


def int_at_least(low: int) -> Callable[[str], int]:
    """Argument type: an integer >= ``low``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < low:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {text!r}")
        return value

    return parse


def number_in(low: float, high: float = math.inf, low_open: bool = False) -> Callable[[str], float]:
    """Argument type: a finite number in [low, high] (``(low, high]`` with ``low_open``)."""
    if math.isfinite(high):
        wanted = f"in {'(' if low_open else '['}{low:g}, {high:g}]"
    else:
        wanted = f"{'>' if low_open else '>='} {low:g}"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and (value > low if low_open else value >= low) and value <= high):
            raise argparse.ArgumentTypeError(f"must be a number {wanted}, got {text!r}")
        return value

    return parse


def route_type(text: str) -> str:
    """Argument type: one route type string (``cttcttc``: 'c' cylinder, 't' torus)."""
    try:
        Route.generate(text, rng=0)  # the one home of the route-type rule
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def route_types(text: str) -> list[str]:
    """Argument type: comma-separated route type strings (``cttcttc,ct``), every one checked."""
    return [route_type(p.strip()) for p in text.split(",")]


def uav_count(text: str) -> int:
    """Argument type: a number of UAVs, 1..(number of release spots)."""
    spots = len(release_spots())
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= spots:
        raise argparse.ArgumentTypeError(f"UAV counts must lie in 1..{spots} (release spots), got {text!r}")
    return value


def uav_counts(text: str) -> list[int]:
    """Argument type: comma-separated UAV counts, each in 1..(number of release spots)."""
    return [uav_count(v.strip()) for v in text.split(",")]


def require_extra(purpose: str, extra: str, *modules: str) -> None:
    """Raise ``ValueError`` naming ``pip install 'corridor-safe[extra]'`` if one of ``modules`` cannot be
    imported (``purpose`` reads e.g. "render")."""
    for module in modules:
        try:
            importlib.import_module(module)
        except ImportError:
            raise ValueError(
                f"{purpose} needs {module}, which is not installed: pip install 'corridor-safe[{extra}]'"
            ) from None
