"""TrainConfig refuses a field of the wrong type or outside its range, naming the field; configs load by
name; every stored run's config still loads."""

import dataclasses
import json
import math
import re
import typing
from pathlib import Path

import pytest

from corridor_safe.train.config import (
    CONFIG_DIR,
    FIELD_RANGES,
    TrainConfig,
    config_path,
    load_config,
    named_configs,
)

FIELDS = {f.name: f for f in dataclasses.fields(TrainConfig)}
HINTS = typing.get_type_hints(TrainConfig)
LAB_RUNS = Path(__file__).resolve().parents[1] / "lab" / "runs"


def _scalar_kind(name):
    hint = HINTS[name]
    return typing.get_args(hint)[0] if typing.get_origin(hint) is tuple else hint


def test_every_numeric_field_has_a_range_and_every_other_is_a_flag_or_a_string():
    for name in FIELDS:
        if _scalar_kind(name) in (int, float):
            assert name in FIELD_RANGES, name
        else:
            assert _scalar_kind(name) in (bool, str), name
    assert set(FIELD_RANGES) <= set(FIELDS)


def _outside(name):
    """Values just outside the range of field ``name`` (below and, where bounded, above)."""
    interval = FIELD_RANGES[name]
    kind = _scalar_kind(name)
    below = interval.low if interval.low_open else interval.low - (1 if kind is int else 1e-9)
    values = [("low", below)]
    if math.isfinite(interval.high):
        above = interval.high if interval.high_open else interval.high + (1 if kind is int else 1e-9)
        values.append(("high", above))
    return values


def _field_value(name, end, bad):
    default = getattr(TrainConfig(), name)
    if not isinstance(default, tuple):
        return bad
    items = list(default) or [1]
    items[0 if end == "low" else -1] = bad
    return items


@pytest.mark.parametrize(
    "name, end, bad",
    [(name, end, bad) for name in FIELD_RANGES for end, bad in _outside(name)],
)
def test_a_value_outside_a_fields_range_is_refused_naming_the_field(name, end, bad):
    value = _field_value(name, end, bad)
    with pytest.raises(ValueError, match=rf"^{name} must be (in|>|>=) .*, got {re.escape(repr(value))}$"):
        TrainConfig.from_dict({name: value})


@pytest.mark.parametrize("name", list(FIELDS))
def test_a_value_of_the_wrong_type_is_refused_naming_the_field(name):
    kind = _scalar_kind(name)
    wrong = "sixteen" if kind is not str else 16
    value = [wrong] if typing.get_origin(HINTS[name]) is tuple else wrong
    with pytest.raises(ValueError, match=rf"^{name} must be "):
        TrainConfig.from_dict({name: value})


@pytest.mark.parametrize(
    "data, message",
    [
        ({"d_model": "sixteen"}, "d_model must be an integer, got 'sixteen'"),
        ({"actor_lr": -1}, "actor_lr must be > 0, got -1"),
        ({"gamma": 3}, "gamma must be in (0, 1], got 3"),
        ({"total_iterations": 2.0}, "total_iterations must be an integer, got 2.0"),
        ({"tensorboard": 1}, "tensorboard must be true or false, got 1"),
        ({"num_uavs": [4]}, "num_uavs must be a list of 2 integers, got [4]"),
        ({"num_uavs": [12, 4]}, "num_uavs must be an inclusive range [low, high], got [12, 4]"),
        ({"patterns": []}, "patterns must name at least one route type"),
        ({"patterns": ["cttxc"]}, "patterns: pattern must be a non-empty string of 'c' and 't', got 'cttxc'"),
        ({"zeta_start": 0.5, "zeta_max": 0.4}, "zeta_start 0.5 exceeds zeta_max 0.4"),
        ({"actor_rl": 1e-3}, "unknown key 'actor_rl' (did you mean 'actor_lr'?)"),
        ({"colour": 1}, "unknown key 'colour'"),
    ],
)
def test_named_mistakes(data, message):
    with pytest.raises(ValueError) as err:
        TrainConfig.from_dict(data)
    assert str(err.value) == message


def test_a_number_field_takes_an_integer_as_written():
    assert TrainConfig.from_dict({"max_seconds": 4500}).max_seconds == 4500


def test_a_config_file_error_names_the_file_and_the_field(tmp_path):
    path = tmp_path / "lr.toml"
    path.write_text(f'base = "{(CONFIG_DIR / "smoke.toml").as_posix()}"\nactor_lr = -1\n')
    with pytest.raises(ValueError) as err:
        load_config(path)
    assert str(err.value) == f"training config {path}: actor_lr must be > 0, got -1"


def test_shipped_configs_load_by_name():
    assert {"smoke", "default", "default-curriculum", "paper", "ablations/no-bc"} <= set(named_configs())
    for name in named_configs():
        assert load_config(name) == load_config(CONFIG_DIR / f"{name}.toml")
    assert config_path("ablations/no-bc") == CONFIG_DIR / "ablations" / "no-bc.toml"
    with pytest.raises(ValueError, match=r"did you mean 'default'\?"):
        load_config("defualt")


@pytest.mark.skipif(not LAB_RUNS.is_dir(), reason="no stored runs in this checkout")
def test_every_stored_runs_config_still_loads():
    stored = sorted(LAB_RUNS.rglob("config.json"))
    assert stored
    for path in stored:
        TrainConfig.from_dict(json.loads(path.read_text())["config"])


def test_a_base_that_is_not_a_file_name_is_named(tmp_path):
    path = tmp_path / "base.toml"
    path.write_text("base = 3\n")
    with pytest.raises(ValueError) as err:
        load_config(path)
    assert str(err.value) == f"training config {path}: base must be a file name (a string), got 3"
