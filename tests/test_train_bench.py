"""``corridor-safe bench train``: throughput, the split of an iteration and the arithmetic it does."""

import json

from corridor_safe.cli import main
from corridor_safe.train.config import load_config


def test_bench_train_reports_throughput_split_and_counted_arithmetic(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "train", "--config", "smoke", "--iterations", "2", "--json", str(out)]) == 0
    assert "agent-steps/s" in capsys.readouterr().out
    r = json.loads(out.read_text())
    assert r["timed_iterations"] == 1  # the first iteration is warm-up
    assert r["agent_steps"] >= load_config("smoke").batch_transitions
    assert abs(r["agent_steps_per_s"] - r["agent_steps"] / r["seconds"]) < 1e-6 * r["agent_steps_per_s"]
    assert 0 < r["rollout_share"] < 1 and abs(r["rollout_share"] + r["update_share"] - 1) < 1e-12
    flops = r["mflop_per_agent_step"]
    # An update runs `epochs` forward and backward passes (a backward costs about two forwards) over every
    # transition the rollout ran one forward pass over.
    epochs = load_config("smoke").epochs
    assert 2 * epochs * flops["rollout"] < flops["update"] < 5 * epochs * flops["rollout"]
    achieved = r["agent_steps_per_s"] * (flops["rollout"] + flops["update"]) * 1e6
    assert abs(r["ceiling_fraction"] - achieved / (r["gemm_gflop_per_s"] * 1e9)) < 1e-9
