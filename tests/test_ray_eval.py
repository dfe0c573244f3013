"""Evaluation on Ray (runtime.distributed, ``corridor-safe evaluate --workers/--ray``): the same table as a
serial run, whatever the pool does to the batches."""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import ray

from corridor_safe.core.controllers import RandomController, ScriptedController
from corridor_safe.runtime.distributed import RayPool
from corridor_safe.runtime.evaluation import BatchStore, evaluate_setting
from corridor_safe.shields import CBFShield

SCENARIO = dict(static_ncfos=4, mobile_ncfos=3)
TIMING_FIELDS = ("shield_solve_us_mean",)  # wall-clock measurements, not results


def results(record: dict) -> dict:
    return {k: v for k, v in record.items() if k not in TIMING_FIELDS}


def random_controllers():
    return functools.partial(RandomController, seed=7)


def scripted_controllers():
    return ScriptedController


def scripted_controllers_killing_first_worker(marker: str):
    """The first task to call this kills its worker process (and leaves ``marker``); later calls build
    the scripted controller."""
    if not os.path.exists(marker):
        Path(marker).touch()
        os._exit(1)
    return ScriptedController


@pytest.fixture(scope="module")
def pool():
    with RayPool(workers=2) as opened:
        yield opened


@pytest.fixture(scope="module")
def serial_shielded():
    """Scripted controller under the shield, 6 UAVs, 6 episodes in batches of 2, flown in this process."""
    return evaluate_setting(ScriptedController, "cttcttc", 6, 6, 0, batch=2, shield=CBFShield(), **SCENARIO)


def test_distributed_record_equals_serial_at_another_batch_size(pool):
    serial = evaluate_setting(random_controllers(), "cttcttc", 6, 8, 3, batch=8)
    distributed = pool.evaluate_setting(random_controllers, "cttcttc", 6, 8, 3, batch=3)
    assert results(distributed) == results(serial)


def test_distributed_shielded_record_equals_serial_at_another_batch_size(pool, serial_shielded):
    distributed = pool.evaluate_setting(
        scripted_controllers, "cttcttc", 6, 6, 0, batch=3, make_shield=CBFShield, **SCENARIO
    )
    assert distributed["shield"] and distributed["shield_intervention_rate"] > 0
    assert results(distributed) == results(serial_shielded)


def test_killed_workers_batch_is_retried_and_the_record_is_unchanged(pool, serial_shielded, tmp_path):
    marker = tmp_path / "worker-killed"
    build = functools.partial(scripted_controllers_killing_first_worker, str(marker))
    distributed = pool.evaluate_setting(build, "cttcttc", 6, 6, 0, batch=3, make_shield=CBFShield, **SCENARIO)
    assert marker.exists()  # a worker did die inside a task
    assert results(distributed) == results(serial_shielded)


def test_interrupted_run_resumes_from_the_batch_store(pool, serial_shielded, tmp_path):
    setting = dict(controller="scripted", path="cttcttc", uavs=6, episodes=6, seed=0, batch=2, shield=True)

    def interrupt(episodes: int) -> None:
        raise KeyboardInterrupt

    run = functools.partial(
        pool.evaluate_setting, scripted_controllers, "cttcttc", 6, 6, 0, batch=2, make_shield=CBFShield
    )
    with pytest.raises(KeyboardInterrupt):
        run(progress=interrupt, store=BatchStore(tmp_path, setting), **SCENARIO)
    counted = []
    store = BatchStore(tmp_path, setting)
    resumed = run(progress=counted.append, store=store, **SCENARIO)
    assert store.loaded == 1  # the batch finished before the interruption was not flown again
    assert sum(counted) == 6
    assert results(resumed) == results(serial_shielded)


def test_cli_stdout_on_a_ray_cluster_is_the_serial_runs(pool, tmp_path):
    command = [sys.executable, "-m", "corridor_safe.cli"]
    command += "evaluate --controller random --uavs 4,6 --episodes 4 --batch 2 --seed 5".split()
    address = ray.get_runtime_context().gcs_address
    serial = subprocess.run(command, capture_output=True, text=True, check=True, cwd=tmp_path)
    distributed = subprocess.run(
        command + ["--ray", address], capture_output=True, text=True, check=True, cwd=tmp_path
    )
    assert "arrival_rate" in serial.stdout
    assert distributed.stdout == serial.stdout


def test_pool_keeps_stdout_clean_and_restores_signal_handlers(pool, tmp_path):
    """In another process joining the cluster (this one already holds a Ray session): opening and
    closing a pool prints nothing on stdout and leaves SIGINT and SIGTERM as they were."""
    script = (
        "import signal, sys\n"
        "from corridor_safe.runtime.distributed import RayPool\n"
        "before = [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)]\n"
        "with RayPool(address=sys.argv[1]):\n"
        "    pass\n"
        "assert [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)] == before\n"
    )
    address = ray.get_runtime_context().gcs_address
    run = subprocess.run(
        [sys.executable, "-c", script, address], capture_output=True, text=True, cwd=tmp_path
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout == ""


def test_settings_in_flight_together_give_each_setting_its_serial_record(pool, serial_shielded):
    unshielded = evaluate_setting(random_controllers(), "ctc", 3, 4, 1, batch=4)
    settings = [
        dict(build_controllers=scripted_controllers, path="cttcttc", uavs=6, episodes=6, seed=0, batch=2)
        | dict(make_shield=CBFShield, **SCENARIO),
        dict(build_controllers=random_controllers, path="ctc", uavs=3, episodes=4, seed=1, batch=1),
    ]
    completed = []
    records = pool.evaluate_settings(settings, lambda i, record: completed.append((i, results(record))))
    assert [results(r) for r in records] == [results(serial_shielded), results(unshielded)]
    assert sorted(completed) == [(0, results(serial_shielded)), (1, results(unshielded))]


def test_cli_grid_on_a_ray_cluster_writes_the_serial_grids_tables(pool, tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text(
        "episodes = 3\nbatch = 1\n[[cells]]\ncontroller = ['scripted', 'random']\nshield = [false, true]\n"
        "path = 'ctc'\nuavs = 3\n"
    )
    command = [sys.executable, "-m", "corridor_safe.cli", "evaluate", "--grid", str(grid)]
    address = ray.get_runtime_context().gcs_address
    subprocess.run(command + ["--out", "serial"], capture_output=True, check=True, cwd=tmp_path)
    subprocess.run(
        command + ["--out", "ray", "--ray", address], capture_output=True, check=True, cwd=tmp_path
    )
    names = sorted(p.name for p in (tmp_path / "serial").glob("*.json"))
    assert len(names) == 4 and names == sorted(p.name for p in (tmp_path / "ray").glob("*.json"))
    for name in names:
        serial, distributed = (
            json.loads((tmp_path / d / name).read_text())["results"] for d in ("serial", "ray")
        )
        assert [results(r) | {"wall_s": 0} for r in distributed] == [
            results(r) | {"wall_s": 0} for r in serial
        ]
