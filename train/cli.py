"""``corridor-safe train``: the subcommand the main CLI mounts with :func:`add_train_parser`.

    corridor-safe train --config default [--out DIR] [--init-from CHECKPOINT]
    corridor-safe train --resume DIR [--config default] [--keep-training] [--snapshot-every N]
    corridor-safe train --resume DIR --total-iterations N | --max-seconds S
    corridor-safe train ... --rollout-workers N [--ray [ADDRESS]]

``--config`` takes a TOML file or a shipped config by name (``default``, ``smoke``, ``ablations/no-bc``).
A fresh run refuses a directory that already holds a checkpoint; ``--init-from CHECKPOINT`` starts it from
the model weights of another run's checkpoint (or snapshot), and the run's stored config records that
path.  ``--resume DIR`` continues the run in DIR with the config stored in its checkpoint, warm start
included (``--config``, if also given, must match it apart from that warm start); ``--total-iterations``
and ``--max-seconds`` raise the stored budget to extend a finished run, and a run with nothing left to do
says so in one line.  ``--rollout-workers N`` collects the rollouts on N Ray actors (a local Ray, or the
cluster ``--ray`` names; see :mod:`.rollout_workers` for what stays bit-identical); resuming works with or
without them.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
from pathlib import Path

from corridor_safe.core.arguments import int_at_least, number_in, require_extra

from .config import TrainConfig, load_config

__all__ = ["add_train_parser", "cmd_train"]

# Why a run stopped (trainer.stop_reason), and what extends it; formatted with its config and summary.
_STOPPED = {
    "total_iterations": (
        "its total_iterations = {total_iterations} are done",
        "; extend it with --total-iterations N (more than {iteration})",
    ),
    "max_seconds": (
        "its max_seconds = {max_seconds:g} of training time are used ({seconds:.0f} s)",
        "; extend it with --max-seconds S (more than {seconds:.0f})",
    ),
    "curriculum_end": (
        "its curriculum passed the last milestone (stop_at_curriculum_end)",
        "; go on at the last zeta with --keep-training",
    ),
    "finetune_iterations": (
        "its finetune_iterations = {finetune_iterations} after the last milestone are done",
        "",
    ),
}


def add_train_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("train", help="train a policy with PPO-GAE and the curriculum (needs torch)")
    p.add_argument(
        "--config",
        help="TOML config file, or a shipped config by name (smoke, default, default-curriculum, paper, "
        "ablations/...)",
    )
    p.add_argument("--out", type=Path, help="output directory (default: runs/<config name>)")
    p.add_argument("--resume", type=Path, metavar="DIR", help="continue the run whose checkpoint is in DIR")
    p.add_argument(
        "--init-from",
        type=Path,
        metavar="CHECKPOINT",
        help="start a fresh run from the model weights of CHECKPOINT (a run's checkpoint.pt, "
        "selected/checkpoint.pt or snapshot); recorded in the run, so --resume needs no repeat",
    )
    p.add_argument(
        "--shield",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="fly rollouts through the CBF-QP shield (overrides the config's `shield`)",
    )
    p.add_argument(
        "--total-iterations",
        type=int_at_least(1),
        metavar="N",
        help="overrides the config's total_iterations; with --resume, extends a finished run (the learning "
        "rate's linear anneal then runs over the new total)",
    )
    p.add_argument(
        "--max-seconds",
        type=number_in(0),
        metavar="S",
        help="overrides the config's max_seconds (training seconds of the whole run, 0 = none); with "
        "--resume, extends a run stopped by its budget",
    )
    p.add_argument(
        "--keep-training",
        action="store_true",
        help="with --resume: go on after the curriculum's last milestone (overrides the config's "
        "stop_at_curriculum_end) until total_iterations or Ctrl-C/SIGTERM; a config with "
        "finetune_iterations still ends when its fine-tuning does",
    )
    p.add_argument(
        "--snapshot-every",
        type=int_at_least(0),
        default=0,
        metavar="N",
        help="also keep the training state after every N-th iteration as DIR/snapshots/iter_<i>.pt "
        "(checkpoints to pick the shipped one from on validation episodes; not a hyperparameter; 0 = none)",
    )
    p.add_argument(
        "--rollout-workers",
        type=int_at_least(1),
        metavar="N",
        help="collect each iteration's rollout on N Ray actors, each with its share of the environments "
        "(a local Ray with N CPUs unless --ray is given; needs the scale extra)",
    )
    p.add_argument(
        "--ray",
        nargs="?",
        const="auto",
        metavar="ADDRESS",
        help="with --rollout-workers: run them on the Ray cluster at ADDRESS (without it, the one this "
        "machine belongs to)",
    )
    p.set_defaults(func=cmd_train)
    return p


def _budget_overrides(args: argparse.Namespace) -> dict:
    """The config fields --total-iterations and --max-seconds set."""
    given = {"total_iterations": args.total_iterations, "max_seconds": args.max_seconds}
    return {k: v for k, v in given.items() if v is not None}


def _differences(a: TrainConfig, b: TrainConfig) -> str:
    """``field (a vs b)`` for every field where the configs differ."""
    da, db = a.to_dict(), b.to_dict()
    return ", ".join(f"{k} ({da[k]!r} vs {db[k]!r})" for k in da if da[k] != db[k])


def cmd_train(args: argparse.Namespace) -> None:
    """Run (or resume) training; user errors are ValueErrors, which the main CLI prints.  Every argument,
    the config and the extra are checked before anything is written."""
    require_extra("train", "train", "torch", "safetensors", "tqdm")
    from .trainer import CHECKPOINT, load_checkpoint, run_training

    overrides = _budget_overrides(args)
    if args.resume is not None:
        if args.out is not None and args.out != args.resume:
            raise ValueError("--out and --resume name different directories; a resumed run stays in its own")
        if not (args.resume / CHECKPOINT).exists():
            raise ValueError(f"argument --resume: {args.resume} holds no {CHECKPOINT} to resume from")
        if args.init_from is not None:
            raise ValueError("--init-from starts a fresh run; a resumed run keeps the warm start it recorded")
        if args.shield is not None:
            raise ValueError("--shield applies to a fresh run; a resumed run keeps its stored config")
        stored = TrainConfig.from_dict(load_checkpoint(args.resume / CHECKPOINT)["config"])
        config = dataclasses.replace(stored, **overrides)
        if args.config is not None:
            given = dataclasses.replace(load_config(args.config), init_from=stored.init_from, **overrides)
            if given != config:
                raise ValueError(
                    f"{args.config} differs from the config stored in {args.resume / CHECKPOINT}: "
                    f"{_differences(given, config)}"
                )
        out = args.resume
    else:
        if args.config is None:
            raise ValueError("give --config FILE.toml or a shipped config's name (or --resume DIR)")
        if args.keep_training:
            raise ValueError("--keep-training applies to --resume only")
        config = dataclasses.replace(load_config(args.config), **overrides)
        if args.shield is not None:
            config = dataclasses.replace(config, shield=args.shield)
        if args.init_from is not None:
            if not args.init_from.is_file():
                raise ValueError(f"argument --init-from: {args.init_from}: no such checkpoint file")
            config = dataclasses.replace(config, init_from=str(args.init_from))
        out = args.out if args.out is not None else Path("runs") / Path(args.config).stem
        if (out / CHECKPOINT).exists():
            raise ValueError(
                f"{out} already holds a checkpoint: resume it with --resume {out} or choose --out"
            )
    if config.tensorboard:
        require_extra("train with tensorboard = true", "train", "tensorboard")
    rollouts = contextlib.nullcontext(None)
    if args.ray is not None and args.rollout_workers is None:
        raise ValueError("argument --ray: give --rollout-workers N too")
    if args.rollout_workers is not None:
        require_extra("--rollout-workers", "scale", "ray")
        from .rollout_workers import RolloutPool

        rollouts = RolloutPool(config, args.rollout_workers, args.ray)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"argument --out: cannot create {out} ({exc.strerror})") from None
    with rollouts as pool:
        summary = run_training(
            config,
            out,
            resume=args.resume is not None,
            stop_at_curriculum_end=False if args.keep_training else None,
            snapshot_every=args.snapshot_every,
            rollouts=pool,
        )
    if args.resume is not None and summary["iterations_run"] == 0:
        reason, hint = (
            text.format(**config.to_dict(), **summary) for text in _STOPPED[summary["stopped_by"]]
        )
        print(f"nothing to do: {out} stopped at iteration {summary['iteration']}: {reason}{hint}")
        return
    print(json.dumps({"out": str(out), **summary}, indent=2))
    if summary["interrupted"]:
        print(f"interrupted; continue with: corridor-safe train --resume {out}")
