"""The shield's safe sets side by side on the same seeded episodes: no shield, the linear-braking rows and
the braking path, per controller, route type and UAV count.  One JSON record per (setting, variant) in
lab/results/safe_sets/, written atomically; a finished record is skipped and an interrupted setting resumes
from its finished batches, so rerunning the command continues where it stopped.

    python lab/scripts/compare_safe_sets.py [EPISODES]     # default 300, seed 0
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from corridor_safe.cli import make_controller_factory
from corridor_safe.core.io import write_json_atomic
from corridor_safe.runtime.evaluation import BatchStore, evaluate_setting
from corridor_safe.shields import CBFShield, ShieldConfig

OUT = Path(__file__).resolve().parents[1] / "results" / "safe_sets"
VARIANTS = {"no-shield": None, "linear_braking": "linear_braking", "braking_path": "braking_path"}
SETTINGS = [  # (controller, path, uavs, variants), in the order they are flown
    ("default", "cttcttc", 12, ("no-shield", "braking_path", "linear_braking")),
    ("default", "cttcttcttc", 12, ("no-shield", "braking_path", "linear_braking")),
    ("default", "cttcttc", 36, ("no-shield", "braking_path")),
    ("default", "cttcttcttc", 36, ("no-shield", "braking_path")),
    ("scripted", "cttcttc", 12, ("braking_path",)),
    ("random", "cttcttc", 12, ("braking_path",)),
    ("full-thrust", "cttcttc", 12, ("braking_path",)),
    ("default", "cttcttc", 36, ("linear_braking",)),
    ("default", "cttcttcttc", 36, ("linear_braking",)),
]


def main(episodes: int = 300, seed: int = 0) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for controller, path, uavs, variants in SETTINGS:
        for variant in variants:
            out = OUT / f"{controller}_{path}_{uavs}_{variant}.json"
            if out.exists():
                continue
            safe_set = VARIANTS[variant]
            shield = None if safe_set is None else CBFShield(ShieldConfig(safe_set=safe_set))
            setting = dict(controller=controller, path=path, uavs=uavs, variant=variant, seed=seed)
            store = BatchStore(OUT / "batches", dict(setting, episodes=episodes))
            t0 = time.perf_counter()
            record = evaluate_setting(
                make_controller_factory(controller, seed),
                path,
                uavs,
                episodes,
                seed,
                shield=shield,
                store=store,
            )
            record.update(setting, wall_s=round(time.perf_counter() - t0, 1))
            write_json_atomic(out, record)
            store.clear()
            print(
                out.name, {k: record[k] for k in ("arrival_rate", "mean_travel_time", "breaches")}, flush=True
            )


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 300)
