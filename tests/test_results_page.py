"""The results page ``lab/RESULTS.md`` and its figures are what ``lab/scripts/results_page.py`` generates from
the lab's JSON files; ``--check`` says so, and fails on a page or a figure that no longer matches them."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("matplotlib")

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "lab" / "scripts" / "results_page.py"


def results_page(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, cwd=REPO)


@pytest.fixture
def lab(tmp_path):
    """A copy of the lab's inputs, page and figures (not its scripts)."""
    copy = tmp_path / "lab"
    shutil.copytree(REPO / "lab", copy, ignore=shutil.ignore_patterns("scripts", "__pycache__"))
    return copy


def test_the_committed_results_page_and_figures_are_up_to_date():
    result = results_page("--check")
    assert result.returncode == 0, result.stderr


def test_a_hand_edited_page_fails_the_check(lab):
    page = lab / "RESULTS.md"
    page.write_text(page.read_text().replace("| 0.", "| 1.", 1))
    result = results_page("--check", "--lab", str(lab))
    assert result.returncode == 1 and "RESULTS.md differs from the generated page" in result.stderr


def test_a_changed_measurement_makes_page_and_figure_stale_until_regenerated(lab):
    table = lab / "results" / "tables" / "default-int8_no-shield_cttcttc_12.json"
    data = json.loads(table.read_text())
    data["results"][0]["arrival_rate"] = 0.5
    table.write_text(json.dumps(data))
    result = results_page("--check", "--lab", str(lab))
    assert result.returncode == 1
    assert "RESULTS.md differs" in result.stderr
    assert "arrival.png is missing or plots other data" in result.stderr
    assert results_page("--lab", str(lab)).returncode == 0
    assert "| shipped policy, int8, no shield | 0.958 | 0.500 |" in (lab / "RESULTS.md").read_text()
    assert results_page("--check", "--lab", str(lab)).returncode == 0
    leftovers = [p.name for p in lab.rglob(".*") if p.name != ".gitignore"]
    assert not leftovers  # each file written atomically: no temporary file left behind


def test_a_missing_figure_fails_the_check(lab):
    (lab / "figures" / "shield.png").unlink()
    result = results_page("--check", "--lab", str(lab))
    assert result.returncode == 1 and "shield.png is missing" in result.stderr
