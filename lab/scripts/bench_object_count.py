"""Time per ``SafePolicy.act()`` call by sensed-object count (all objects inside the sensing radius).

Each case takes recorded simulator views (``corridor_safe.runtime.bench.record_views``, 6 sensed objects)
and adds objects uniformly inside the sensing ball around the UAV (global frame, m), at rest or moving at up
to 2 m/s, a third of them cooperative UAVs: at these densities the UAV is never in its safe set, so the shield
takes its longest path (closed form, solver, relaxed rows, braking).  One thread, garbage collector off
while timing.  Prints one line per (policy, count): p50 / p99 / max in ms, the statuses seen, and any
exception other than the documented ones (``ObservationError``, ``ActorError``, ``ShieldError``,
``PolicyFileError``) with its count.

    python lab/scripts/bench_object_count.py --counts 20 1000 10000 100000 --calls 200
    python lab/scripts/bench_object_count.py ... --json lab/results/bench/object_count_<tree>.json
        # the rows as JSON too (with the tree's commit and the machine_speed probes), for the results page
    python lab/scripts/bench_object_count.py --unbounded ...   # the shipped model given every sensed
        # object (the shield's working sets stay: time the code before them from a checkout of it)
"""

from __future__ import annotations

import argparse
import gc
import subprocess
import time
from collections import Counter
from pathlib import Path

import numpy as np

from corridor_safe.core.errors import ActorError, ObservationError, PolicyFileError, ShieldError
from corridor_safe.core.io import write_json_atomic
from corridor_safe.core.scenario import DEFAULT_SCENARIO
from corridor_safe.runtime.bench import cpu_name, machine_speed, record_views
from corridor_safe.runtime.flight import FlightObservation
from corridor_safe.runtime.policy import SafePolicy
from corridor_safe.runtime.policy import __file__ as policy_module

DOCUMENTED = (ObservationError, ActorError, ShieldError, PolicyFileError)


def crowded_views(count: int, views: list[dict], seed: int) -> list[FlightObservation]:
    """One observation per recorded view with ``count`` objects inside the sensing radius."""
    rng = np.random.default_rng(seed)
    radius = DEFAULT_SCENARIO.sensing_radius * (1.0 - 1e-6)
    out = []
    for v in views:
        direction = rng.normal(size=(count, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        offsets = direction * radius * rng.random((count, 1)) ** (1.0 / 3.0)
        speed = rng.random((count, 1)) * 2.0 * (rng.random((count, 1)) < 0.5)
        velocity = rng.normal(size=(count, 3))
        velocity *= speed / np.maximum(np.linalg.norm(velocity, axis=1, keepdims=True), 1e-12)
        out.append(
            FlightObservation(
                v["pos"],
                v["vel"],
                v["route"],
                v["corridor"],
                v["pos"] + offsets,
                velocity,
                rng.random(count) < 1 / 3,
            )
        )
    return out


def time_calls(policy: SafePolicy, observations: list[FlightObservation], calls: int) -> tuple[list, Counter]:
    times, outcomes = [], Counter()
    for o in observations[:2]:  # warm-up
        try:
            policy.act(o)
        except Exception:
            pass
    gc.disable()
    try:
        for i in range(calls):
            o = observations[i % len(observations)]
            t0 = time.perf_counter()
            try:
                outcomes[policy.act(o).status] += 1
            except DOCUMENTED as exc:
                outcomes[f"documented {type(exc).__name__}"] += 1
            except Exception as exc:  # what the targets forbid: reported, not hidden
                outcomes[f"UNDOCUMENTED {type(exc).__name__}: {str(exc)[:60]}"] += 1
            times.append((time.perf_counter() - t0) * 1e3)
    finally:
        gc.enable()
    return times, outcomes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", type=int, nargs="+", default=[20, 1000, 10_000, 100_000])
    parser.add_argument("--calls", type=int, default=200, help="timed calls per case")
    parser.add_argument("--views", type=int, default=20, help="distinct views per case")
    parser.add_argument(
        "--policies", nargs="+", default=["int8", "scripted"], choices=["int8", "fp32", "scripted"]
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--unbounded", action="store_true", help="the model given every sensed object")
    parser.add_argument("--json", type=Path, help="also write the rows here")
    args = parser.parse_args()
    base = record_views(6, args.views, args.seed)
    policies = {
        name: SafePolicy.scripted() if name == "scripted" else SafePolicy.default(precision=name)
        for name in args.policies
    }
    for policy in policies.values():
        if args.unbounded:
            policy.object_limit = policy.actor.object_limit = None
    bounds = f"object limit {getattr(policies[args.policies[0]], 'object_limit', None)}"
    print(f"cpu: {cpu_name()}; one thread; {args.calls} calls over {args.views} views per case; {bounds}")
    rows = []
    for count in args.counts:
        observations = crowded_views(count, base, args.seed + count)
        for name, policy in policies.items():
            times, outcomes = time_calls(policy, observations, args.calls)
            p50, p99 = np.percentile(times, [50, 99])
            seen = ", ".join(f"{k} {n}" for k, n in outcomes.most_common())
            print(
                f"{name:8s} {count:7d} objects: p50 {p50:8.3f} ms  p99 {p99:8.3f} ms  "
                f"max {max(times):8.3f} ms  [{seen}]"
            )
            rows.append(
                {"policy": name, "objects": count, "p50_ms": p50, "p99_ms": p99, "max_ms": max(times)}
                | {"outcomes": dict(outcomes)}
            )
    if args.json:
        tree = Path(policy_module).parent  # the tree whose corridor_safe was timed
        git = ["git", "rev-parse", "--short", "HEAD"]
        commit = subprocess.run(git, capture_output=True, text=True, cwd=tree)
        record = {"cpu": cpu_name(), "threads": 1, "calls": args.calls, "views": args.views}
        record |= {"seed": args.seed, "commit": commit.stdout.strip(), "object_limit": bounds}
        record |= {"machine_speed": machine_speed(), "rows": rows}
        write_json_atomic(args.json, record)


if __name__ == "__main__":
    main()
