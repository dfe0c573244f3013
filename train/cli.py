"""``corridor-safe train``: the subcommand the main CLI mounts with :func:`add_train_parser`.

    corridor-safe train --config configs/default.toml [--out DIR] [--init-from CHECKPOINT]
    corridor-safe train --resume DIR [--config configs/default.toml] [--keep-training] [--snapshot-every N]

A fresh run refuses a directory that already holds a checkpoint; ``--init-from CHECKPOINT`` starts it from
the model weights of another run's checkpoint (or snapshot), and the run's stored config records that
path.  ``--resume DIR`` continues the run in DIR with the config stored in its checkpoint, warm start
included (``--config``, if also given, must match it apart from that warm start).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from .config import TrainConfig, load_config

__all__ = ["add_train_parser", "cmd_train"]


def add_train_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("train", help="train a policy with PPO-GAE and the curriculum (needs torch)")
    p.add_argument("--config", type=Path, help="TOML config (configs/smoke.toml, default.toml, paper.toml)")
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
        "--keep-training",
        action="store_true",
        help="with --resume: go on after the curriculum's last milestone (overrides the config's "
        "stop_at_curriculum_end) until total_iterations or Ctrl-C/SIGTERM; a config with "
        "finetune_iterations still ends when its fine-tuning does",
    )
    p.add_argument(
        "--snapshot-every",
        type=int,
        default=0,
        metavar="N",
        help="also keep the training state after every N-th iteration as DIR/snapshots/iter_<i>.pt "
        "(checkpoints to pick the shipped one from on validation episodes; not a hyperparameter)",
    )
    p.set_defaults(func=cmd_train)
    return p


def cmd_train(args: argparse.Namespace) -> None:
    """Run (or resume) training; user errors are ValueErrors, which the main CLI prints."""
    from .trainer import CHECKPOINT, load_checkpoint, run_training

    if args.resume is not None:
        if args.out is not None and args.out != args.resume:
            raise ValueError("--out and --resume name different directories; a resumed run stays in its own")
        if not (args.resume / CHECKPOINT).exists():
            raise ValueError(f"{args.resume} holds no {CHECKPOINT} to resume from")
        if args.init_from is not None:
            raise ValueError("--init-from starts a fresh run; a resumed run keeps the warm start it recorded")
        config = TrainConfig.from_dict(load_checkpoint(args.resume / CHECKPOINT)["config"])
        if args.config is not None and load_config(args.config) != dataclasses.replace(config, init_from=""):
            raise ValueError(f"{args.config} differs from the config stored in {args.resume / CHECKPOINT}")
        out = args.resume
    else:
        if args.config is None:
            raise ValueError("give --config FILE.toml (or --resume DIR)")
        if args.keep_training:
            raise ValueError("--keep-training applies to --resume only")
        config = load_config(args.config)
        if args.shield is not None:
            config = dataclasses.replace(config, shield=args.shield)
        if args.init_from is not None:
            if not args.init_from.is_file():
                raise ValueError(f"--init-from {args.init_from}: no such checkpoint file")
            config = dataclasses.replace(config, init_from=str(args.init_from))
        out = args.out if args.out is not None else Path("runs") / args.config.stem
        if (out / CHECKPOINT).exists():
            raise ValueError(
                f"{out} already holds a checkpoint: resume it with --resume {out} or choose --out"
            )
    if args.snapshot_every < 0:
        raise ValueError("--snapshot-every must be a positive number of iterations (or 0: none)")
    summary = run_training(
        config,
        out,
        resume=args.resume is not None,
        stop_at_curriculum_end=False if args.keep_training else None,
        snapshot_every=args.snapshot_every,
    )
    print(json.dumps({"out": str(out), **summary}, indent=2))
    if summary["interrupted"]:
        print(f"interrupted; continue with: corridor-safe train --resume {out}")
