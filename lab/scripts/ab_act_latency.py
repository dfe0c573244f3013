"""A/B latency of ``SafePolicy.default().act()`` (shipped int8, one thread) between two source trees.

Two worker processes, one per tree (``--base DIR``: a checkout to compare against, e.g.
``git archive HEAD | tar -x -C /tmp/actbase`` with the compiled ``shields/_core*.so`` copied in and
``corridor_safe/{shields,export,train,configs}`` linked to the top-level folders, as the installed package
maps them; ``--new DIR``: this tree by default; ``--also LABEL=DIR``: further trees, e.g. one change
each), each imported with ``PYTHONPATH=DIR`` (each worker prints where ``corridor_safe``,
``corridor_safe.shields`` and its C extension came from).  Each records the same views
(``corridor_safe.runtime.bench.record_views(objects, views)``, seeded) and times ``act()`` over them with
the garbage collector off; the rounds go round the workers in a rotating order (only one runs at a time),
and the report gives the median over rounds of each round's p50 / p99 (microseconds), per tree.  Before
timing, every worker hashes every output field of ``act()`` (accel, nominal, committed bytes, status, slack,
state_safe, counts) over the views and over crowded views (``--crowded`` objects added inside the sensing
ball, as ``lab/scripts/bench_object_count.py`` builds them), and the report says whether the trees agree.

    python lab/scripts/ab_act_latency.py --base /tmp/actbase --rounds 5 --calls 3000 \\
        --json lab/results/ab_act_latency.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

WORKER = r"""
import gc, hashlib, json, sys, time
import numpy as np
import corridor_safe, corridor_safe.shields, corridor_safe.shields._core as core
from corridor_safe.runtime.bench import record_views, view_observation
from corridor_safe.runtime.policy import SafePolicy
objects, views, crowded, seed = (int(a) for a in sys.argv[1:5])
sys.path.insert(0, sys.argv[5])
from bench_object_count import crowded_views

policy = SafePolicy.default()
observations = [view_observation(v) for v in record_views(objects, views, seed)]
h = hashlib.sha256()
checked = list(observations)
if crowded:
    checked += crowded_views(crowded, record_views(6, 20, seed), seed + crowded)
for o in checked:
    a = policy.act(o)
    for arr in (a.accel, a.nominal, a.committed):
        h.update(np.asarray(arr, dtype=float).tobytes())
    fields = (a.status, a.slack, a.state_safe, a.intervened, a.objects_sensed, a.objects_to_model)
    h.update(repr(fields).encode())
print(json.dumps({"corridor_safe": corridor_safe.__file__, "shields": corridor_safe.shields.__file__,
                  "core": core.__file__, "outputs_sha256": h.hexdigest()}), flush=True)
for _ in range(50):
    policy.act(observations[0])
for line in sys.stdin:
    calls = int(line)
    times = []
    gc.disable()
    for i in range(calls):
        o = observations[i % len(observations)]
        t0 = time.perf_counter()
        policy.act(o)
        times.append((time.perf_counter() - t0) * 1e6)
    gc.enable()
    p50, p99 = np.percentile(times, [50, 99])
    print(json.dumps({"p50_us": p50, "p99_us": p99, "max_us": max(times)}), flush=True)
"""


def start(tree: Path, args) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1")
    scripts = str(Path(__file__).resolve().parent)
    cmd = [sys.executable, "-c", WORKER, str(args.objects), str(args.views), str(args.crowded), "0", scripts]
    return subprocess.Popen(cmd, env=env, cwd="/", stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def median(values: list[float]) -> float:
    v = sorted(values)
    n = len(v)
    return v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", type=Path, required=True, help="the tree to compare against")
    parser.add_argument("--new", type=Path, default=Path(__file__).resolve().parents[2], help="this tree")
    parser.add_argument("--objects", type=int, default=20, help="sensed objects per view")
    parser.add_argument("--views", type=int, default=300, help="distinct recorded views")
    parser.add_argument("--calls", type=int, default=3000, help="timed calls per round and tree")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--crowded", type=int, default=1000, help="objects of the crowded identity views")
    parser.add_argument(
        "--also", action="append", default=[], metavar="LABEL=DIR", help="a further tree to time (repeatable)"
    )
    parser.add_argument("--json", type=Path, help="write the report here")
    args = parser.parse_args()
    for name in ("objects", "views", "calls", "rounds"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1")
    trees = {"base": args.base.resolve(), "new": args.new.resolve()}
    for item in args.also:
        label, sep, tree = item.partition("=")
        if not sep or not label or label in trees or not Path(tree).is_dir():
            parser.error(f"--also must be LABEL=DIR with a new label and an existing folder, got {item!r}")
        trees[label] = Path(tree).resolve()
    workers = {label: start(tree, args) for label, tree in trees.items()}
    report: dict = {"objects": args.objects, "views": args.views, "calls": args.calls, "rounds": []}
    for label, w in workers.items():
        line = w.stdout.readline()
        if not line:
            sys.exit(f"error: the {label} worker ({trees[label]}) failed to start")
        report[label] = {"tree": str(trees[label]), **json.loads(line)}
        print(f"{label}: {report[label]}")
    for r in range(args.rounds):
        row = {}
        labels = list(workers)
        for label in labels[r % len(labels) :] + labels[: r % len(labels)]:  # (a rotating order)
            w = workers[label]
            w.stdin.write(f"{args.calls}\n")
            w.stdin.flush()
            row[label] = json.loads(w.stdout.readline())
        report["rounds"].append(row)
        cells = [f"{k} p50 {v['p50_us']:.1f} p99 {v['p99_us']:.1f}" for k, v in row.items()]
        print(f"round {r}: " + "  ".join(cells))
    for w in workers.values():
        w.stdin.close()
        w.wait()
    for label in trees:
        report[label]["median_p50_us"] = median([row[label]["p50_us"] for row in report["rounds"]])
        report[label]["median_p99_us"] = median([row[label]["p99_us"] for row in report["rounds"]])
    report["outputs_identical"] = all(
        report[label]["outputs_sha256"] == report["base"]["outputs_sha256"] for label in trees
    )
    for label in trees:
        p50, p99 = report[label]["median_p50_us"], report[label]["median_p99_us"]
        print(f"{label}: median p50 {p50:.1f} us  p99 {p99:.1f} us")
    print(f"outputs identical: {report['outputs_identical']}")
    if args.json:
        from corridor_safe.core.io import write_json_atomic

        write_json_atomic(args.json, report)


if __name__ == "__main__":
    main()
