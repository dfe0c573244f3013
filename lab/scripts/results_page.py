"""Write the results page ``lab/RESULTS.md`` and its figures ``lab/figures/*.png`` from the lab's JSON files:
the evaluation tables and benchmarks (``lab/results/``), the authors' published numbers (``lab/paper/``) and
the finished runs' selection records and summaries (``lab/runs/``).

    python lab/scripts/results_page.py             # (re)write the page and the figures
    python lab/scripts/results_page.py --check     # exit 1 if the committed page or a figure is stale

Every file is written atomically.  Each figure carries the SHA-256 of the data it plots in its PNG text
(``data_sha256``), so ``--check`` compares the page's text and those hashes without drawing anything.
Units: arrival and intervention rates are fractions of UAV flights or steps, speeds m/s, travel times s,
latencies microseconds.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from corridor_safe.core.io import atomic_path

LAB = Path(__file__).resolve().parents[1]
PAGE = "RESULTS.md"
FIGURES = "figures"
DPI = 100
PATHS = ("cttcttc", "cttcttcttc")
SCENARIOS = tuple((path, uavs) for uavs in (12, 36) for path in PATHS)
STRESS_TESTS = ("full-thrust", "random")  # controllers that only test the shield: not in the incidents figure
CONTROLLERS = {  # table file prefix -> label, in the order the page shows them
    "default-int8": "shipped policy, int8",
    "default-fp32": "shipped policy, fp32",
    "scripted": "scripted follower",
    "full-thrust": "full thrust",
    "random": "random",
}
INCIDENTS = {  # evaluate's count -> label (each UAV leaves its episode at its first incident)
    "collisions_uav": "UAV-UAV",
    "collisions_ncfo_static": "static NCFO",
    "collisions_ncfo_mobile_avoidable": "mobile NCFO, avoidable",
    "collisions_ncfo_mobile_unavoidable": "mobile NCFO, unavoidable",
    "collisions_ncfo_mobile_fast": "mobile NCFO, faster than v_max",
    "breaches": "breach",
    "timeouts": "timeout",
}


@dataclass(frozen=True)
class Setting:
    """One evaluation table: a controller, with or without the shield, on one path with one UAV count."""

    controller: str
    shield: bool
    path: str
    uavs: int

    @property
    def label(self) -> str:
        return f"{CONTROLLERS[self.controller]}, {'shield' if self.shield else 'no shield'}"


def load_tables(lab: Path) -> dict[Setting, dict]:
    """``lab/results/tables/<controller>_<shield|no-shield>_<path>_<uavs>.json`` -> its result row."""
    tables = {}
    for f in sorted((lab / "results" / "tables").glob("*.json")):
        controller, shield, path, uavs = f.stem.rsplit("_", 3)
        (row,) = json.loads(f.read_text())["results"]
        tables[Setting(controller, shield == "shield", path, int(uavs))] = row
    order = list(CONTROLLERS)
    return dict(sorted(tables.items(), key=lambda kv: (order.index(kv[0].controller), kv[0].shield)))


def series(tables: dict[Setting, dict]) -> list[tuple[str, bool]]:
    """The (controller, shield) pairs present, in page order."""
    pairs = {(s.controller, s.shield) for s in tables}
    return [(c, shield) for c in CONTROLLERS for shield in (False, True) if (c, shield) in pairs]


def rate(x: float) -> str:
    return f"{x:.3f}"


def _count(record: dict, key: str) -> str:
    """A count of the record, or "-" where the record predates it (records before the fast-NCFO split
    count a faster-than-v_max NCFO hit as avoidable)."""
    return str(record[key]) if key in record else "-"


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    return [
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
        *("| " + " | ".join(r) + " |" for r in rows),
        "",
    ]


def read_json(path: Path):
    return json.loads(path.read_text())


def read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


# --------------------------------------------------------------------------- figures
def data_sha256(spec: dict) -> str:
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()


def arrival_spec(tables, paper) -> dict:
    floor = next(n for n in paper["numbers"] if n["id"] == "arrival_floor")
    return {
        "kind": "arrival",
        "panels": [
            {
                "path": path,
                "lines": [
                    {
                        "label": Setting(c, shield, path, 0).label,
                        "points": sorted(
                            (s.uavs, r["arrival_rate"])
                            for s, r in tables.items()
                            if (s.controller, s.shield, s.path) == (c, shield, path)
                        ),
                    }
                    for c, shield in series(tables)
                ],
                "paper": {"value": floor["value"], "ref": floor["ref"]} if path == floor["path"] else None,
            }
            for path in PATHS
        ],
    }


def incidents_spec(tables) -> dict:
    return {
        "kind": "incidents",
        "panels": [
            {
                "path": path,
                "uavs": uavs,
                "bars": [
                    {"label": s.label, "counts": [r.get(k, 0) for k in INCIDENTS]}
                    for s, r in tables.items()
                    if (s.path, s.uavs) == (path, uavs) and s.controller not in STRESS_TESTS
                ],
            }
            for path, uavs in SCENARIOS
        ],
        "types": list(INCIDENTS.values()),
    }


def speed_time_spec(tables, paper) -> dict:
    path = PATHS[-1]  # the paper's Fig. 4(b), 4(c) fly its longer path
    lines = [
        {
            "label": Setting(c, shield, path, 0).label,
            "points": sorted(
                (s.uavs, r["mean_speed"], r["mean_travel_time"])
                for s, r in tables.items()
                if (s.controller, s.shield, s.path) == (c, shield, path)
            ),
        }
        for c, shield in series(tables)
    ]
    v_max = next(n for n in paper["numbers"] if n["id"] == "v_max")
    return {"kind": "speed_time", "path": path, "lines": lines, "v_max": v_max["value"], "ref": v_max["ref"]}


def shield_spec(tables) -> dict:
    pairs = [
        c
        for c in CONTROLLERS
        if all(Setting(c, on, *sc) in tables for on in (False, True) for sc in SCENARIOS)
    ]
    return {
        "kind": "shield",
        "scenarios": [f"{path}, {uavs} UAVs" for path, uavs in SCENARIOS],
        "bars": [
            {
                "label": f"{CONTROLLERS[c]}, {'shield' if on else 'no shield'}",
                "values": [tables[Setting(c, on, *sc)]["arrival_rate"] for sc in SCENARIOS],
            }
            for c in pairs
            for on in (False, True)
        ],
    }


def draw(spec: dict, out: Path) -> None:
    """Render one figure spec to ``out`` (PNG, DPI dots per inch), its data hash in the PNG text."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kind = spec["kind"]
    if kind == "arrival":
        fig, axes = plt.subplots(1, len(spec["panels"]), figsize=(10, 4), sharey=True)
        for ax, panel in zip(axes, spec["panels"]):
            for line in panel["lines"]:
                x, y = zip(*line["points"])
                ax.plot(x, y, marker="o", label=line["label"])
            if panel["paper"]:
                ax.axhline(panel["paper"]["value"], color="k", ls="--", lw=1)
                ax.text(
                    6,
                    panel["paper"]["value"] + 0.005,
                    f"paper: HTransRL-T > 0.90 ({panel['paper']['ref']})",
                    fontsize=7,
                )
            ax.set_title(f"{panel['path']} (300 episodes a point)")
            ax.set_xlabel("UAVs per path")
            ax.set_xticks([6, 12, 24, 36])
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("arrival rate")
        axes[0].legend(fontsize=7, loc="lower left")
    elif kind == "incidents":
        fig, axes = plt.subplots(2, 2, figsize=(11, 7))
        for ax, panel in zip(axes.flat, spec["panels"]):
            labels = [b["label"] for b in panel["bars"]]
            left = [0] * len(labels)
            for i, name in enumerate(spec["types"]):
                counts = [b["counts"][i] for b in panel["bars"]]
                ax.barh(labels, counts, left=left, label=name)
                left = [a + b for a, b in zip(left, counts)]
            ax.set_title(f"{panel['path']}, {panel['uavs']} UAVs", fontsize=9)
            ax.set_xlabel("UAVs lost to an incident (of 300 episodes)")
            ax.tick_params(axis="y", labelsize=7)
            ax.invert_yaxis()
        axes[0, 0].legend(fontsize=7)
    elif kind == "speed_time":
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        for line in spec["lines"]:
            x, speed, time = zip(*line["points"])
            axes[0].plot(x, speed, marker="o", label=line["label"])
            axes[1].plot(x, time, marker="o", label=line["label"])
        axes[0].axhline(spec["v_max"], color="k", ls="--", lw=1)
        axes[0].text(6, spec["v_max"] - 0.05, f"v_max ({spec['ref']})", fontsize=7)
        axes[0].set_ylabel("mean speed of arrived UAVs (m/s)")
        axes[1].set_ylabel("mean travel time of arrived UAVs (s)")
        for ax in axes:
            ax.set_xlabel(f"UAVs per path ({spec['path']})")
            ax.set_xticks([6, 12, 24, 36])
            ax.grid(alpha=0.3)
        axes[1].legend(fontsize=7)
    elif kind == "shield":
        fig, ax = plt.subplots(figsize=(10, 4))
        width = 0.8 / len(spec["bars"])
        for i, bar in enumerate(spec["bars"]):
            x = [j + (i - (len(spec["bars"]) - 1) / 2) * width for j in range(len(spec["scenarios"]))]
            ax.bar(x, bar["values"], width, label=bar["label"])
        ax.set_xticks(range(len(spec["scenarios"])), spec["scenarios"])
        ax.set_ylim(0.5, 1.0)
        ax.set_ylabel("arrival rate")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.1))
    else:
        raise ValueError(f"unknown figure kind {kind!r}")
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=DPI, format="png", metadata={"Software": None, "data_sha256": data_sha256(spec)})
    plt.close(fig)


def recorded_sha256(png: Path) -> str | None:
    """The ``data_sha256`` text chunk of a PNG written by :func:`draw` (None if absent or unreadable)."""
    from PIL import Image

    try:
        with Image.open(png) as image:
            return image.info.get("data_sha256")
    except OSError:
        return None


# --------------------------------------------------------------------------- page
def figure(name: str, alt: str) -> list[str]:
    return [f"![{alt}]({FIGURES}/{name}.png)", ""]


def section_arrival(tables, paper) -> list[str]:
    counts = sorted({s.uavs for s in tables})
    floor = next(n for n in paper["numbers"] if n["id"] == "arrival_floor")
    lines = ["## Arrival rate against UAVs per path (paper Fig. 3(b), 3(c))", ""]
    lines += figure("arrival", "arrival rate against UAVs per path")
    for path in PATHS:
        rows = []
        if path == floor["path"]:  # the authors' number, where their text gives one
            claim = f"{floor['relation']} {floor['value']:.2f}"
            rows.append(
                [f"{floor['model']}, paper ({floor['ref']})"] + [claim if n <= 12 else "" for n in counts]
            )
        for c, shield in series(tables):
            cells = [tables.get(Setting(c, shield, path, n)) for n in counts]
            rows.append(
                [Setting(c, shield, path, 0).label] + [rate(r["arrival_rate"]) if r else "" for r in cells]
            )
        lines += [f"`{path}`:", ""] + table(["controller"] + [f"{n} UAVs" for n in counts], rows)
    return lines


def section_incidents(tables) -> list[str]:
    lines = ["## Incidents by type (paper Fig. 4(a))", ""]
    lines += [
        "UAVs lost to each incident type, of the 300 episodes of a setting (the figure leaves out the",
        "controllers that only test the shield: full thrust and random, whose losses are mostly timeouts).",
        "",
    ]
    lines += figure("incidents", "incidents by type")
    rows = [
        [s.path, str(s.uavs), s.label] + [_count(r, k) for k in INCIDENTS]
        for sc in SCENARIOS
        for s, r in tables.items()
        if (s.path, s.uavs) == sc
    ]
    return lines + table(["path", "UAVs", "controller"] + list(INCIDENTS.values()), rows)


def section_speed_time(tables) -> list[str]:
    path = PATHS[-1]
    lines = ["## Speed and travel time (paper Fig. 4(b), 4(c))", ""]
    lines += [f"Means over the UAVs that arrived, `{path}`.", ""]
    lines += figure("speed_time", "speed and travel time")
    rows = [
        [str(s.uavs), s.label, f"{r['mean_speed']:.3f}", f"{r['mean_travel_time']:.1f}"]
        for s, r in sorted(tables.items(), key=lambda kv: kv[0].uavs)
        if s.path == path
    ]
    return lines + table(["UAVs", "controller", "mean speed (m/s)", "mean travel time (s)"], rows)


def section_shield(tables) -> list[str]:
    lines = ["## The shield on and off", ""]
    lines += [
        "Arrival with and without the CBF-QP shield on the same seeded episodes; with the shield, the",
        "share of UAV steps whose command it changed, the share that fell back to braking, and the steps",
        "it had to relax (already unsafe).  Full thrust and random fly only under the shield.  These",
        "tables were flown with the linear-braking safe set (the default when they were recorded); the",
        "braking path, the default now, is compared with it in the next section.",
        "",
    ]
    lines += figure("shield", "arrival with the shield on and off")
    rows = []
    for path, uavs in SCENARIOS:
        for c in CONTROLLERS:
            off, on = tables.get(Setting(c, False, path, uavs)), tables.get(Setting(c, True, path, uavs))
            if on is None:
                continue
            lost_off = sum(off.get(k, 0) for k in INCIDENTS) if off else None
            rows.append(
                [
                    path,
                    str(uavs),
                    CONTROLLERS[c],
                    rate(off["arrival_rate"]) if off else "",
                    rate(on["arrival_rate"]),
                    "" if lost_off is None else str(lost_off),
                    str(sum(on.get(k, 0) for k in INCIDENTS)),
                    rate(on["shield_intervention_rate"]),
                    f"{on['shield_backup_rate']:.4f}",
                    str(on["shield_relaxed"]),
                ]
            )
    header = ["path", "UAVs", "controller", "arrival off", "arrival on", "lost off", "lost on"]
    return lines + table(header + ["intervention rate", "backup rate", "relaxed"], rows)


def section_safe_sets(lab: Path) -> list[str]:
    """The shield's safe sets side by side (``lab/scripts/compare_safe_sets.py``): the same seeded episodes
    with no shield, the linear-braking rows and the braking path."""
    records = [read_json(f) for f in sorted((lab / "results" / "safe_sets").glob("*.json"))]
    if not records:
        return []
    lines = ["## Safe sets side by side", ""]
    lines += [
        "The same seeded episodes (seed 0, 4 static and 3 mobile NCFOs, incidents inside each step)",
        'flown with no shield, with the linear-braking rows (`ShieldConfig(safe_set="linear_braking")`,',
        "the default before) and with the braking path (the default; its argument in",
        "`shields/core/SAFE_SET.md`).  Travel ratio: mean travel time over the unshielded run's on the",
        "same episodes.  Breaches by the centre (the paper's rule) and by the body (radius 0.2 m).",
        "Mobile-NCFO hits a/u/f: avoidable (sensed for 3 steps or more, no faster than v_max),",
        "unavoidable (sensed later), fast (faster than v_max).",
        "",
    ]
    order = {"no-shield": 0, "linear_braking": 1, "braking_path": 2}
    groups: dict[tuple, dict] = {}
    for r in records:
        groups.setdefault((r["controller"], r["path"], r["uavs"]), {})[r["variant"]] = r
    rows = []
    for (controller, path, uavs), by_variant in sorted(groups.items()):
        free = by_variant.get("no-shield")
        for variant, r in sorted(by_variant.items(), key=lambda kv: order[kv[0]]):
            travel = r["mean_travel_time"]
            ratio = (
                f"{travel / free['mean_travel_time']:.3f}"
                if free and travel is not None and free["mean_travel_time"]
                else ""
            )
            shielded = variant != "no-shield"
            rows.append(
                [
                    controller,
                    path,
                    str(uavs),
                    variant,
                    str(r["episodes"]),
                    rate(r["arrival_rate"]),
                    "" if travel is None else f"{travel:.1f}",
                    ratio,
                    rate(r["shield_intervention_rate"]) if shielded else "",
                    f"{r['breaches']}/{r['breaches_body']}",
                    str(r["collisions_uav"]),
                    str(r["collisions_ncfo_static"]),
                    "/".join(
                        str(r[k])
                        for k in (
                            "collisions_ncfo_mobile_avoidable",
                            "collisions_ncfo_mobile_unavoidable",
                            "collisions_ncfo_mobile_fast",
                        )
                    ),
                    str(r["timeouts"]),
                    str(r["deadlocks"]) if shielded else "",
                ]
            )
    header = ["controller", "path", "UAVs", "shield", "episodes", "arrival", "travel (s)", "travel ratio"]
    header += ["intervened", "breaches centre/body", "UAV-UAV", "static", "mobile a/u/f", "timeouts"]
    return lines + table(header + ["deadlocks"], rows)


def section_selection(lab: Path) -> list[str]:
    lines = ["## Choosing the shipped checkpoint", ""]
    lines += [
        "Each run's kept snapshots flown on validation episodes (`lab/scripts/select_checkpoint.sh`: seed",
        "777, 12 UAVs, no shield); the best mean over both paths is selected.  Records:",
        "`lab/runs/<run>/selected/`.",
        "",
    ]
    for record in sorted(lab.glob("runs/*/selected/validation.jsonl")):
        rows = read_jsonl(record)
        best = max(rows, key=lambda r: (sum(r["arrival"].values()) / len(r["arrival"]), r["iteration"]))
        paths = list(rows[0]["arrival"])
        body = [
            [str(r["iteration"]) + (" (selected)" if r is best else "")]
            + [rate(r["arrival"][p]) for p in paths]
            + [rate(sum(r["arrival"].values()) / len(paths))]
            for r in rows
        ]
        episodes = rows[0]["episodes_per_path"]
        lines += [f"`{record.parent.parent.name}` ({episodes} episodes a path):", ""]
        lines += table(["iteration"] + paths + ["mean"], body)
    candidates = sorted((lab / "results").glob("candidate_*.json"))
    if candidates:
        lines += ["Test flights of candidates (seed 0, 300 episodes, fp32, no shield, 12 UAVs):", ""]
        rows = []
        for f in candidates:
            arrival = {r["path"]: r["arrival_rate"] for r in read_json(f)["results"]}
            rows.append([f"`{f.stem}`"] + [rate(arrival[p]) if p in arrival else "" for p in PATHS])
        lines += table(["file"] + list(PATHS), rows)
    return lines


def section_ablations(lab: Path) -> list[str]:
    reports = sorted(lab.glob("runs/ablations/*/training_report.json"))
    if not reports:
        return []
    levels = ("0.2", "0.4", "0.6", "0.8", "1.0")
    lines = ["## Lever ablations", ""]
    lines += [
        "One lever of the 2026-12-14 recipe off per run, under one wall-clock budget",
        "(`lab/scripts/run_ablations.sh`): agent-steps and minutes to the first iteration at each curriculum",
        "level zeta.",
        "",
    ]
    rows = []
    for f in reports:
        report = read_json(f)
        reached = report["first_iteration_at_zeta"]
        cells = [
            f"{reached[z]['agent_steps'] / 1e6:.2f} M / {reached[z]['seconds'] / 60:.0f} min"
            if z in reached
            else "-"
            for z in levels
        ]
        rate_per_s = report["agent_steps"] / report["seconds"]
        rows.append(
            [f.parent.name, *cells, f"{report['final_zeta']:.1f}", rate(report["final_window_arrival_rate"])]
            + [f"{rate_per_s:.0f}"]
        )
    header = (
        ["run"] + [f"zeta {z}" for z in levels] + ["zeta reached", "last window arrival", "agent-steps/s"]
    )
    lines += table(header, rows)
    validations = sorted((lab / "results").glob("ablation_*_validation_shield.json"))
    if validations:
        lines += ["Under the shield on validation episodes (seed 777, `cttcttc`, 12 UAVs):", ""]
        rows = []
        for f in validations:
            (r,) = read_json(f)["results"]
            lost = sum(r.get(k, 0) for k in INCIDENTS)
            rows.append(
                [f"`{f.stem}`", rate(r["arrival_rate"]), str(lost), rate(r["shield_intervention_rate"])]
                + [f"{r['mean_travel_time']:.1f}"]
            )
        lines += table(["file", "arrival", "lost", "intervention rate", "travel time (s)"], rows)
    return lines


def section_latency(lab: Path) -> list[str]:
    lines = ["## Latency and quantization", ""]
    act = read_json(lab / "results" / "bench_act.json")
    speed = act.get("machine_speed", {}).get("python_loop_1e6_ms")
    lines += [
        f"`corridor-safe bench act` on {act['cpu']} ({act['threads']} thread; a 1e6-step Python loop took "
        f"{speed} ms), {act['results'][0]['calls']:,} calls a row:",
        "",
    ]
    rows = [
        [r["target"], r["precision"], str(r["objects"]), f"{r['p50_us']:.0f}", f"{r['p99_us']:.0f}"]
        for r in act["results"]
    ]
    lines += table(["target", "precision", "objects", "p50 (us)", "p99 (us)"], rows)
    shield = read_json(lab / "results" / "bench_shield.json")
    lines += [
        f"`corridor-safe bench shield` on {shield['cpu']}, {shield['results'][0]['samples']:,} views a row:",
        "",
    ]
    rows = [
        [r["backend"], str(r["objects"]), f"{r['p50_us']:.0f}", f"{r['p99_us']:.0f}", f"{r['max_us']:.0f}"]
        for r in shield["results"]
    ]
    lines += table(["backend", "objects", "p50 (us)", "p99 (us)", "max (us)"], rows)
    rows = []
    for f in sorted((lab / "results").glob("quantize_*.json")):
        for r in read_json(f)["results"]:
            error = r["action_error_vs_fp32"]
            method = r["method"] + {True: ", 7-bit weights", False: ", 8-bit weights"}.get(
                r.get("reduce_range"), ""
            )
            rows.append(
                [
                    method,
                    f"{r['int8_bytes']:,}",
                    f"{error['p50']:.4f}",
                    f"{error['p99']:.4f}",
                    f"{error['max']:.4f}",
                ]
            )
    lines += ["`corridor-safe quantize`: |action - fp32 action| (Beta domain) on 1,000 observations:", ""]
    lines += table(["method", "bytes", "p50", "p99", "max"], rows)
    lines += section_ab(lab)
    lines += section_object_count(lab)
    sim = read_json(lab / "results" / "bench_sim.json")
    lines += [
        f"`corridor-safe bench sim`: {sim['envs']} environments x {sim['uavs']} UAVs on `{sim['path']}`, "
        f"{sim['agent_steps_per_s']:,.0f} agent-steps/s ({sim['cpu']}).",
        "",
    ]
    return lines


def section_ab(lab: Path) -> list[str]:
    """The A/B latency files: two shields (``ab_shield_<rev>.json``) or two actor files (``ab_actor_*``)
    measured call by call interleaved in one process."""
    lines = []
    for f in sorted((lab / "results").glob("ab_shield_*.json")):
        data = read_json(f)
        rows = [
            [r["shield"], r.get("traffic", ""), str(r["objects"]), str(r["p50_us"]), str(r["p99_us"])]
            for r in data["results"]
        ]
        rev = f.stem.rsplit("_", 1)[1]
        lines += [
            f"`{f.stem}`: the shield of the day it was recorded (`current`) against commit `{rev}`, "
            f"interleaved ({data['cpu']}); views from scripted traffic flown under the safe set named:",
            "",
        ]
        lines += table(["shield", "views from", "objects", "p50 (us)", "p99 (us)"], rows)
    for f in sorted((lab / "results").glob("ab_actor_*.json")):
        data = read_json(f)
        rows = [
            [Path(r["model"]).name, str(r["objects"]), f"{r['p50_us']:.0f}", f"{r['p99_us']:.0f}"]
            + [f"{r['max_action_diff']:.1e}"]
            for r in data["rows"]
        ]
        lines += [f"`{f.stem}` (two actor files interleaved, {data['calls']:,} calls; {data['cpu']}):", ""]
        lines += table(["model", "objects", "p50 (us)", "p99 (us)", "max action difference"], rows)
    return lines


def section_object_count(lab: Path) -> list[str]:
    """``act()`` time by sensed-object count (``lab/results/bench/object_count_*.json``, one file per tree
    timed by ``lab/scripts/bench_object_count.py``), side by side."""
    records = [read_json(f) for f in sorted((lab / "results" / "bench").glob("object_count_*.json"))]
    if not records:
        return []
    lines = [
        "### act() by sensed-object count",
        "",
        "`python lab/scripts/bench_object_count.py --json F`: recorded views with objects added uniformly",
        "inside the sensing ball (a third cooperative, half of the others moving at up to 2 m/s), one",
        "thread; each tree timed in its own process, the trees alternated in one session:",
        "",
    ]
    timed = sorted(
        ((row["objects"], row["policy"], i), r, row) for i, r in enumerate(records) for row in r["rows"]
    )
    rows = [
        [f"`{r['commit']}`", row["policy"], f"{row['objects']:,}"]
        + [f"{row[k]:.2f}" for k in ("p50_ms", "p99_ms", "max_ms")]
        + [f"{r['calls']:,}", f"{r['machine_speed']['python_loop_1e6_ms']:g}"]
        for _, r, row in timed
    ]
    lines += table(
        ["tree", "policy", "objects", "p50 (ms)", "p99 (ms)", "max (ms)", "calls", "1e6-step loop (ms)"],
        rows,
    )
    return lines


def section_soak(lab: Path) -> list[str]:
    """``corridor-safe soak --json`` records (``lab/results/soak/*.json``)."""
    records = [(f.stem, read_json(f)) for f in sorted((lab / "results" / "soak").glob("*.json"))]
    if not records:
        return []
    lines = [
        "## Soak",
        "",
        "`corridor-safe soak --minutes M --seed S --json F`: random shielded flights (every route",
        "length and zeta, self-crossing routes, short-torus chains, dense releases, fast NCFOs,",
        "hand-overs at v_max, every controller) until the time is up or the first violation.  A flight is",
        "*covered* from the first step at which every flying UAV is in the safe set; from then on a",
        "breach, body breach, UAV-UAV or static collision is a violation, and incidents before it are",
        "counted as outside the safe set.  The bound is the exact one-sided 95 % Clopper-Pearson",
        "bound on the per-flight violation rate over covered flights.",
        "",
    ]
    rows = []
    for name, r in records:
        hits = r["ncfo_hits"]
        outside = ", ".join(f"{k} {v}" for k, v in sorted(r["outside_safe_set"].items())) or "none"
        rows.append(
            [
                name,
                f"{r['minutes']:g}",
                f"{r['flights']:,}",
                f"{r['covered_flights']:,}",
                f"{r['uav_hours']:,.0f}",
                str(r["violations"]),
                f"{r['bound']['per_flight']:.2e}",
                outside,
                f"{hits['collisions_ncfo_mobile_avoidable']}/{hits['collisions_ncfo_mobile_unavoidable']}/"
                f"{hits['collisions_ncfo_mobile_fast']}",
            ]
        )
    lines += table(
        [
            "record",
            "minutes",
            "flights",
            "covered",
            "UAV-hours",
            "violations",
            "95 % bound",
            "outside the safe set",
            "mobile NCFO a/u/f",
        ],
        rows,
    )
    return lines


def section_scale_out(lab: Path) -> list[str]:
    """Ray evaluation and training throughput (``lab/results/bench/ray_*.json``) and ``bench train``."""
    lines = []
    bench = lab / "results" / "bench"
    if (bench / "ray_eval.json").is_file():
        data = read_json(bench / "ray_eval.json")
        st = data["setting"]
        lines += [
            "## Scale-out",
            "",
            f"`python lab/scripts/bench_ray_eval.py`: {st['controller']} under the shield, `{st['path']}`, "
            f"{st['uavs']} UAVs, {st['episodes']} episodes in batches of {st['batch']} ({data['cpu']}):",
            "",
        ]
        rows = [
            [
                r["run"],
                str(r["workers"]),
                f"{r['episodes_per_s']:.2f}",
                "" if r.get("ray_init_s") is None else f"{r['ray_init_s']:.1f}",
                "" if r.get("record_equals_serial") is None else str(r["record_equals_serial"]),
            ]
            for r in data["results"]
        ]
        lines += table(["run", "workers", "episodes/s", "ray.init (s)", "record equals serial"], rows)
    if (bench / "ray_train.json").is_file():
        data = read_json(bench / "ray_train.json")
        lines += [
            f"`python lab/scripts/bench_ray_train.py`: `{data['config']}`, {data['iterations']} iterations "
            f"a run ({data['cpu']}, {data['cores']} cores):",
            "",
        ]
        rows = [
            [
                r["run"],
                str(r["workers"]),
                f"{r['agent_steps_per_s']:,.0f}",
                f"{100 * r['rollout_share']:.0f} %",
                "" if r["startup_s"] is None else f"{r['startup_s']:.1f}",
                "" if r.get("records_equal_serial") is None else str(r["records_equal_serial"]),
            ]
            for r in data["rows"]
        ]
        lines += table(
            [
                "run",
                "rollout workers",
                "agent-steps/s",
                "rollout share",
                "start-up (s)",
                "records equal serial",
            ],
            rows,
        )
    if (bench / "train.json").is_file():
        r = read_json(bench / "train.json")
        flops = r["mflop_per_agent_step"]
        lines += [
            f"`corridor-safe bench train --config {r['config']}` ({r['cpu']}, {r['num_threads']} torch "
            f"thread): {r['agent_steps_per_s']:,.0f} agent-steps/s, rollout {100 * r['rollout_share']:.0f} % "
            f"of the time; {flops['rollout']:.1f} + {flops['update']:.1f} MFLOP per agent-step (rollout + "
            f"update) = {r['achieved_gflop_per_s']:.1f} GFLOP/s, {100 * r['ceiling_fraction']:.0f} % of the "
            f"fp32 GEMM ceiling ({r['gemm_gflop_per_s']:.0f} GFLOP/s).",
            "",
        ]
    return lines


def section_paper(paper: dict, tables) -> list[str]:
    lines = ["## The authors' published numbers", ""]
    lines += [paper["note"], ""]
    rows = [
        [n["ref"], n.get("model", ""), f"{n['quantity']} {n['relation']} {n['value']}", n["text"]]
        for n in paper["numbers"]
    ]
    lines += table(["where", "model", "number", "their words"], rows)
    floor = next(n for n in paper["numbers"] if n["id"] == "arrival_floor")
    ours = [
        (s, r["arrival_rate"])
        for s, r in sorted(tables.items(), key=lambda kv: kv[0].uavs)
        if s.path == floor["path"] and s.uavs <= 12 and s.controller.startswith("default")
    ]
    lines += [
        f"Beside their arrival claim ({floor['ref']}: > {floor['value']} on `{floor['path']}`, "
        "up to 12 UAVs):",
        "",
    ]
    lines += table(
        ["UAVs", "controller", "arrival", f"> {floor['value']}"],
        [[str(s.uavs), s.label, rate(a), "yes" if a > floor["value"] else "no"] for s, a in ours],
    )
    lines += ["Their statements about the figures:", ""]
    lines += [f"- {s['ref']}: {s['text']}" for s in paper["statements"]] + [""]
    return lines


def build(lab: Path) -> tuple[str, dict[str, dict]]:
    """The page's text and the spec of each figure (name -> data) from the JSON files under ``lab``."""
    tables = load_tables(lab)
    paper = read_json(lab / "paper" / "htransrl.json")
    specs = {
        "arrival": arrival_spec(tables, paper),
        "incidents": incidents_spec(tables),
        "speed_time": speed_time_spec(tables, paper),
        "shield": shield_spec(tables),
    }
    episodes = sorted({r["episodes"] for r in tables.values()})
    seeds = sorted({r["seed"] for r in tables.values()})
    lines = [
        "# Results",
        "",
        "Generated by `python lab/scripts/results_page.py` from the JSON files in `lab/results/`,",
        "`lab/paper/` and `lab/runs/`; do not edit by hand (`--check`, run by the test suite, fails on a",
        "stale page).",
        f"Evaluation tables: `corridor-safe evaluate`, seed {', '.join(map(str, seeds))}, "
        f"{', '.join(map(str, episodes))} episodes a setting, 4 static and 3 mobile NCFOs, incidents found",
        "inside each step (`corridor-safe evaluate --grid lab/tables.toml --out lab/results/tables`).  Rates",
        "are fractions of UAV flights.",
        "",
        "Figure data hashes: "
        + ", ".join(f"{name} `{data_sha256(spec)[:12]}`" for name, spec in specs.items()),
        "",
    ]
    lines += section_arrival(tables, paper)
    lines += section_incidents(tables)
    lines += section_speed_time(tables)
    lines += section_shield(tables)
    lines += section_safe_sets(lab)
    lines += section_selection(lab)
    lines += section_ablations(lab)
    lines += section_latency(lab)
    lines += section_soak(lab)
    lines += section_scale_out(lab)
    lines += section_paper(paper, tables)
    return "\n".join(lines).rstrip("\n") + "\n", specs


def stale(lab: Path) -> list[str]:
    """What differs between the committed page and figures and what :func:`build` gives (empty: none)."""
    text, specs = build(lab)
    page = lab / PAGE
    problems = (
        [] if page.is_file() and page.read_text() == text else [f"{page} differs from the generated page"]
    )
    for name, spec in specs.items():
        png = lab / FIGURES / f"{name}.png"
        if recorded_sha256(png) != data_sha256(spec):
            problems.append(f"{png} is missing or plots other data")
    return problems


def write(lab: Path) -> None:
    text, specs = build(lab)
    for name, spec in specs.items():
        draw(spec, lab / FIGURES / f"{name}.png")
    with atomic_path(lab / PAGE) as tmp:
        tmp.write_text(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the page or a figure is stale")
    parser.add_argument("--lab", type=Path, default=LAB, help="the lab folder (default: this script's)")
    args = parser.parse_args(argv)
    if not args.check:
        write(args.lab)
        return 0
    problems = stale(args.lab)
    for problem in problems:
        print(problem, file=sys.stderr)
    if problems:
        print("regenerate with: python lab/scripts/results_page.py", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
