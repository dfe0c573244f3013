"""``corridor-safe`` command line: demo, evaluate, render, train, bench."""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from typing import Callable

from . import __version__
from .bench import bench_sim, cpu_name
from .env import INCIDENT_CHECKS
from .geometry import PATTERNS_EVALUATION
from .io import write_json_atomic
from .metrics import format_table

__all__ = ["main"]

CONTROLLERS = ("scripted", "random", "full-thrust", "default")


class CliError(Exception):
    """A user-facing error: printed without a traceback, exit status 2."""


def make_controller_factory(name: str, seed: int) -> Callable[[], Callable]:
    """Zero-argument factory of a fresh controller per evaluation batch."""
    from .controllers import FullThrustController, RandomController, ScriptedController

    if name == "scripted":
        return ScriptedController
    if name == "full-thrust":
        return FullThrustController
    if name == "random":
        counter = iter(range(1 << 30))
        return lambda: RandomController(seed=np.random.SeedSequence([seed, next(counter)]))
    if name == "default":
        raise CliError("no shipped policy exists yet in corridor_safe/assets/ (it comes with the training "
                       "issue); use --controller scripted")
    raise CliError(f"cannot load controller {name!r}: loading learned policies from a file comes with the "
                   f"training and export issues; use --controller scripted or --controller random")


class _Progress:
    """tqdm when installed, otherwise a one-line counter on stderr (no output at all when not a TTY)."""

    def __init__(self, total: int, desc: str):
        try:
            from tqdm import tqdm
            self.bar = tqdm(total=total, desc=desc, unit="ep", file=sys.stderr, leave=False)
        except ImportError:
            self.bar = None
        self.total, self.done, self.desc = total, 0, desc

    def __call__(self, n: int) -> None:
        self.done += n
        if self.bar is not None:
            self.bar.update(n)
        elif sys.stderr.isatty():
            print(f"\r{self.desc}: {self.done}/{self.total}", end="", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        elif sys.stderr.isatty():
            print(file=sys.stderr)


def _uav_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--uavs takes comma-separated integers, got {text!r}") from None
    if not values or any(v < 1 or v > 37 for v in values):
        raise argparse.ArgumentTypeError(f"--uavs values must lie in 1..37 (release spots), got {text!r}")
    return values


def _evaluate_records(controller: str, paths: list[str], uavs: list[int], episodes: int, seed: int,
                      static: int, mobile: int, incident_check: str, batch: int, shield: bool) -> list[dict]:
    from .evaluation import evaluate_setting
    from .shields import CBFShield

    factory = make_controller_factory(controller, seed)
    records = []
    for path in paths:
        for n in uavs:
            label = f"{controller}{' + shield' if shield else ''} {path} {n} UAVs"
            bar = _Progress(episodes, label)
            t0 = time.perf_counter()
            record = evaluate_setting(factory, path, n, episodes, seed, batch=batch, progress=bar,
                                      shield=CBFShield() if shield else None, static_ncfos=static,
                                      mobile_ncfos=mobile, incident_check=incident_check)
            bar.close()
            record.update(controller=controller, static_ncfos=static, mobile_ncfos=mobile,
                          incident_check=incident_check, wall_s=round(time.perf_counter() - t0, 2))
            records.append(record)
    return records


def _write_json(path: str | None, command: str, records: list[dict], **meta) -> None:
    if path:
        write_json_atomic(path, {"command": command, "version": __version__, "cpu": cpu_name(), **meta,
                                 "results": records})
        print(f"wrote {path}")


def cmd_evaluate(args) -> None:
    records = _evaluate_records(args.controller, args.path, args.uavs, args.episodes, args.seed,
                                args.static_ncfos, args.mobile_ncfos, args.incident_check, args.batch,
                                args.shield)
    print(format_table(records))
    _write_json(args.json, "evaluate", records)


def cmd_demo(args) -> None:
    print("corridor-safe demo: the paper's test scenario, cttcttc, 12 UAVs released together, "
          f"{args.static_ncfos} static + {args.mobile_ncfos} mobile NCFOs, {args.episodes} seeded episodes.")
    print("Policy: the scripted corridor follower (no trained policy is shipped yet), without and with the "
          "CBF-QP shield.")
    records = []
    for shield in (False, True):
        records += _evaluate_records("scripted", ["cttcttc"], [12], args.episodes, args.seed,
                                     args.static_ncfos, args.mobile_ncfos, "in_step", args.episodes, shield)
    print(format_table(records))
    if args.animate:
        _render("scripted", "cttcttc", 12, args.seed, 1.0, args.static_ncfos, args.mobile_ncfos,
                args.animate, fps=8, max_steps=None)
    _write_json(args.json, "demo", records)


def _render(controller: str, path: str, uavs: int, seed: int, zeta: float, static: int, mobile: int,
            out: str, fps: int, max_steps: int | None) -> None:
    from .env import CorridorEnv
    from .render import record_episode, write_animation, write_snapshot

    env = CorridorEnv(num_envs=1, num_uavs=uavs, patterns=(path,), zeta=zeta, static_ncfos=static,
                      mobile_ncfos=mobile)
    env.reset(seed=seed)
    recording = record_episode(env, make_controller_factory(controller, seed)(), max_steps=max_steps)
    if out.lower().endswith(".png"):
        write_snapshot(recording, out)
    else:
        write_animation(recording, out, fps=fps)
    counts = recording.counts(-1)
    print(f"wrote {out}: {recording.num_frames} frames; final counts {counts}")


def cmd_render(args) -> None:
    _render(args.controller, args.path, args.uavs, args.seed, args.zeta, args.static_ncfos, args.mobile_ncfos,
            args.out, args.fps, args.max_steps)


def cmd_bench(args) -> None:
    if args.target == "sim":
        result = bench_sim(envs=args.envs, uavs=args.uavs, steps=args.steps, seed=args.seed,
                           incident_check=args.incident_check)
        print(f"bench sim: {result['envs']} envs x {result['uavs']} UAVs, {result['steps']} steps, "
              f"incidents {result['incident_check']}: {result['agent_steps_per_s']:,.0f} agent-steps/s "
              f"({result['step_ms']:.2f} ms per batched step) on {result['cpu']}")
        if args.json:
            write_json_atomic(args.json, result)
            print(f"wrote {args.json}")
    elif args.target == "shield":
        from .shields.bench import bench_shield

        records = bench_shield(count=args.samples, seed=args.seed)
        rows = [{"backend": r["backend"], "objects": r["objects"], "samples": r["samples"],
                 "p50_us": r["p50_us"], "p99_us": r["p99_us"], "max_us": r["max_us"],
                 "solve_p50_us": r["solve_p50_us"], "solve_p99_us": r["solve_p99_us"]} for r in records]
        print(f"bench shield: per-UAV time (whole filter call, and the solver alone) on {cpu_name()}")
        print(format_table(rows, columns=tuple(rows[0])))
        if args.json:
            write_json_atomic(args.json, {"bench": "shield", "cpu": cpu_name(), "results": records})
            print(f"wrote {args.json}")
    else:
        raise CliError(f"bench {args.target}: arrives with the export issue")


def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0, help="base seed (episode i uses a seed derived from it)")
    p.add_argument("--static-ncfos", type=int, default=4)
    p.add_argument("--mobile-ncfos", type=int, default=3)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="corridor-safe", description=__doc__)
    parser.add_argument("--version", action="version", version=f"corridor-safe {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demo", help="fly the paper's test scenario and print the metrics")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--animate", metavar="OUT.gif", help="also write an animation of the first episode")
    p.add_argument("--json", metavar="FILE")
    _add_scenario_args(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("evaluate", help="seeded Monte-Carlo evaluation table")
    p.add_argument("--controller", default="scripted", help="scripted | random | full-thrust | default | PATH")
    p.add_argument("--path", default=["cttcttc"], type=lambda s: s.split(","),
                   help=f"route type string(s), comma-separated (evaluation paths: {', '.join(PATTERNS_EVALUATION)})")
    p.add_argument("--uavs", default=[6, 12, 24, 36], type=_uav_list, help="comma-separated UAV counts")
    p.add_argument("--episodes", type=int, default=300)
    p.add_argument("--batch", type=int, default=50, help="episodes simulated together")
    p.add_argument("--incident-check", choices=INCIDENT_CHECKS, default="in_step",
                   help="in_step: closest approach inside each step (default); endpoint: the paper's rule")
    p.add_argument("--shield", action=argparse.BooleanOptionalAction, default=False,
                   help="filter every command through the CBF-QP shield")
    p.add_argument("--json", metavar="FILE")
    _add_scenario_args(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("render", help="animate one episode (GIF, or PNG of the last frame)")
    p.add_argument("--path", default="cttcttc")
    p.add_argument("--uavs", type=int, default=12)
    p.add_argument("--controller", default="scripted")
    p.add_argument("--zeta", type=float, default=1.0)
    p.add_argument("--fps", type=int, default=8)
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument("--out", default="flight.gif")
    _add_scenario_args(p)
    p.set_defaults(func=cmd_render)

    from .train.cli import add_train_parser  # imports torch only when the command runs

    add_train_parser(sub)

    p = sub.add_parser("bench", help="throughput and latency benchmarks")
    p.add_argument("target", choices=["sim", "shield", "act"])
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--uavs", type=int, default=12)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--incident-check", choices=INCIDENT_CHECKS, default="in_step")
    p.add_argument("--samples", type=int, default=2000, help="bench shield: views per object count")
    p.add_argument("--json", metavar="FILE")
    p.set_defaults(func=cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    for name in ("episodes", "batch"):
        if getattr(args, name, 1) < 1:
            print(f"corridor-safe: error: --{name} must be >= 1", file=sys.stderr)
            return 2
    try:
        args.func(args)
    except (CliError, ValueError) as exc:
        print(f"corridor-safe {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
