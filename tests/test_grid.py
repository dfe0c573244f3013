"""``corridor-safe evaluate --grid FILE --out DIR``: every setting of a grid file in its own table, the same
table ``evaluate --json`` writes for that setting, resumed setting by setting."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import corridor_safe.cli
from corridor_safe.cli import main
from corridor_safe.runtime.grid import GridError, load_grid

UNMEASURED = ("wall_s", "shield_solve_us_mean")  # wall-clock, not results

GRID = """
episodes = 2
seed = 3
batch = 1

[[cells]]
controller = ["scripted", "random"]
shield = [false, true]
path = "ctc"
uavs = [2]
"""


def rows(path) -> list[dict]:
    return [
        {k: v for k, v in r.items() if k not in UNMEASURED} for r in json.loads(path.read_text())["results"]
    ]


def write(tmp_path, text: str, name: str = "grid.toml"):
    f = tmp_path / name
    f.write_text(text)
    return f


def test_a_cell_expands_to_the_product_of_its_lists_with_labels_and_file_names(tmp_path):
    grid = load_grid(
        write(
            tmp_path,
            """
[[cells]]
controller = "default"
precision = ["int8", "fp32"]
shield = [false, true]
path = ["cttcttc", "cttcttcttc"]
uavs = [12, 36]

[[cells]]  # a repeat of one setting is flown once
controller = "default"
shield = true
path = "cttcttc"
uavs = 12
""",
        )
    )
    assert len(grid.settings) == 16
    assert (grid.episodes, grid.seed, grid.batch) == (300, 0, 50)
    names = {s.file_name for s in grid.settings}
    assert "default-int8_no-shield_cttcttc_12.json" in names
    assert "default-fp32_shield_cttcttcttc_36.json" in names


def test_the_lab_grid_names_exactly_the_lab_tables():
    grid = load_grid(Path(__file__).parents[1] / "lab" / "tables.toml")
    assert len(grid.settings) == 40
    assert {s.label for s in grid.settings} == {
        "scripted",
        "full-thrust",
        "random",
        "default-int8",
        "default-fp32",
    }


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "episods = 3\n[[cells]]\ncontroller='scripted'\nshield=false\npath='ctc'\nuavs=2",
            "did you mean 'episodes'",
        ),
        ("[[cells]]\ncontroller='scriptd'\nshield=false\npath='ctc'\nuavs=2", "did you mean 'scripted'"),
        ("[[cells]]\ncontroller='scripted'\nshield=false\npath='cxc'\nuavs=2", "cells[0].path"),
        ("[[cells]]\ncontroller='scripted'\nshield=false\npath='ctc'\nuavs=0", "cells[0].uavs"),
        ("[[cells]]\ncontroller='scripted'\nshield='yes'\npath='ctc'\nuavs=2", "cells[0].shield"),
        ("[[cells]]\ncontroller='scripted'\nprecision='fp32'\nshield=true\npath='ctc'\nuavs=2", "precision"),
        ("[[cells]]\ncontroller='scripted'\nshield=true\nuavs=2", "missing key 'path'"),
        ("episodes = 0\n[[cells]]\ncontroller='scripted'\nshield=true\npath='ctc'\nuavs=2", "episodes"),
        ("episodes = 3", "no [[cells]]"),
        ("[[cells]\n", "not a TOML file"),
    ],
)
def test_a_bad_grid_is_one_line_naming_the_field_before_anything_flies(tmp_path, capsys, text, message):
    f = write(tmp_path, text)
    with pytest.raises(GridError, match=message.replace("[", r"\[").replace("(", r"\(")):
        load_grid(f)
    assert main(["evaluate", "--grid", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err
    assert not (tmp_path / "out").exists()


def test_grid_options_are_not_mixed_with_a_single_setting(tmp_path, capsys):
    f = write(tmp_path, GRID)
    assert main(["evaluate", "--grid", str(f), "--out", str(tmp_path), "--uavs", "6"]) == 2
    assert "argument --uavs: set in the grid file" in capsys.readouterr().err
    assert main(["evaluate", "--grid", str(f)]) == 2
    assert "argument --out: required with --grid" in capsys.readouterr().err
    assert main(["evaluate", "--out", str(tmp_path)]) == 2
    assert "argument --out: only with --grid" in capsys.readouterr().err
    assert main(["evaluate", "--grid", str(tmp_path / "missing.toml"), "--out", str(tmp_path)]) == 2
    assert "missing.toml: cannot be read" in capsys.readouterr().err


def test_each_setting_is_the_table_evaluate_writes_for_it_and_a_rerun_flies_nothing(tmp_path, monkeypatch):
    grid, out = write(tmp_path, GRID), tmp_path / "tables"
    assert main(["evaluate", "--grid", str(grid), "--out", str(out)]) == 0
    files = sorted(p.name for p in out.glob("*.json"))
    assert files == [f"{c}_{s}_ctc_2.json" for c in ("random", "scripted") for s in ("no-shield", "shield")]
    assert not (out / "batches").exists()  # the finished batches are cleared
    for controller in ("scripted", "random"):
        for shield in ("--no-shield", "--shield"):
            single = tmp_path / f"{controller}{shield}.json"
            argv = ["evaluate", "--controller", controller, shield, "--path", "ctc", "--uavs", "2"]
            argv += ["--episodes", "2", "--seed", "3", "--batch", "1", "--json", str(single)]
            assert main(argv) == 0
            assert rows(out / f"{controller}_{shield[2:]}_ctc_2.json") == rows(single)

    def must_not_fly(*args, **kwargs):
        raise AssertionError("a setting already in --out was flown again")

    monkeypatch.setattr(corridor_safe.cli, "evaluate_setting", must_not_fly)
    assert main(["evaluate", "--grid", str(grid), "--out", str(out)]) == 0


def test_a_table_flown_otherwise_is_refused_not_silently_kept(tmp_path, capsys):
    grid, out = write(tmp_path, GRID), tmp_path / "tables"
    assert main(["evaluate", "--grid", str(grid), "--out", str(out)]) == 0
    capsys.readouterr()
    write(tmp_path, GRID.replace("episodes = 2", "episodes = 3"))
    assert main(["evaluate", "--grid", str(grid), "--out", str(out)]) == 2
    assert "flown with episodes 2, not 3" in capsys.readouterr().err


def test_an_interrupted_grid_keeps_finished_settings_and_batches(tmp_path, monkeypatch):
    grid, out = write(tmp_path, GRID), tmp_path / "tables"
    real = corridor_safe.cli.evaluate_setting
    flown = []

    def stop_at_the_third_setting(*args, **kwargs):
        flown.append(args[1:3])
        if len(flown) == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(corridor_safe.cli, "evaluate_setting", stop_at_the_third_setting)
    assert main(["evaluate", "--grid", str(grid), "--out", str(out)]) == 130
    assert len(list(out.glob("*.json"))) == 2
    flown.clear()
    monkeypatch.setattr(
        corridor_safe.cli, "evaluate_setting", lambda *a, **k: flown.append(a) or real(*a, **k)
    )
    assert main(["evaluate", "--grid", str(grid), "--out", str(out)]) == 0
    assert len(flown) == 2 and len(list(out.glob("*.json"))) == 4
