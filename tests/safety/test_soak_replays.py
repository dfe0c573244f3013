"""Soak replays: every replay file in tests/safety/soak_replays/ (written by ``corridor-safe soak`` when a
flight violated what the shield guarantees) now flies with zero violations under the default shield; and
the replay mechanism itself: an unshielded soak of the same generator finds a violation, writes a replay
file, and re-flying that file shows the same violation at the same step."""

import json
from pathlib import Path

import pytest

from corridor_safe.runtime.soak import draw_flight, load_replay, replay, soak
from corridor_safe.shields import CBFShield

REPLAY_DIR = Path(__file__).parent / "soak_replays"
# file name -> reason, for a replay whose bug is not fixed yet (xfail, strict: the fix makes it fail loudly)
NOT_FIXED_YET: dict[str, str] = {}


def _replays():
    for path in sorted(REPLAY_DIR.glob("*.json")):
        reason = NOT_FIXED_YET.get(path.name)
        marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
        yield pytest.param(path, id=path.name, marks=marks)


@pytest.mark.parametrize("path", list(_replays()))
def test_a_replayed_soak_violation_now_flies_without_violations(path):
    """A flight the soak once caught violating, re-flown from its file under CBFShield(): expected no
    violation (no breach, body breach, UAV-UAV or static-object collision, bad command or exception)."""
    result = replay(path, shield=CBFShield())
    assert result.violation is None, (path.name, result.violation)


@pytest.fixture(scope="module")
def unshielded_soak(tmp_path_factory):
    directory = tmp_path_factory.mktemp("replays")
    return soak(5.0, seed=2026, replay_dir=directory, shield=None, max_flights=50), directory


def test_an_unshielded_soak_stops_at_its_first_violation_and_writes_its_replay(unshielded_soak):
    """Without the shield the generator's flights breach or collide within a few flights; expected: the
    soak stops at the first, and the one replay file it wrote names that flight and its violation."""
    report, directory = unshielded_soak
    assert report.violation is not None and report.violations == 1
    assert report.flights == report.violation["flight"] + 1
    (file,) = directory.glob("*.json")
    assert report.violation["replay"] == str(file)
    flight, recorded, shielded = load_replay(file)
    assert not shielded
    assert recorded["step"] == report.violation["step"] and recorded["kinds"] == report.violation["kinds"]
    assert flight == draw_flight(2026, report.violation["flight"])  # (seed, index) alone give the flight


def test_re_flying_the_replay_shows_the_same_violation_at_the_same_step(unshielded_soak, tmp_path):
    """The replay re-flies the flight from the state stored in the file, not from (seed, index): with the
    seed and index overwritten it still shows the recorded violation at the recorded step."""
    report, directory = unshielded_soak
    (file,) = directory.glob("*.json")
    _, recorded, _ = load_replay(file)
    assert replay(file).violation == recorded
    data = json.loads(file.read_text())
    data["flight"].update(seed=999_999, index=123_456)
    moved = tmp_path / "moved.json"
    moved.write_text(json.dumps(data))
    assert replay(moved).violation == recorded


def test_a_file_that_is_not_a_replay_is_refused_naming_it(tmp_path):
    path = tmp_path / "other.json"
    path.write_text(json.dumps({"format": "corridor_safe.route", "version": 1}))
    with pytest.raises(ValueError, match="other.json: not a corridor_safe.soak_replay version 1 file"):
        load_replay(path)
