"""``corridor-safe`` command line: demo, evaluate, render, train, export, quantize, report, bench, soak."""

from __future__ import annotations

import argparse
import functools
import hashlib
import importlib.metadata
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from corridor_safe.core.arguments import (
    EXTRA_OF_MODULE,
    CommandParser,
    int_at_least,
    number_in,
    one_line,
    require_extra,
    route_type,
    route_types,
    uav_count,
    uav_counts,
)
from corridor_safe.core.controllers import (
    LearnedController,
)
from corridor_safe.core.env import INCIDENT_CHECKS, CorridorEnv
from corridor_safe.core.errors import PolicyFileError, PolicyUnavailableError
from corridor_safe.core.geometry import PATTERNS_EVALUATION
from corridor_safe.core.io import write_json_atomic
from corridor_safe.core.metrics import format_table
from corridor_safe.export.ship import training_report
from corridor_safe.runtime.bench import bench_act, bench_shield, bench_sim, cpu_name, machine_speed
from corridor_safe.runtime.controllers import controller_factory, is_controller_name, load_named_actor
from corridor_safe.runtime.distributed import RayPool, add_distributed_args, pool_from_args
from corridor_safe.runtime.evaluation import BatchStore, SafePolicyController, evaluate_setting
from corridor_safe.runtime.flightlog import (
    RecordedEvaluation,
    add_record_argument,
    add_render_log_argument,
    add_replay_parser,
    cmd_render_log,
    record_file,
)
from corridor_safe.runtime.grid import GridSetting, load_grid
from corridor_safe.runtime.onnx_actor import OnnxActor
from corridor_safe.runtime.policy import SafePolicy
from corridor_safe.runtime.render import record_episode, write_animation, write_snapshot
from corridor_safe.runtime.shipped import shipped_models
from corridor_safe.runtime.soak import soak as run_soak
from corridor_safe.runtime.verify import (
    ACTION_ERROR_OBSERVATIONS,
    DEFAULT_EPISODES,
    LATENCY_CALLS,
    verify_model,
)
from corridor_safe.shields import CBFShield, ShieldConfig
from corridor_safe.train.cli import add_train_parser

__all__ = ["main"]

VERSION = importlib.metadata.version("corridor-safe")


class CliError(Exception):
    """A user-facing error: printed without a traceback, exit status 2."""


def make_controller_factory(name: str, seed: int) -> Callable[[], Callable]:
    """Zero-argument factory of a fresh controller per evaluation batch: a name runtime.controllers flies,
    or a training run directory or its checkpoint.pt (the train extra)."""
    if is_controller_name(name):
        try:
            return controller_factory(name, seed)
        except PolicyUnavailableError as exc:
            raise CliError(f"argument --controller: {exc}") from None
    if Path(name).exists():
        try:
            from corridor_safe.export.exporter import load_trained, torch_action_mean
        except ImportError as exc:
            raise CliError(
                f"flying a torch checkpoint needs the train extra ({exc}); export it to ONNX "
                f"with 'corridor-safe export' on a machine that has torch"
            ) from None
        try:
            model = load_trained(name).model
        except ValueError as exc:
            raise CliError(f"argument --controller: {exc}") from None
        return lambda: LearnedController(lambda obs: torch_action_mean(model, obs))
    raise CliError(
        f"unknown controller {name!r}: use scripted, random, full-thrust, default (the shipped "
        f"policy), an .onnx file, or a training run directory"
    )


def load_onnx_actor(name: str, argument: str = "--controller") -> OnnxActor:
    """The shipped int8 actor (``default``) or an ONNX file; a file that cannot be used is a CLI error
    naming ``argument``."""
    try:
        return load_named_actor(name)
    except PolicyUnavailableError as exc:
        raise CliError(f"argument {argument}: {exc}") from None


class _Progress:
    """Progress of a long command on stderr, only when stderr is a terminal: tqdm when installed, otherwise
    a one-line counter.  The line is erased on close, so tables and errors never share it; :meth:`close_all`
    erases the bars still open when a command fails."""

    _open: set[_Progress] = set()

    def __init__(self, total: int, desc: str):
        self.total, self.done, self.desc = total, 0, desc
        self.shown = sys.stderr.isatty()
        self.bar = None
        if self.shown:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, desc=desc, unit="ep", file=sys.stderr, leave=False)
            except ImportError:
                pass
            _Progress._open.add(self)

    def __call__(self, n: int) -> None:
        self.done += n
        if self.bar is not None:
            self.bar.update(n)
        elif self.shown:
            print(f"\r{self.desc}: {self.done}/{self.total}", end="", file=sys.stderr, flush=True)

    def close(self) -> None:
        if not self.shown:
            return
        if self.bar is not None:
            self.bar.close()
        else:
            print(f"\r{' ' * (len(self.desc) + 2 * len(str(self.total)) + 3)}\r", end="", file=sys.stderr)
        self.shown = False
        _Progress._open.discard(self)

    @classmethod
    def close_all(cls) -> None:
        for bar in list(cls._open):
            bar.close()


def _shield_safe_set(shielded: bool) -> str | None:
    """The safe set a table flown with (``True``) or without the default shield records."""
    return ShieldConfig().safe_set if shielded else None


def _controller_name(setting: GridSetting) -> str:
    """What make_controller_factory takes for a setting: the shipped fp32 file for ``default`` in fp32."""
    if setting.precision == "fp32":
        return str(shipped_models()["fp32"][0])
    return setting.controller


def _evaluate_records(
    settings: list[GridSetting],
    episodes: int,
    seed: int,
    static: int,
    mobile: int,
    incident_check: str,
    batch: int,
    batch_dir: str | Path | None = None,
    pool: RayPool | None = None,
    record_to: str | None = None,
    on_record: Callable[[int, dict], None] | None = None,
) -> tuple[list[dict], list]:
    """One record per setting, in order; ``on_record(i, record)`` is called as setting i completes.  With
    ``batch_dir`` every finished batch is kept there and reused by a rerun of the same command (returns the
    stores, to be cleared once the results are written); on a pool the batches of every setting are in
    flight together; ``record_to``: the flight logs (``evaluate --record``, see
    runtime.flightlog.record_file)."""
    if record_to and pool is not None:
        raise CliError("--record logs the calls made in this process: evaluate without Ray workers")
    names = [_controller_name(s) for s in settings]
    # One factory per controller, built before any work starts (a controller that cannot be built is
    # refused here); Ray tasks build their own from the name.
    factories = {name: make_controller_factory(name, seed) for name in dict.fromkeys(names)}
    digests = {
        n: hashlib.sha256(Path(n).read_bytes()).hexdigest() if Path(n).is_file() else None for n in factories
    }
    stores: list[BatchStore | None] = []
    common = dict(batch=batch, static_ncfos=static, mobile_ncfos=mobile, incident_check=incident_check)
    for s, name in zip(settings, names):
        store = None
        if batch_dir:
            store = BatchStore(
                batch_dir,
                dict(
                    version=VERSION,
                    controller=name,
                    model_sha256=digests[name],
                    path=s.path,
                    uavs=s.uavs,
                    episodes=episodes,
                    seed=seed,
                    batch=batch,
                    static=static,
                    mobile=mobile,
                    incident_check=incident_check,
                    shield=s.shield,
                ),
            )
        stores.append(store)
    records: dict[int, dict] = {}

    def finish(i: int, record: dict, started: float) -> None:
        record.update(
            controller=names[i],
            static_ncfos=static,
            mobile_ncfos=mobile,
            incident_check=incident_check,
            shield_safe_set=_shield_safe_set(settings[i].shield),
            wall_s=round(time.perf_counter() - started, 2),
            batches_resumed=stores[i].loaded if stores[i] else 0,
        )
        records[i] = record
        if on_record is not None:
            on_record(i, record)

    if pool is None:
        for i, (s, name) in enumerate(zip(settings, names)):
            make = factories[name]
            bar = _Progress(episodes, f"{s.label}{' + shield' if s.shield else ''} {s.path} {s.uavs} UAVs")
            started = time.perf_counter()
            if record_to:  # every UAV through its own SafePolicy.act() call, each call logged
                log = record_file(record_to, name, s.path, s.uavs, len(settings))
                make = RecordedEvaluation(name, s.shield, log)
            shield = CBFShield() if s.shield else None
            record = evaluate_setting(
                make, s.path, s.uavs, episodes, seed, shield=shield, store=stores[i], progress=bar, **common
            )
            if record_to:
                make.close()
            bar.close()
            finish(i, record, started)
    else:  # each Ray task builds the controller factory and the shield itself
        label = settings[0].label if len(settings) == 1 else f"{len(settings)} settings"
        bar = _Progress(episodes * len(settings), label)
        started = time.perf_counter()
        jobs = [
            dict(
                build_controllers=functools.partial(make_controller_factory, name, seed),
                path=s.path,
                uavs=s.uavs,
                episodes=episodes,
                seed=seed,
                progress=bar,
                make_shield=CBFShield if s.shield else None,
                store=stores[i],
                **common,
            )
            for i, (s, name) in enumerate(zip(settings, names))
        ]
        pool.evaluate_settings(jobs, lambda i, record: finish(i, record, started))
        bar.close()
    return [records[i] for i in range(len(settings))], [st for st in stores if st is not None]


def _write_json(path: str | Path | None, command: str, records: list[dict], **meta) -> None:
    if path:
        write_json_atomic(
            path, {"command": command, "version": VERSION, "cpu": cpu_name(), **meta, "results": records}
        )
        print(f"wrote {path}")


GRID_FIXED = (
    "controller",
    "path",
    "uavs",
    "episodes",
    "batch",
    "incident_check",
    "shield",
    "json",
    "record",
    "seed",
    "static_ncfos",
    "mobile_ncfos",
)


def cmd_evaluate(args) -> None:
    if args.grid is not None:
        return _evaluate_grid(args)
    if args.out is not None:
        raise CliError("argument --out: only with --grid (use --json FILE for one table)")
    batch_dir = f"{args.json}.batches" if args.json and not args.record else None
    settings = [
        GridSetting(args.controller, args.controller, None, args.shield, path, n)
        for path in args.path
        for n in args.uavs
    ]
    with pool_from_args(args) as pool:
        records, stores = _evaluate_records(
            settings,
            args.episodes,
            args.seed,
            args.static_ncfos,
            args.mobile_ncfos,
            args.incident_check,
            args.batch,
            batch_dir,
            pool,
            args.record,
        )
    print(format_table(records))
    _write_json(args.json, "evaluate", records)
    for store in stores:
        store.clear()


def _evaluate_grid(args) -> None:
    """``evaluate --grid FILE --out DIR``: every setting of the grid file into its own JSON in DIR."""
    defaults = build_parser().parse_args(["evaluate"])  # (string defaults pass through their types)
    given = [k for k in GRID_FIXED if getattr(args, k) != getattr(defaults, k)]
    if given:
        flag = "--" + given[0].replace("_", "-")
        raise CliError(f"argument {flag}: set in the grid file, not with --grid")
    if args.out is None:
        raise CliError("argument --out: required with --grid (the folder the settings' tables go to)")
    grid = load_grid(args.grid)
    out = Path(args.out)

    def wanted_of(s: GridSetting) -> dict:
        """The fields of a setting's table that must match the grid's for the table to be kept."""
        return dict(
            episodes=grid.episodes,
            seed=grid.seed,
            shield=s.shield,
            path=s.path,
            uavs=s.uavs,
            static_ncfos=grid.static_ncfos,
            mobile_ncfos=grid.mobile_ncfos,
            incident_check=grid.incident_check,
            shield_safe_set=_shield_safe_set(s.shield),
        )

    todo = []
    for s in grid.settings:
        f = out / s.file_name
        if not f.exists():
            todo.append(s)
            continue
        try:
            [row] = json.loads(f.read_text())["results"]
            differ = [f"{k} {row.get(k)!r}, not {v!r}" for k, v in wanted_of(s).items() if row.get(k) != v]
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise CliError(f"{f}: not a table evaluate wrote ({one_line(exc)}); delete it") from None
        if differ:
            raise CliError(f"{f}: flown with {'; '.join(differ)}; delete it or choose another --out")
    print(f"{args.grid}: {len(grid.settings)} settings, {len(grid.settings) - len(todo)} already in {out}")
    if not todo:
        return
    out.mkdir(parents=True, exist_ok=True)

    def write(i: int, record: dict) -> None:
        _write_json(out / todo[i].file_name, "evaluate", [record], grid=str(args.grid))

    with pool_from_args(args) as pool:
        records, stores = _evaluate_records(
            todo,
            grid.episodes,
            grid.seed,
            grid.static_ncfos,
            grid.mobile_ncfos,
            grid.incident_check,
            grid.batch,
            out / "batches",
            pool,
            on_record=write,
        )
    print(format_table(records))
    for store in stores:
        store.clear()


def cmd_demo(args) -> None:
    if args.animate:
        _require_animation_writer("demo --animate", args.animate)
    try:
        policy = SafePolicy.default()
    except PolicyUnavailableError as exc:
        raise CliError(str(exc)) from None
    meta = policy.actor.metadata
    print(
        f"corridor-safe demo: the paper's test scenario, cttcttc, 12 UAVs released together, "
        f"{args.static_ncfos} static + {args.mobile_ncfos} mobile NCFOs, {args.episodes} seeded episodes."
    )
    print(
        f"Policy: the shipped {meta['model_family']} ({meta['precision']}, {policy.actor.path.name}), "
        f"each UAV flown by its own SafePolicy.act() call, without and with the CBF-QP shield."
    )
    records, timings = [], []
    for shield in (False, True):
        controller = SafePolicyController(
            SafePolicy(policy.actor, policy.shield if shield else None), timings=timings if shield else None
        )
        bar = _Progress(args.episodes, f"shipped policy{' + shield' if shield else ''}")
        t0 = time.perf_counter()
        record = evaluate_setting(
            lambda controller=controller: controller,
            "cttcttc",
            12,
            args.episodes,
            args.seed,
            batch=args.episodes,
            progress=bar,
            static_ncfos=args.static_ncfos,
            mobile_ncfos=args.mobile_ncfos,
        )
        bar.close()
        record.update(
            controller="default",
            shield=shield,
            precision=meta["precision"],
            wall_s=round(time.perf_counter() - t0, 2),
        )
        records.append(record)
    print(format_table(records))
    latency = latency_table(timings)
    print(
        f"SafePolicy.act() latency inside the shielded flights ({len(timings)} calls, one thread, "
        f"{cpu_name()}):"
    )
    print(format_table(latency, columns=tuple(latency[0])))
    if args.animate:
        controller = SafePolicyController(policy)
        _render(
            lambda: lambda env: controller(env).accel,
            "cttcttc",
            12,
            args.seed,
            1.0,
            args.static_ncfos,
            args.mobile_ncfos,
            args.animate,
            fps=8,
            max_steps=None,
        )
    _write_json(
        args.json,
        "demo",
        records,
        latency=latency,
        model=str(policy.actor.path),
        model_metadata={k: v for k, v in meta.items() if k != "config"},
    )


def latency_table(timings: list[tuple[int, float, float, float]]) -> list[dict]:
    """p50/p99/max (us) of act()'s parts per sensed-object bucket, from (objects, encode, actor, shield)."""
    t = np.asarray(timings, dtype=float).reshape(-1, 4)
    rows = []
    for label, lo, hi in (
        ("0", 0, 0),
        ("1-6", 1, 6),
        ("7-20", 7, 20),
        (">20", 21, np.inf),
        ("all", 0, np.inf),
    ):
        sel = t[(t[:, 0] >= lo) & (t[:, 0] <= hi)]
        if len(sel) == 0:
            continue
        for part, values in (
            ("encode", sel[:, 1]),
            ("actor", sel[:, 2]),
            ("shield", sel[:, 3]),
            ("act", sel[:, 1:].sum(axis=1)),
        ):
            rows.append(
                {
                    "objects": label,
                    "part": part,
                    "calls": len(values),
                    "p50_us": float(np.percentile(values, 50)),
                    "p99_us": float(np.percentile(values, 99)),
                    "max_us": float(values.max()),
                }
            )
    return rows


def _render(
    factory,
    path: str,
    uavs: int,
    seed: int,
    zeta: float,
    static: int,
    mobile: int,
    out: str,
    fps: int,
    max_steps: int | None,
) -> None:
    env = CorridorEnv(
        num_envs=1, num_uavs=uavs, patterns=(path,), zeta=zeta, static_ncfos=static, mobile_ncfos=mobile
    )
    env.reset(seed=seed)
    recording = record_episode(env, factory(), max_steps=max_steps)
    if out.lower().endswith(".png"):
        write_snapshot(recording, out)
    else:
        write_animation(recording, out, fps=fps)
    counts = recording.counts(-1)
    print(f"wrote {out}: {recording.num_frames} frames; final counts {counts}")


def _require_animation_writer(purpose: str, out: str) -> None:
    """Matplotlib for a PNG snapshot, and Pillow too for a GIF, checked before anything is flown."""
    require_extra(purpose, "plot", "matplotlib", *(() if out.lower().endswith(".png") else ("PIL",)))


def cmd_render(args) -> None:
    if args.log:
        return cmd_render_log(args)
    _require_animation_writer("render", args.out)
    _render(
        make_controller_factory(args.controller, args.seed),
        args.path,
        args.uavs,
        args.seed,
        args.zeta,
        args.static_ncfos,
        args.mobile_ncfos,
        args.out,
        args.fps,
        args.max_steps,
    )


def _bench_train(args) -> None:
    require_extra("bench train", "train", "torch", "safetensors", "tqdm")
    from corridor_safe.train.bench import bench_train
    from corridor_safe.train.config import load_config

    config = load_config(args.config)
    r = bench_train(config, args.iterations)
    flops = r["mflop_per_agent_step"]
    print(
        f"bench train: {args.config} ({r['model']}, {r['parameters']:,} parameters, "
        f"{r['num_threads']} torch thread(s)) on {cpu_name()}, {r['timed_iterations']} iteration(s) after "
        f"warm-up\n"
        f"  {r['agent_steps_per_s']:,.0f} agent-steps/s; rollout {100 * r['rollout_share']:.0f} % of the "
        f"time, update {100 * r['update_share']:.0f} %\n"
        f"  {flops['rollout']:.2f} + {flops['update']:.2f} MFLOP per agent-step (rollout + update): "
        f"{r['achieved_gflop_per_s']:.2f} GFLOP/s, {100 * r['ceiling_fraction']:.1f} % of the fp32 GEMM "
        f"ceiling ({r['gemm_gflop_per_s']:.1f} GFLOP/s)"
    )
    if args.json:
        extra = {"config": args.config, "cpu": cpu_name(), "machine_speed": machine_speed()}
        write_json_atomic(args.json, {**r, **extra})
        print(f"wrote {args.json}")


def cmd_bench(args) -> None:
    if args.target == "train":
        return _bench_train(args)
    if args.target == "sim":
        result = bench_sim(
            envs=args.envs,
            uavs=args.uavs,
            steps=args.steps,
            seed=args.seed,
            incident_check=args.incident_check,
        )
        print(
            f"bench sim: {result['envs']} envs x {result['uavs']} UAVs, {result['steps']} steps, "
            f"incidents {result['incident_check']}: {result['agent_steps_per_s']:,.0f} agent-steps/s "
            f"({result['step_ms']:.2f} ms per batched step) on {result['cpu']}"
        )
        if args.json:
            write_json_atomic(args.json, result)
            print(f"wrote {args.json}")
    elif args.target == "shield":
        records = bench_shield(count=args.samples, seed=args.seed)
        rows = [
            {
                "backend": r["backend"],
                "objects": r["objects"],
                "samples": r["samples"],
                "p50_us": r["p50_us"],
                "p99_us": r["p99_us"],
                "max_us": r["max_us"],
                "solve_p50_us": r["solve_p50_us"],
                "solve_p99_us": r["solve_p99_us"],
            }
            for r in records
        ]
        print(f"bench shield: per-UAV time (whole filter call, and the solver alone) on {cpu_name()}")
        print(format_table(rows, columns=tuple(rows[0])))
        if args.json:
            write_json_atomic(
                args.json,
                {"bench": "shield", "cpu": cpu_name(), "machine_speed": machine_speed(), "results": records},
            )
            print(f"wrote {args.json}")
    else:
        models = _shipped_models() if not args.model else dict(_labelled(m) for m in args.model)
        for path in models.values():
            load_onnx_actor(path, "--model")  # every file checked before the first timing
        records = bench_act(models, calls=args.calls, views=args.views, threads=args.threads, seed=args.seed)
        rows = [
            {k: r[k] for k in ("target", "precision", "objects", "calls", "p50_us", "p99_us", "max_us")}
            for r in records
        ]
        print(f"bench act: one UAV's control period, {args.threads} thread(s), on {cpu_name()}")
        print(format_table(rows, columns=tuple(rows[0])))
        if args.json:
            write_json_atomic(
                args.json,
                {
                    "bench": "act",
                    "cpu": cpu_name(),
                    "machine_speed": machine_speed(),
                    "threads": args.threads,
                    "models": models,
                    "results": records,
                },
            )
            print(f"wrote {args.json}")


def _labelled(text: str) -> tuple[str, str]:
    """``LABEL=FILE.onnx`` or ``FILE.onnx`` (labelled by its file name)."""
    label, sep, path = text.partition("=")
    return (label, path) if sep else (Path(text).name, text)


def _shipped_models() -> dict[str, str]:
    try:
        return {label: str(file) for label, (file, _) in shipped_models().items()}
    except PolicyFileError as exc:
        raise CliError(f"no shipped policy to benchmark ({exc}); give --model FILE.onnx") from None


PARITY_TOL = 1e-5  # export: largest action |difference| and alpha/beta relative difference vs torch


def cmd_export(args) -> None:
    require_extra("export", "export", "torch", "onnx", "onnxscript")
    from corridor_safe.export.exporter import export_onnx, load_trained
    from corridor_safe.export.parity import parity_report

    try:
        trained = load_trained(args.checkpoint)
    except ValueError as exc:
        raise CliError(f"argument --checkpoint: {exc}") from None
    metadata = export_onnx(trained, args.out)
    print(
        f"wrote {args.out}: {metadata['model_family']}, iteration {metadata['training_iteration']}, "
        f"zeta {metadata['curriculum_zeta']}, weights sha256 {metadata['weights_sha256'][:16]}..."
    )
    report = parity_report(trained.model, args.out, observations=args.parity_observations)
    print(
        f"parity with torch over {report['observations']} observations (objects per class "
        f"{report['class_counts']}, batches 1 and {report['batch']}): action max |d| = "
        f"{report['max_abs_diff_mean']:.2e}, alpha/beta max relative |d| = {report['max_rel_diff_beta']:.2e}"
    )
    if max(report["max_abs_diff_mean"], report["max_rel_diff_beta"]) > PARITY_TOL:
        raise CliError(f"exported graph disagrees with torch beyond {PARITY_TOL:g}: {report}")
    _write_json(args.json, "export", [dict(report, out=args.out, metadata=metadata)])


def cmd_report(args) -> None:
    run = Path(args.run)
    if not (run / "progress.jsonl").is_file():
        raise CliError(f"argument --run: {run} holds no progress.jsonl (not a training run directory)")
    require_extra("report", "plot", "matplotlib")
    out = Path(args.out) if args.out is not None else run
    summary = training_report(run, out / "training_report.png", out / "training_report.json")
    levels = ", ".join(
        f"{z}: {v['agent_steps'] / 1e6:.2f} M steps / {v['seconds'] / 60:.0f} min"
        for z, v in summary["first_iteration_at_zeta"].items()
    )
    print(
        f"{run}: {summary['iterations']} iterations, {summary['agent_steps'] / 1e6:.2f} M agent-steps, "
        f"{summary['seconds'] / 3600:.2f} h; first trained at zeta {levels}"
    )
    print(f"wrote {out / 'training_report.png'} and {out / 'training_report.json'}")


def cmd_quantize(args) -> None:
    require_extra("quantize", "export", "torch", "onnx")
    from corridor_safe.export.quantize import check_quantize_arguments, quantize_model

    check_quantize_arguments(args.model, args.out, args.method, args.calibration_episodes)
    load_onnx_actor(args.model, "--model")  # missing, truncated or not an actor: before any work
    summary = quantize_model(
        args.model, args.out, args.method, args.calibration_episodes, reduce_range=args.reduce_range
    )
    print(
        f"wrote {args.out}: int8 ({args.method}), {summary['int8_bytes']:,} bytes (fp32 "
        f"{summary['fp32_bytes']:,}); {summary['weight_linears'] - summary['float_linears']} of "
        f"{summary['weight_linears']} linear layers int8, {summary['float_linears']} kept in float "
        f"({', '.join(summary['float_layers'])}); attention's activation x activation products "
        f"{'stay float' if args.method == 'dynamic' else 'are QDQ-quantized too'}"
    )
    err = summary["action_error_vs_fp32"]
    print(
        f"action error vs fp32 over {err['observations']} simulator observations (batch 1, [0, 1] scale): "
        f"p50 {err['p50']:.2e}, p99 {err['p99']:.2e}, max {err['max']:.2e}"
    )
    _write_json(args.json, "quantize", [summary])


SOAK_JSON_EVERY_S = 60.0  # soak --json: the figures so far are rewritten this often (seconds)


def cmd_soak(args) -> int:
    """Random shielded flights until --minutes pass or the first violation (exit 1, replay file written)."""
    bar = _Progress(max(1, round(60 * args.minutes)), "soak (seconds)")
    written = [time.perf_counter()]

    def write(report) -> None:
        record = {"command": "soak", "version": VERSION, "cpu": cpu_name(), **report.as_record()}
        write_json_atomic(args.json, record)
        written[0] = time.perf_counter()

    def progress(report) -> None:
        bar(max(0, min(int(report.wall_s), bar.total) - bar.done))
        if args.json and time.perf_counter() - written[0] >= SOAK_JSON_EVERY_S:
            write(report)

    report = run_soak(args.minutes, args.seed, replay_dir=args.replay_dir, progress=progress)
    bar.close()
    print(report.summary())
    if args.json:
        write(report)
        print(f"wrote {args.json}")
    return 1 if report.violation is not None else 0


VERIFY_STATUS = {"passed": "PASS", "failed": "FAIL", "skipped": "SKIP", "not_run": "NOT RUN"}


def cmd_verify(args) -> int:
    """One line per check on stdout as it completes, then ``verify: PASS`` or ``verify: FAIL (n checks)``;
    exit 1 when a check failed (a file that cannot be read as an actor is an error, exit 2)."""
    if args.reference is not None:
        load_onnx_actor(args.reference, "--reference")  # missing, truncated or not an actor: before any work

    def line(check) -> None:
        print(f"{check.name:<13} {VERIFY_STATUS[check.status]:<7} {check.summary}", flush=True)

    report = verify_model(
        args.model,
        args.reference,
        args.episodes,
        args.seed,
        on_check=line,
        observations=args.observations,
        latency_calls=args.latency_calls,
    )
    if report.latency is not None:
        rows = ", ".join(
            f"{r['objects']} objects p50 {r['p50_us']:.0f} / p99 {r['p99_us']:.0f} us"
            for r in report.latency["act"]
        )
        print(
            f"{'latency':<13} {'INFO':<7} act(): {rows} ({report.latency['calls']} calls each, 1 thread, "
            f"{report.cpu}; informative)"
        )
    if args.json:
        write_json_atomic(args.json, {"command": "verify", "version": VERSION, **report.as_record()})
        print(f"wrote {args.json}")
    failed = len(report.failed)
    print("verify: PASS" if report.passed else f"verify: FAIL ({failed} check{'s' * (failed != 1)})")
    return 0 if report.passed else 1


def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--seed", type=int_at_least(0), default=0, help="base seed (episode i uses a seed derived from it)"
    )
    p.add_argument(
        "--static-ncfos", type=int_at_least(0), default=4, help="static non-cooperative objects per episode"
    )
    p.add_argument(
        "--mobile-ncfos", type=int_at_least(0), default=3, help="mobile non-cooperative objects per episode"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = CommandParser(prog="corridor-safe", description=__doc__)
    parser.add_argument("--version", action="version", version=f"corridor-safe {VERSION}")
    sub = parser.add_subparsers(dest="command", required=True)
    positive = int_at_least(1)

    p = sub.add_parser("demo", help="fly the paper's test scenario and print the metrics")
    p.add_argument("--episodes", type=positive, default=20, help="seeded episodes, without and with shield")
    p.add_argument("--animate", metavar="OUT.gif", help="also write an animation of the first episode")
    p.add_argument("--json", metavar="FILE", help="also write the tables here (JSON)")
    _add_scenario_args(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("evaluate", help="seeded Monte-Carlo evaluation table")
    p.add_argument(
        "--controller", default="scripted", help="scripted | random | full-thrust | default | PATH"
    )
    p.add_argument(
        "--path",
        default="cttcttc",
        type=route_types,
        help=f"route type string(s), comma-separated (evaluation paths: {', '.join(PATTERNS_EVALUATION)})",
    )
    p.add_argument("--uavs", default="6,12,24,36", type=uav_counts, help="comma-separated UAV counts")
    p.add_argument("--episodes", type=positive, default=300, help="seeded episodes per (path, UAV count)")
    p.add_argument("--batch", type=positive, default=50, help="episodes simulated together")
    p.add_argument(
        "--incident-check",
        choices=INCIDENT_CHECKS,
        default="in_step",
        help="in_step: closest approach inside each step; endpoint: the paper's rule",
    )
    p.add_argument(
        "--shield",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="filter every command through the CBF-QP shield",
    )
    p.add_argument(
        "--json",
        metavar="FILE",
        help="write the table here; finished batches are kept in "
        "FILE.batches/ until then, so rerunning an interrupted command resumes it",
    )
    _add_scenario_args(p)
    add_distributed_args(p)
    add_record_argument(p)
    p.add_argument(
        "--grid",
        metavar="FILE",
        help="evaluate every setting of a grid file (TOML: controllers x shield x paths x UAV counts x "
        "precision, see corridor_safe.runtime.grid) instead of the options above; needs --out",
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        help="with --grid: one JSON per setting here; settings already there are kept, so a rerun resumes",
    )
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("render", help="animate one episode (GIF, or PNG of the last frame)")
    p.add_argument("--path", default="cttcttc", type=route_type, help="route type string")
    p.add_argument("--uavs", type=uav_count, default=12, help="UAVs released together")
    p.add_argument("--controller", default="scripted", help="as for evaluate")
    p.add_argument(
        "--zeta", type=number_in(0, 1, low_open=True), default=1.0, help="curriculum complexity of the route"
    )
    p.add_argument("--fps", type=positive, default=8, help="GIF frames per second")
    p.add_argument("--max-steps", type=positive, default=None, help="stop after this many steps")
    p.add_argument("--out", default="flight.gif", help="OUT.gif (animation) or OUT.png (last frame)")
    _add_scenario_args(p)
    add_render_log_argument(p)
    p.set_defaults(func=cmd_render)

    add_train_parser(sub)
    add_replay_parser(sub)

    p = sub.add_parser("export", help="export a trained actor to ONNX and check parity with torch")
    p.add_argument("--checkpoint", required=True, help="training run directory or its checkpoint.pt")
    p.add_argument("--out", required=True, metavar="ACTOR.onnx", help="the ONNX file to write")
    p.add_argument(
        "--parity-observations", type=positive, default=1200, help="simulator observations compared"
    )
    p.add_argument("--json", metavar="FILE", help="also write the parity report here (JSON)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("quantize", help="int8-quantize an exported actor (onnxruntime)")
    p.add_argument("--model", required=True, metavar="ACTOR.onnx", help="the fp32 export")
    p.add_argument("--out", required=True, metavar="ACTOR.int8.onnx", help="the int8 file to write")
    p.add_argument("--method", choices=["dynamic", "static"], default="dynamic", help="onnxruntime method")
    p.add_argument(
        "--calibration-episodes", type=positive, default=20, help="static: episodes flown for calibration"
    )
    p.add_argument(
        "--reduce-range",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="dynamic: 7-bit weights, so x86 CPUs without VNNI do not saturate",
    )
    p.add_argument("--json", metavar="FILE", help="also write the summary here (JSON)")
    p.set_defaults(func=cmd_quantize)

    p = sub.add_parser("report", help="training report of a run: curves (PNG) and steps to each zeta (JSON)")
    p.add_argument("--run", required=True, help="training run directory")
    p.add_argument("--out", help="output directory (default: the run directory)")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("bench", help="throughput and latency benchmarks")
    p.add_argument("target", choices=["sim", "shield", "act", "train"], help="what to time")
    p.add_argument("--envs", type=positive, default=64, help="bench sim: environments stepped together")
    p.add_argument("--uavs", type=uav_count, default=12, help="bench sim: UAVs per environment")
    p.add_argument("--steps", type=positive, default=300, help="bench sim: timed batched steps")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="seed of the flights")
    p.add_argument(
        "--incident-check", choices=INCIDENT_CHECKS, default="in_step", help="bench sim: incident rule"
    )
    p.add_argument("--samples", type=positive, default=2000, help="bench shield: views per object count")
    p.add_argument(
        "--model",
        action="append",
        metavar="[LABEL=]FILE.onnx",
        help="bench act: an ONNX actor to time (repeatable; default: the shipped fp32 and int8)",
    )
    p.add_argument("--threads", type=positive, default=1, help="bench act: onnxruntime intra-op threads")
    p.add_argument("--calls", type=positive, default=10_000, help="bench act: timed calls per row")
    p.add_argument(
        "--views", type=positive, default=1000, help="bench act: distinct recorded views per object count"
    )
    p.add_argument(
        "--config", default="default", help="bench train: a TOML config or a shipped config's name"
    )
    p.add_argument(
        "--iterations", type=positive, default=3, help="bench train: iterations (the first is warm-up)"
    )
    p.add_argument("--json", metavar="FILE", help="also write the results here (JSON)")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("soak", help="random shielded flights until a time budget ends or the first violation")
    p.add_argument("--minutes", type=number_in(0, low_open=True), required=True, help="wall-clock budget")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="flight i is drawn from (seed, i) alone")
    p.add_argument("--json", metavar="FILE", help="write the figures here (rewritten every minute meanwhile)")
    p.add_argument("--replay-dir", default=".", metavar="DIR", help="where a violating flight's replay goes")
    p.set_defaults(func=cmd_soak)

    p = sub.add_parser("verify", help="is this policy file safe to fly with this shield on this CPU")
    p.add_argument("model", metavar="MODEL.onnx", help="the ONNX actor to verify")
    p.add_argument(
        "--reference",
        metavar="REF.onnx",
        help="action-error reference (default: the shipped fp32 for the shipped int8, else skipped)",
    )
    p.add_argument(
        "--episodes", type=positive, default=DEFAULT_EPISODES, help="seeded closed-loop episodes per path"
    )
    p.add_argument("--seed", type=int_at_least(0), default=0, help="seed of the closed-loop episodes")
    p.add_argument(
        "--observations",
        type=positive,
        default=ACTION_ERROR_OBSERVATIONS,
        help="simulator observations of the action-error check",
    )
    p.add_argument(
        "--latency-calls", type=positive, default=LATENCY_CALLS, help="timed act() calls per object count"
    )
    p.add_argument("--json", metavar="FILE", help="also write the whole report here (JSON)")
    p.set_defaults(func=cmd_verify)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; a user mistake is one line on stderr (``corridor-safe CMD: error: ...``) and exit
    status 2, never a traceback; Ctrl-C is one line and status 130.  Returns the exit status (0 after
    ``--help``; a command may return its own)."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as stop:  # --help, --version, or a command line refused (already printed)
        return int(stop.code or 0)
    try:
        status = args.func(args)
    except KeyboardInterrupt:
        _Progress.close_all()
        print(f"corridor-safe {args.command}: interrupted", file=sys.stderr)
        return 130
    except (CliError, ValueError, PolicyUnavailableError, OSError) as exc:
        message = one_line(exc)
    except ModuleNotFoundError as exc:  # an optional extra imported deeper down than the command's check
        extra = EXTRA_OF_MODULE.get((exc.name or "").partition(".")[0])
        if extra is None:
            raise
        message = f"{exc.name} is not installed: pip install 'corridor-safe[{extra}]'"
    else:
        return int(status or 0)
    _Progress.close_all()
    print(f"corridor-safe {args.command}: error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
