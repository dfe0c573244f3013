"""Training throughput with rollouts on Ray actors beside the single-process trainer, in one run of this
script.

    python lab/scripts/bench_ray_train.py [--config default] [--iterations 3] [--workers 1,2]
        [--json lab/results/bench/ray_train.json]

Each run trains ``--iterations`` fresh iterations of the config (no behaviour cloning, no warm start, no
TensorBoard) in a temporary directory: first in this process, then with each number of rollout workers on a
local Ray (:class:`corridor_safe.train.rollout_workers.RolloutPool`), then in this process again (the
machine's drift).  Agent-steps/s is the trainer's own (transitions / iteration seconds, start-up excluded);
the pool's start-up (``ray.init`` plus building the actors) is given apart, and so is the rollout's share of
an iteration.  With one worker the progress records must equal the single-process run's.
"""

import argparse
import dataclasses
import json
import os
import tempfile
from pathlib import Path

from corridor_safe.core.io import write_json_atomic
from corridor_safe.runtime.bench import cpu_name, machine_speed
from corridor_safe.train.config import load_config
from corridor_safe.train.rollout_workers import RolloutPool
from corridor_safe.train.trainer import run_training

UNMEASURED = ("seconds", "agent_steps_per_s", "rollout_seconds")


def train(config, workers: int | None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        startup_s = None
        if workers is None:
            run_training(config, tmp)
        else:
            with RolloutPool(config, workers) as pool:
                startup_s = pool.startup_s
                run_training(config, tmp, rollouts=pool)
        records = [json.loads(line) for line in (Path(tmp) / "progress.jsonl").read_text().splitlines()]
    steps = records[-1]["agent_steps"]
    seconds = records[-1]["seconds"]  # the run's training seconds (cumulative in each record)
    rollout = sum(r["rollout_seconds"] for r in records)
    row = {
        "run": "serial" if workers is None else "ray",
        "workers": workers or 0,
        "agent_steps": steps,
        "seconds": round(seconds, 2),
        "agent_steps_per_s": round(steps / seconds, 1),
        "rollout_share": round(rollout / seconds, 3),
        "startup_s": None if startup_s is None else round(startup_s, 2),
        "records": [{k: v for k, v in r.items() if k not in UNMEASURED} for r in records],
    }
    print(
        f"{row['run']} {row['workers']}: {row['agent_steps_per_s']} agent-steps/s, rollout "
        f"{100 * row['rollout_share']:.0f} % of an iteration"
        + ("" if startup_s is None else f", start-up {startup_s:.1f} s")
    )
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="default")
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--workers", default="1,2", type=lambda s: [int(v) for v in s.split(",")])
    parser.add_argument("--json", default="lab/results/bench/ray_train.json")
    args = parser.parse_args()
    config = dataclasses.replace(
        load_config(args.config),
        total_iterations=args.iterations,
        bc_steps=0,
        init_from="",
        tensorboard=False,
        checkpoint_every=args.iterations,
    )
    load_before = os.getloadavg()
    rows = [train(config, None)]
    rows += [train(config, w) for w in args.workers]
    rows.append(train(config, None))
    for row in rows:
        if row["workers"] == 1:
            row["records_equal_serial"] = row["records"] == rows[0]["records"]
    for row in rows:
        del row["records"]
    write_json_atomic(
        args.json,
        {
            "bench": "ray_train",
            "config": args.config,
            "iterations": args.iterations,
            "cpu": cpu_name(),
            "cores": os.cpu_count(),
            "machine_speed": machine_speed(),
            "load_before": load_before,
            "load_after": os.getloadavg(),
            "rows": rows,
        },
    )
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
