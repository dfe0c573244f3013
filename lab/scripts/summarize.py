"""Print the evaluation tables of lab/results/tables/*.json as Markdown (the figures quoted in closing notes).

python lab/scripts/summarize.py [PREFIX ...]      e.g. default-int8 scripted_shield
"""

import json
import sys
from pathlib import Path

COLUMNS = (
    "arrival_rate",
    "collisions_uav",
    "collisions_ncfo_static",
    "collisions_ncfo_mobile_avoidable",
    "collisions_ncfo_mobile_unavoidable",
    "collisions_ncfo_mobile_fast",
    "breaches",
    "timeouts",
    "mean_travel_time",
    "mean_speed",
    "shield_intervention_rate",
    "shield_backup_rate",
    "shield_relaxed",
    "deadlocks",
)
SHORT = (
    "arrival",
    "UAV-UAV",
    "static",
    "mobile avoid.",
    "mobile unavoid.",
    "breaches",
    "timeouts",
    "travel s",
    "speed",
    "interv. rate",
    "backup rate",
    "relaxed",
    "deadlocks",
)


def main(prefixes: list[str]) -> None:
    files = sorted(Path(__file__).resolve().parents[1].joinpath("results", "tables").glob("*.json"))
    print("| setting | path | UAVs | " + " | ".join(SHORT) + " |")
    print("|" + "---|" * (3 + len(SHORT)))
    for f in files:
        if (prefixes and not any(f.stem.startswith(p) for p in prefixes)) or f.stat().st_size == 0:
            continue  # (an empty file is a setting being evaluated right now)
        r = json.loads(f.read_text())["results"][0]
        name = f.stem.rsplit("_", 2)[0]
        cells = [f"{r[c]:.3f}" if isinstance(r[c], float) else str(r[c]) for c in COLUMNS]
        print(f"| {name} | {r['path']} | {r['uavs']} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(sys.argv[1:])
