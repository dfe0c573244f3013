"""Package a trained run as the shipped policy: ONNX export, int8 quantization, the asset manifest, and
the training report (curves as PNG, figures as JSON), all under ``corridor_safe/assets/``.

    python -m corridor_safe.export.ship --run RUN_DIR [--checkpoint RUN_DIR/selected/checkpoint.pt]

``--run`` names the training run directory (``corridor-safe train --out``); ``--checkpoint`` ships another
checkpoint of the run (e.g. the one selected on validation seeds, ``lab/scripts/select_checkpoint.sh``) and
marks its iteration in the report; by default the run's latest checkpoint ships.  The ONNX files record the
run, its warm-start chain, config hashes and checkpoint in their ``lineage`` metadata.  Once shipped, a run
is finished: its config, progress log and selection record are kept in ``lab/runs/<run>/``, its
checkpoints are not (git keeps checkpoints of runs in progress only).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from corridor_safe.core.io import write_json_atomic
from corridor_safe.runtime.onnx_actor import file_sha256
from corridor_safe.runtime.shipped import ASSETS_DIR, MANIFEST

__all__ = ["write_manifest", "training_report", "ship"]


def write_manifest(assets: Path, models: dict[str, Path], metadata: dict) -> dict:
    """``policy.json``: for each precision the file name and SHA-256, plus the model's provenance."""
    manifest = {
        "models": {
            label: {"file": p.name, "sha256": file_sha256(p), "bytes": p.stat().st_size}
            for label, p in models.items()
        },
        "metadata": {k: v for k, v in metadata.items() if k != "config"},
    }
    write_json_atomic(assets / MANIFEST, manifest)
    return manifest


def lineage(run: Path, _chain: tuple[Path, ...] = ()) -> list[dict]:
    """``run/progress.jsonl``, preceded, if the run was warm-started (``init_from``), by the records of the
    run it started from up to that checkpoint's iteration; the warm-started run's iterations, agent-steps
    and seconds continue from there, so the curve and the totals cover all the training the weights had.
    Each record gains ``run`` (the directory it comes from)."""
    if Path(run).resolve() in _chain:
        raise ValueError(f"{run}: its warm-start chain ({' -> '.join(map(str, _chain))}) comes back to it")
    records = [
        dict(json.loads(line), run=str(run))
        for line in (run / "progress.jsonl").read_text().splitlines()
        if line.strip()
    ]
    init_from = json.loads((run / "config.json").read_text())["config"].get("init_from", "")
    if not init_from:
        return records
    from corridor_safe.train.trainer import load_checkpoint

    from .exporter import run_directory

    start = Path(init_from)
    parent = run_directory(start)
    if not (parent / "progress.jsonl").is_file():
        raise ValueError(
            f"{run} was warm-started from {init_from}, but no progress.jsonl of its run was found"
        )
    cut = int(load_checkpoint(start)["iteration"])
    before = [r for r in lineage(parent, _chain + (Path(run).resolve(),)) if r["iteration"] <= cut]
    base = before[-1] if before else {"iteration": 0, "agent_steps": 0, "seconds": 0.0}
    for r in records:
        r.update(
            iteration=r["iteration"] + base["iteration"],
            agent_steps=r["agent_steps"] + base["agent_steps"],
            seconds=r["seconds"] + base["seconds"],
        )
    return before + records


def training_report(run: Path, out_png: Path, out_json: Path, shipped_iteration: int | None = None) -> dict:
    """Arrival rate and zeta against agent-steps and wall-clock from the run's :func:`lineage`; the JSON
    holds the steps and seconds at which each zeta level was first trained on.  ``shipped_iteration``
    counts the run's own iterations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = lineage(run)
    own = [r for r in records if r["run"] == str(run)]
    offset = own[0]["iteration"] - 1 if own else 0
    phases = [
        {"run": name, "first_iteration": next(r["iteration"] for r in records if r["run"] == name)}
        for name in dict.fromkeys(r["run"] for r in records)
    ]
    first: dict[str, dict] = {}
    for r in records:
        first.setdefault(
            f"{r['zeta']:.1f}",
            {"iteration": r["iteration"], "agent_steps": r["agent_steps"], "seconds": r["seconds"]},
        )
    steps = [r["agent_steps"] / 1e6 for r in records]
    hours = [r["seconds"] / 3600 for r in records]
    fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharey="row")
    for col, (x, label) in enumerate(
        ((steps, "agent-steps (millions)"), (hours, "training wall-clock (hours, one torch thread)"))
    ):
        axes[0, col].plot(x, [r["arrival_rate"] for r in records], lw=0.6, alpha=0.5, label="iteration")
        axes[0, col].plot(x, [r["window_arrival_rate"] for r in records], lw=1.4, label="last 50 episodes")
        axes[1, col].step(x, [r["zeta"] for r in records], where="post", color="C3")
        axes[1, col].set_xlabel(label)
    for phase in phases[1:]:  # where a warm-started run took over
        at = next(r for r in records if r["iteration"] == phase["first_iteration"])
        for col, x in enumerate((at["agent_steps"] / 1e6, at["seconds"] / 3600)):
            for row in range(2):
                axes[row, col].axvline(
                    x, color="C2", ls="--", lw=1, label="warm start" if row + col == 0 else None
                )
    if shipped_iteration is not None:
        at = next((r for r in records if r["iteration"] == shipped_iteration + offset), None)
        if at is not None:
            for col, x in enumerate((at["agent_steps"] / 1e6, at["seconds"] / 3600)):
                for row in range(2):
                    axes[row, col].axvline(
                        x, color="k", ls=":", lw=1, label="shipped" if row + col == 0 else None
                    )
    axes[0, 0].set_ylabel("arrival rate (training routes)")
    axes[1, 0].set_ylabel("curriculum level zeta")
    axes[0, 0].legend(loc="lower right")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    last = records[-1]
    fig.suptitle(
        f"{' + '.join(Path(p['run']).name for p in phases)}: {last['iteration']} iterations, "
        f"{last['agent_steps'] / 1e6:.2f} M agent-steps, {last['seconds'] / 3600:.2f} h"
    )
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    summary = {
        "run": str(run),
        "iterations": last["iteration"],
        "agent_steps": last["agent_steps"],
        "seconds": last["seconds"],
        "final_zeta": last["zeta"],
        "final_window_arrival_rate": last["window_arrival_rate"],
        "first_iteration_at_zeta": first,
        "shipped_iteration": shipped_iteration,
        "phases": phases,
        "shipped_at": next(
            (
                {k: r[k] for k in ("iteration", "agent_steps", "seconds")}
                for r in records
                if r["iteration"] == (shipped_iteration or -1) + offset
            ),
            None,
        ),
        "curve": [
            {
                k: r[k]
                for k in (
                    "iteration",
                    "agent_steps",
                    "seconds",
                    "zeta",
                    "arrival_rate",
                    "window_arrival_rate",
                )
            }
            for r in records
        ],
    }
    write_json_atomic(out_json, summary)
    return summary


def ship(
    run: Path, assets: Path = ASSETS_DIR, name: str = "htransrl_t", checkpoint: Path | None = None
) -> dict:
    from .exporter import export_onnx, load_trained
    from .quantize import quantize_model

    trained = load_trained(checkpoint if checkpoint is not None else run)
    fp32, int8 = assets / f"{name}.fp32.onnx", assets / f"{name}.int8.onnx"
    metadata = export_onnx(trained, fp32)
    quantized = quantize_model(fp32, int8, "dynamic")
    manifest = write_manifest(assets, {"int8": int8, "fp32": fp32}, metadata)
    report = training_report(
        run,
        assets / "training_report.png",
        assets / "training_report.json",
        shipped_iteration=trained.iteration,
    )
    return {
        "manifest": manifest,
        "quantize": quantized,
        "training": {k: v for k, v in report.items() if k != "curve"},
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--run", type=Path, required=True, help="training run directory")
    parser.add_argument(
        "--checkpoint", type=Path, help="a checkpoint of the run to ship (default: its latest)"
    )
    parser.add_argument("--assets", type=Path, default=ASSETS_DIR)
    args = parser.parse_args(argv)
    print(json.dumps(ship(args.run, args.assets, checkpoint=args.checkpoint), indent=2))


if __name__ == "__main__":
    main()
