"""Shield latency of this checkout against an earlier commit, measured together in one process.

    python lab/scripts/ab_shield.py REV [--samples 2000] [--json F]

The shield package of REV is read from git into a temporary directory and imported beside the current
one; both filter the same recorded views (``corridor_safe.runtime.bench.record_views``), interleaved call
by call, so machine-speed drift (this 2-core host varies by 2x within minutes) hits both alike.
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from corridor_safe.runtime.bench import cpu_name, machine_speed, record_views
from corridor_safe.shields import CBFShield

REPO = Path(__file__).resolve().parents[2]


def shield_at(rev: str, into: Path):
    """CBFShield class of the ``shields`` package at git revision ``rev``."""
    package = into / "shields_at_rev"
    package.mkdir()
    names = subprocess.run(
        ["git", "ls-tree", "--name-only", f"{rev}:shields"],
        cwd=REPO,
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    for name in names:
        if name.endswith(".py"):
            source = subprocess.run(
                ["git", "show", f"{rev}:shields/{name}"], cwd=REPO, check=True, capture_output=True, text=True
            ).stdout
            (package / name).write_text(source)
    sys.path.insert(0, str(into))
    from shields_at_rev import CBFShield as Earlier

    return Earlier


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("rev")
    p.add_argument("--samples", type=int, default=2000)
    p.add_argument("--json")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        shields = {args.rev: shield_at(args.rev, Path(tmp))(), "current": CBFShield()}
        records = []
        for k in (0, 6, 20):
            views = record_views(k, args.samples)
            times = {name: [] for name in shields}
            for rep in range(2):  # the first pass warms caches and solver set-ups
                for v in views:
                    for name, shield in shields.items():
                        t0 = time.perf_counter()
                        shield._filter_one(
                            v["pos"],
                            v["vel"],
                            v["a_nom"],
                            v["route_arrays"],
                            0,
                            v["corridor"],
                            v["obj_pos"],
                            v["obj_vel"],
                            v["coop"],
                            v["mobile"],
                        )
                        if rep:
                            times[name].append((time.perf_counter() - t0) * 1e6)
            for name, t in times.items():
                p50, p99 = np.percentile(t, [50, 99])
                records.append(
                    {
                        "shield": name,
                        "objects": k,
                        "samples": len(t),
                        "p50_us": round(p50),
                        "p99_us": round(p99),
                    }
                )
                print(f"{name:>12}  {k:2d} objects  p50 {p50:7.0f} us  p99 {p99:7.0f} us")
    if args.json:
        Path(args.json).write_text(
            json.dumps({"cpu": cpu_name(), "machine_speed": machine_speed(), "results": records}, indent=2)
            + "\n"
        )


if __name__ == "__main__":
    main()
