"""Training runs side by side, from their ``training_report.json`` (``corridor-safe report``): agent-steps
and wall-clock minutes to each curriculum level, the level reached, the last window's arrival rate and the
throughput.  The figures quoted for the lever ablations in the training issue's closing note.

    python lab/scripts/compare_runs.py lab/runs/ablations/baseline lab/runs/ablations/no-bc ...
"""

import json
import sys
from pathlib import Path

LEVELS = ("0.2", "0.4", "0.6", "0.8", "1.0")


def row(run: Path) -> str:
    report = json.loads((run / "training_report.json").read_text())
    reached = report["first_iteration_at_zeta"]
    cells = []
    for level in LEVELS:
        hit = reached.get(level)
        cells.append(
            f"{hit['agent_steps'] / 1e6:.2f} M / {hit['seconds'] / 60:.0f} min" if hit else "not reached"
        )
    rate = report["agent_steps"] / report["seconds"]
    return (
        f"| {run.name} | " + " | ".join(cells) + f" | {report['final_zeta']:.1f} | "
        f"{report['final_window_arrival_rate']:.3f} | {report['agent_steps'] / 1e6:.2f} M / "
        f"{report['seconds'] / 60:.0f} min | {rate:.0f} |"
    )


def main(runs: list[str]) -> None:
    print(
        "| run | "
        + " | ".join(f"to zeta {level}" for level in LEVELS)
        + " | zeta reached | last-window arrival | total | agent-steps/s |"
    )
    print("|" + "---|" * (len(LEVELS) + 5))
    for run in runs:
        print(row(Path(run)))


if __name__ == "__main__":
    main(sys.argv[1:])
