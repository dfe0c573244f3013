"""Training with rollouts on Ray actors (``corridor-safe train --rollout-workers N [--ray ADDRESS]``): one
worker trains exactly the single-process run, two workers train and resume, with or without Ray."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import pytest
import ray
import torch

import corridor_safe.train.trainer
from corridor_safe.cli import main
from corridor_safe.train.config import load_config
from corridor_safe.train.rollout_workers import share_config
from corridor_safe.train.trainer import CHECKPOINT, load_checkpoint, run_training

UNMEASURED = ("seconds", "agent_steps_per_s", "rollout_seconds")


def progress(run) -> list[dict]:
    lines = (run / "progress.jsonl").read_text().splitlines()
    return [{k: v for k, v in json.loads(line).items() if k not in UNMEASURED} for line in lines]


def weights(run) -> dict:
    return load_checkpoint(run / CHECKPOINT)["model"]


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


def test_environments_and_transitions_are_shared_out_whole():
    config = dataclasses.replace(load_config("smoke"), num_envs=5, batch_transitions=301)
    shares = [share_config(config, 2, i) for i in range(2)]
    assert [s.num_envs for s in shares] == [3, 2]
    assert [s.batch_transitions for s in shares] == [151, 151]
    with pytest.raises(ValueError, match="--rollout-workers must lie in 1..num_envs = 5"):
        share_config(config, 6, 0)


def train(*argv: str, cwd) -> None:
    """``corridor-safe train ARGV`` in a child process (this one holds the test's Ray session)."""
    subprocess.run(
        [sys.executable, "-m", "corridor_safe.cli", "train", *argv], check=True, cwd=cwd, capture_output=True
    )


def test_one_rollout_worker_trains_bit_for_bit_the_single_process_run(cluster, tmp_path):
    assert main(["train", "--config", "smoke", "--out", str(tmp_path / "local")]) == 0
    train("--config", "smoke", "--out", "ray", "--rollout-workers", "1", "--ray", cluster, cwd=tmp_path)
    assert progress(tmp_path / "ray") == progress(tmp_path / "local")
    local, distributed = weights(tmp_path / "local"), weights(tmp_path / "ray")
    assert local.keys() == distributed.keys()
    for name, tensor in local.items():
        assert torch.equal(distributed[name], tensor), name


def test_two_rollout_workers_train_and_the_run_resumes_with_or_without_ray(cluster, tmp_path):
    run = tmp_path / "run"
    train("--config", "smoke", "--out", "run", "--rollout-workers", "2", "--ray", cluster, cwd=tmp_path)
    first = progress(run)
    assert [r["iteration"] for r in first] == [1, 2]
    assert all(r["episodes"] >= 2 for r in first)  # both workers' episodes reach the curriculum
    assert main(["train", "--resume", str(run), "--total-iterations", "3"]) == 0  # in this process
    train(
        "--resume", "run", "--total-iterations", "4", "--rollout-workers", "2", "--ray", cluster, cwd=tmp_path
    )
    records = progress(run)
    assert [r["iteration"] for r in records] == [1, 2, 3, 4] and records[:2] == first
    assert load_checkpoint(run / CHECKPOINT)["iteration"] == 4


def test_bad_worker_options_are_one_line_before_anything_is_written(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--config", "smoke", "--out", str(run), "--rollout-workers", "3"]) == 2
    assert "--rollout-workers must lie in 1..num_envs = 2" in capsys.readouterr().err
    assert main(["train", "--config", "smoke", "--out", str(run), "--ray", "auto"]) == 2
    assert "argument --ray: give --rollout-workers N too" in capsys.readouterr().err
    assert main(["train", "--config", "smoke", "--out", str(run), "--rollout-workers", "0"]) == 2
    assert not run.exists()


KILL_A_WORKER = """
import sys
import numpy as np
import ray
import torch
from corridor_safe.train.config import load_config
from corridor_safe.train.models import make_model
from corridor_safe.train.rollout_workers import RolloutPool

config = load_config("smoke")
model = make_model(config.model, config)
with RolloutPool(config, 2, address=sys.argv[1]) as pool:
    state = torch.get_rng_state()
    before = pool.collect(model, 0.5, 7)
    ray.kill(pool.actors[0], no_restart=False)  # its process dies; Ray rebuilds it
    torch.set_rng_state(state)
    after = pool.collect(model, 0.5, 7)
assert np.array_equal(after.actions, before.actions) and np.array_equal(after.advantages, before.advantages)
assert [o.status.tolist() for o in after.outcomes] == [o.status.tolist() for o in before.outcomes]
print("same rollout after the restart")
"""


def test_a_killed_rollout_worker_is_rebuilt_and_its_share_is_the_same(cluster, tmp_path):
    run = subprocess.run(
        [sys.executable, "-c", KILL_A_WORKER, cluster], capture_output=True, text=True, cwd=tmp_path
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "same rollout after the restart"


def test_an_iteration_that_fails_leaves_the_last_finished_iteration_to_resume(tmp_path, monkeypatch):
    config = dataclasses.replace(load_config("smoke"), total_iterations=3, checkpoint_every=10, bc_steps=0)
    real = corridor_safe.train.trainer.collect_rollout
    calls = []

    def fail_in_the_third_iteration(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("lost the rollout")
        return real(*args, **kwargs)

    monkeypatch.setattr(corridor_safe.train.trainer, "collect_rollout", fail_in_the_third_iteration)
    with pytest.raises(RuntimeError, match="lost the rollout"):
        run_training(config, tmp_path)
    assert load_checkpoint(tmp_path / CHECKPOINT)["iteration"] == 2
    monkeypatch.setattr(corridor_safe.train.trainer, "collect_rollout", real)
    assert run_training(config, tmp_path, resume=True)["iteration"] == 3
