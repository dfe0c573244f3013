"""Shield latency of this checkout against an earlier commit, measured together in one process.

    python lab/scripts/ab_shield.py REV [--samples N] [--json F]

REV is checked out in a temporary git worktree, its C extension built there (``python setup.py build_ext
--inplace``) and its ``shields`` package loaded beside the current one under the name ``shields_at_rev``
(its Python files import ``corridor_safe.core`` absolutely, i.e. the current core, and their own
``_core``).  Three shields filter the same recorded views (``corridor_safe.runtime.bench.record_views``
with 0, 6 and 20 sensed objects): REV's ``CBFShield()``, the current ``CBFShield()`` and the current
``CBFShield(ShieldConfig(safe_set="linear_braking"))``.  Each is timed on the public call
``CBFShield.filter`` (as ``corridor-safe bench shield`` times it), one thread, one warm-up pass then one
timed pass, interleaved call by call (the order of the three rotates from view to view), so machine-speed
drift (this 2-core host varies by 2x within minutes) hits all alike.  Reports p50/p99 (microseconds) and
the share of each status per shield and object count; ``--json`` writes them with the CPU name and the
machine-speed probes taken before and after.
"""

from __future__ import annotations

import argparse
import importlib.machinery
import importlib.util
import itertools
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from corridor_safe.core.io import write_json_atomic
from corridor_safe.runtime.bench import cpu_name, filter_view, machine_speed, record_views
from corridor_safe.shields import CBFShield, ShieldConfig

REPO = Path(__file__).resolve().parents[2]
PACKAGE = "shields_at_rev"
OBJECTS = (0, 6, 20)


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=REPO, check=True, capture_output=True, text=True).stdout.strip()


def build_rev(rev: str, tmp: Path) -> Path:
    """Directory of the package ``shields_at_rev``: REV's shields/*.py and its freshly built ``_core``."""
    tree = tmp / "worktree"
    git("worktree", "add", "--detach", str(tree), rev)
    try:
        build = subprocess.run(
            [sys.executable, "setup.py", "build_ext", "--inplace"], cwd=tree, capture_output=True, text=True
        )
        if build.returncode:
            raise SystemExit(f"building {rev}'s C extension failed:\n{build.stdout}\n{build.stderr}")
        suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
        package = tmp / PACKAGE
        package.mkdir()
        for source in (tree / "shields").glob("*.py"):
            shutil.copy2(source, package / source.name)
        shutil.copy2(tree / "shields" / f"_core{suffix}", package / f"_core{suffix}")
    finally:
        git("worktree", "remove", "--force", str(tree))
    return package


def load_rev(package: Path):
    """The module ``shields_at_rev`` (REV's shields); its ``_core`` is the extension built from REV."""
    core_path = next(package.glob("_core.*"))
    loader = importlib.machinery.ExtensionFileLoader(f"{PACKAGE}._core", str(core_path))
    core = importlib.util.module_from_spec(importlib.util.spec_from_loader(loader.name, loader))
    loader.exec_module(core)
    spec = importlib.util.spec_from_file_location(
        PACKAGE, package / "__init__.py", submodule_search_locations=[str(package)]
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[PACKAGE] = module
    sys.modules[core.__name__] = core
    module._core = core
    spec.loader.exec_module(module)
    if module.cbf._core is not core:
        raise SystemExit(f"{PACKAGE}.cbf did not bind the extension built from REV")
    return module


def measure(shields: dict, views: list[dict]) -> dict:
    """Per shield: the timed pass's per-call times (us) and status counts, after one warm-up pass."""
    names = list(shields)
    times = {name: [] for name in names}
    statuses = {name: {} for name in names}
    for timed in (False, True):
        for i, v in enumerate(views):
            for name in names[i % 3 :] + names[: i % 3]:
                shield = shields[name]
                t0 = time.perf_counter()
                r = filter_view(shield, v)  # the public per-UAV call, as bench shield times it
                dt = (time.perf_counter() - t0) * 1e6
                if timed:
                    times[name].append(dt)
                    statuses[name][r.status] = statuses[name].get(r.status, 0) + 1
    return {name: (np.array(times[name]), statuses[name]) for name in names}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("rev")
    p.add_argument("--samples", type=int, default=2000)
    p.add_argument("--json")
    args = p.parse_args()
    if args.samples < 1:
        p.error("--samples must be >= 1")
    rev = git("rev-parse", "--short", args.rev)
    with tempfile.TemporaryDirectory() as tmp:
        earlier = load_rev(build_rev(args.rev, Path(tmp)))
        shields = {
            rev: earlier.CBFShield(),
            "current": CBFShield(),
            "current linear_braking": CBFShield(ShieldConfig(safe_set="linear_braking")),
        }
        speed_before = machine_speed()
        records = []
        # views from traffic flown under each safe set: each shield's own states, and the other's
        traffics = {
            "braking_path": CBFShield(),
            "linear_braking": CBFShield(ShieldConfig(safe_set="linear_braking")),
        }
        for (traffic, flying), k in itertools.product(traffics.items(), OBJECTS):
            views = record_views(k, args.samples, shield=flying)
            for name, (t, counts) in measure(shields, views).items():
                p50, p99 = np.percentile(t, [50, 99])
                share = {s: round(n / len(t), 4) for s, n in sorted(counts.items())}
                records.append(
                    {
                        "shield": name,
                        "traffic": traffic,
                        "objects": k,
                        "samples": len(t),
                        "p50_us": round(float(p50)),
                        "p99_us": round(float(p99)),
                        "max_us": round(float(t.max())),
                        "statuses": share,
                    }
                )
                shares = ", ".join(f"{s} {x:.1%}" for s, x in share.items())
                print(
                    f"{traffic:>14} traffic {name:>24}  {k:2d} objects  p50 {p50:7.0f} us  "
                    f"p99 {p99:7.0f} us  ({shares})"
                )
        speed_after = machine_speed()
    dirty = git("status", "--porcelain", "--", "shields", "corridor_safe")
    out = {
        "rev": git("rev-parse", args.rev),
        "current": git("rev-parse", "HEAD") + (" + uncommitted changes" if dirty else ""),
        "cpu": cpu_name(),
        "python": platform.python_version(),
        "threads": 1,
        "machine_speed": speed_before,
        "machine_speed_after": speed_after,
        "timing": "CBFShield.filter per call, one warm-up pass then one timed pass, the three shields "
        "interleaved call by call (order rotating per view), gc enabled as in corridor-safe bench shield",
        "results": records,
    }
    if args.json:
        write_json_atomic(args.json, out)


if __name__ == "__main__":
    main()
