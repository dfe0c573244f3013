import json
import sys

import pytest

from corridor_safe.cli import main
from corridor_safe.core.controllers import ScriptedController
from corridor_safe.runtime.evaluation import BatchStore, evaluate_setting

FIELDS = (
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
    "shield_interventions",
)


def test_demo_runs_end_to_end_and_writes_the_json(tmp_path, capsys):
    out = tmp_path / "demo.json"
    assert main(["demo", "--episodes", "3", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "arrival_rate" in printed and "cttcttc" in printed
    plain, shielded = json.loads(out.read_text())["results"]
    for record in (plain, shielded):
        assert all(f in record for f in FIELDS)
        assert record["uavs"] == 12 and record["episodes"] == 3 and record["path"] == "cttcttc"
        assert record["uav_flights"] == 36
    assert (plain["shield"], shielded["shield"]) == (False, True)
    assert plain["shield_interventions"] == 0 and shielded["shield_interventions"] > 0
    assert shielded["breaches"] == 0 and shielded["collisions_uav"] == 0
    assert "SafePolicy.act() latency" in printed
    data = json.loads(out.read_text())
    assert data["model_metadata"]["precision"] == "int8-dynamic" and data["latency"]
    assert {row["part"] for row in data["latency"]} == {"encode", "actor", "shield", "act"}


def test_evaluate_writes_one_record_per_setting(tmp_path):
    out = tmp_path / "eval.json"
    assert (
        main(
            [
                "evaluate",
                "--controller",
                "random",
                "--path",
                "cttcttc,ct",
                "--uavs",
                "2,3",
                "--episodes",
                "4",
                "--seed",
                "7",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    results = json.loads(out.read_text())["results"]
    assert [(r["path"], r["uavs"]) for r in results] == [("cttcttc", 2), ("cttcttc", 3), ("ct", 2), ("ct", 3)]
    for r in results:
        assert r["uav_flights"] == 4 * r["uavs"]
        assert (
            r["collisions_uav"]
            + r["collisions_ncfo"]
            + r["breaches"]
            + r["timeouts"]
            + round(r["arrival_rate"] * r["uav_flights"])
            == r["uav_flights"]
        )


def test_evaluate_is_reproducible_and_endpoint_check_is_selectable(tmp_path):
    a, b, c = (tmp_path / n for n in ("a.json", "b.json", "c.json"))
    args = ["evaluate", "--uavs", "12", "--episodes", "6", "--seed", "3", "--batch", "4"]
    assert main(args + ["--json", str(a)]) == 0
    assert main(args[:-2] + ["--batch", "6", "--json", str(b)]) == 0
    assert main(args + ["--incident-check", "endpoint", "--json", str(c)]) == 0
    ra, rb, rc = (json.loads(p.read_text())["results"][0] for p in (a, b, c))
    for key in ("arrival_rate", "collisions_uav", "collisions_ncfo", "breaches", "mean_travel_time"):
        assert ra[key] == rb[key], key  # batch size does not change the episodes
    assert rc["incident_check"] == "endpoint"


@pytest.mark.parametrize(
    "controller, message",
    [("missing.onnx", "missing.onnx: does not exist"), ("nonsense", "unknown controller 'nonsense'")],
)
def test_unavailable_controllers_fail_clearly(controller, message, capsys):
    assert main(["evaluate", "--controller", controller, "--uavs", "2", "--episodes", "1"]) == 2
    assert message in capsys.readouterr().err


def test_bench_sim_reports_agent_steps_per_s(tmp_path):
    out = tmp_path / "bench.json"
    assert main(["bench", "sim", "--envs", "4", "--uavs", "3", "--steps", "10", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["agent_steps_per_s"] > 0 and result["envs"] == 4


def test_render_writes_a_png(tmp_path):
    out = tmp_path / "frame.png"
    assert (
        main(
            ["render", "--path", "ct", "--uavs", "3", "--max-steps", "5", "--zeta", "0.3", "--out", str(out)]
        )
        == 0
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_an_interrupted_evaluation_resumes_from_its_finished_batches(tmp_path):
    setting = dict(controller="scripted", path="cttcttc", uavs=6, episodes=6, seed=4, batch=2)
    kwargs = dict(path="cttcttc", uavs=6, episodes=6, seed=4, batch=2)
    calls = []

    def interrupted_factory():
        calls.append(1)
        if len(calls) == 3:  # the third batch is cut off, as by Ctrl-C
            raise KeyboardInterrupt
        return ScriptedController()

    store = BatchStore(tmp_path / "batches", setting)
    with pytest.raises(KeyboardInterrupt):
        evaluate_setting(interrupted_factory, store=store, **kwargs)
    assert len(list((tmp_path / "batches").glob("*.json"))) == 2
    resumed_store = BatchStore(tmp_path / "batches", setting)
    resumed = evaluate_setting(ScriptedController, store=resumed_store, **kwargs)
    assert resumed_store.loaded == 2
    assert resumed == evaluate_setting(ScriptedController, **kwargs)  # the same as never interrupted
    # Another setting never reads these batches.
    other = BatchStore(tmp_path / "batches", dict(setting, seed=5))
    assert other.load(0, 2) is None
    resumed_store.clear()
    assert not (tmp_path / "batches").exists()


def test_evaluate_removes_its_batches_once_the_table_is_written(tmp_path):
    out = tmp_path / "eval.json"
    assert main(["evaluate", "--uavs", "3", "--episodes", "4", "--batch", "2", "--json", str(out)]) == 0
    assert out.exists() and not (tmp_path / "eval.json.batches").exists()
    assert json.loads(out.read_text())["results"][0]["batches_resumed"] == 0


def _train(capsys, *args) -> str:
    assert main(["train", *args]) == 0
    return capsys.readouterr().out


def test_resume_of_a_finished_run_says_nothing_to_do_and_total_iterations_extends_it(tmp_path, capsys):
    run = tmp_path / "run"
    first = json.loads(_train(capsys, "--config", "smoke", "--out", str(run)))
    assert (first["iteration"], first["stopped_by"]) == (2, "total_iterations")
    written = {p: p.stat().st_mtime_ns for p in run.rglob("*")}
    assert _train(capsys, "--resume", str(run)).splitlines() == [
        f"nothing to do: {run} stopped at iteration 2: its total_iterations = 2 are done; "
        "extend it with --total-iterations N (more than 2)"
    ]
    assert {p: p.stat().st_mtime_ns for p in run.rglob("*")} == written
    extended = json.loads(_train(capsys, "--resume", str(run), "--total-iterations", "3"))
    assert (extended["iteration"], extended["iterations_run"]) == (3, 1)
    assert len((run / "progress.jsonl").read_text().splitlines()) == 3


def test_a_run_stopped_by_max_seconds_resumes_with_a_larger_budget(tmp_path, capsys):
    run = tmp_path / "run"
    first = json.loads(_train(capsys, "--config", "smoke", "--out", str(run), "--max-seconds", "1e-6"))
    assert first["stopped_by"] == "max_seconds" and first["iteration"] < 2
    (line,) = _train(capsys, "--resume", str(run)).splitlines()
    assert line.startswith(f"nothing to do: {run} stopped at iteration {first['iteration']}: its max_seconds")
    assert "--max-seconds S" in line
    resumed = json.loads(_train(capsys, "--resume", str(run), "--max-seconds", "0"))
    assert (resumed["iteration"], resumed["stopped_by"]) == (2, "total_iterations")


def test_progress_shows_only_on_a_terminal_and_is_erased_before_the_table(monkeypatch, capsys):
    args = ["evaluate", "--uavs", "2", "--episodes", "2", "--batch", "1"]
    assert main(args) == 0
    assert capsys.readouterr().err == ""  # stderr is no terminal here: no progress at all
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "2/2" in err or "2 UAVs" in err  # the bar was drawn
    assert "\n" not in err and err.endswith("\r") and err.rsplit("\r", 2)[-2].strip() == ""  # then erased
