"""Evaluation throughput on Ray beside the serial run: the same episodes flown serially, then on local
Ray pools of each worker count, in one run of this script.

    python lab/scripts/bench_ray_eval.py [--workers 1,2] [--episodes 40] [--uavs 12] [--batch 5]
        [--json lab/results/bench/ray_eval.json]

Scripted controller under the CBF shield on cttcttc, 4 static + 3 mobile NCFOs.  Per pool: Ray's start-up
cost (``ray.init``, then one warm-up task per worker that imports the package, as the first batch would),
the evaluation's wall time once started, and whether its record equals the serial one (timing fields
aside).  The serial run is flown first and again last, so the two show how much the machine's speed
drifted (the load averages are recorded too).  Ray starts its workers at niceness 15
(``RAY_worker_niceness``), so on a machine busy with other work they get less CPU than the serial run;
``RAY_worker_niceness=0 python lab/scripts/bench_ray_eval.py --json ...`` compares at equal priority.
Episodes/s counts the evaluation only; ``with_startup_episodes_per_s`` adds both start-up costs.
"""

import argparse
import json
import os
import time
from pathlib import Path

import ray

from corridor_safe.core.controllers import ScriptedController
from corridor_safe.runtime.bench import cpu_name, machine_speed
from corridor_safe.runtime.distributed import RayPool
from corridor_safe.runtime.evaluation import evaluate_setting
from corridor_safe.shields import CBFShield

SCENARIO = dict(static_ncfos=4, mobile_ncfos=3)
TIMING_FIELDS = ("shield_solve_us_mean",)


def scripted_controllers():
    return ScriptedController


def warm_up() -> int:
    """Import what a batch needs; the worker's niceness."""
    import corridor_safe.runtime.distributed  # noqa: F401

    return os.nice(0)


def results(record: dict) -> dict:
    return {k: v for k, v in record.items() if k not in TIMING_FIELDS}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", default="1,2", type=lambda s: [int(v) for v in s.split(",")])
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--uavs", type=int, default=12)
    parser.add_argument("--batch", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default="lab/results/bench/ray_eval.json")
    args = parser.parse_args()
    setting = ("cttcttc", args.uavs, args.episodes, args.seed)

    def fly_serially() -> tuple[dict, dict]:
        t0 = time.perf_counter()
        record = evaluate_setting(
            ScriptedController, *setting, batch=args.batch, shield=CBFShield(), **SCENARIO
        )
        wall_s = time.perf_counter() - t0
        print(f"serial: {wall_s:.1f} s, {args.episodes / wall_s:.2f} episodes/s")
        return record, {
            "run": "serial",
            "workers": 0,
            "wall_s": wall_s,
            "episodes_per_s": args.episodes / wall_s,
        }

    load_before = os.getloadavg()
    serial, row = fly_serially()
    rows = [row]

    for workers in args.workers:
        with RayPool(workers=workers) as pool:
            t0 = time.perf_counter()
            niceness = ray.get([ray.remote(warm_up).remote() for _ in range(workers)])[0]
            warm_up_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            record = pool.evaluate_setting(
                scripted_controllers, *setting, batch=args.batch, make_shield=CBFShield, **SCENARIO
            )
            wall_s = time.perf_counter() - t0
        total_s = pool.startup_s + warm_up_s + wall_s
        rows.append(
            {
                "run": "ray",
                "workers": workers,
                "ray_init_s": pool.startup_s,
                "warm_up_s": warm_up_s,
                "worker_niceness": niceness,
                "wall_s": wall_s,
                "episodes_per_s": args.episodes / wall_s,
                "with_startup_episodes_per_s": args.episodes / total_s,
                "record_equals_serial": results(record) == results(serial),
            }
        )
        print(
            f"{workers} worker(s): ray.init {pool.startup_s:.1f} s, warm-up {warm_up_s:.1f} s, "
            f"evaluation {wall_s:.1f} s = {args.episodes / wall_s:.2f} episodes/s "
            f"({args.episodes / total_s:.2f} with start-up); record equals serial: "
            f"{rows[-1]['record_equals_serial']}"
        )

    rows.append(fly_serially()[1])  # again after the pools: how much the machine's speed drifted meanwhile
    out = {
        "bench": "ray_eval",
        "setting": dict(
            controller="scripted",
            shield=True,
            path="cttcttc",
            uavs=args.uavs,
            episodes=args.episodes,
            batch=args.batch,
            seed=args.seed,
            **SCENARIO,
        ),
        "cpu": cpu_name(),
        "cpu_count": os.cpu_count(),
        "machine_speed": machine_speed(),
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "ray": ray.__version__,
        "results": rows,
    }
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
