"""The training loop: BC warm start, PPO iterations under the curriculum, checkpoints, logs, resume.

Output directory layout:

* ``checkpoint.pt``: everything needed to continue exactly, in one atomically written file (a plain dict of
  tensors and primitives, read back with ``torch.load(weights_only=True)``): model and optimizer state,
  torch and numpy RNG states, curriculum state, iteration, agent steps, training seconds, the config and
  ``OBS_SPEC_VERSION``.  Written every ``checkpoint_every`` iterations, at the end, and on SIGINT/SIGTERM
  (then holding the state at the start of the interrupted iteration, so nothing half-done is saved; a
  signal during the behaviour-cloning warm start, before the first iteration, just stops the process).
* ``model.safetensors`` + ``config.json``: the weights for export/runtime, with family, config and
  ``OBS_SPEC_VERSION`` in the safetensors metadata and in the JSON beside it.  The config records the warm
  start (``init_from``, from ``corridor-safe train --init-from``), so a resumed run and an export find it.
* ``progress.jsonl``: one record per iteration (iteration, agent steps, seconds, zeta, arrival rate, ...).
* ``tb/``: TensorBoard scalars.
* ``snapshots/iter_<i>.pt`` (with ``snapshot_every``): the weights, curriculum state and counters after
  every N-th iteration, kept (a checkpoint without the optimizer and RNG states: exportable, not resumable).

Resuming restores every RNG stream, and an iteration's episodes depend only on (seed, iteration), so k
iterations + resume + j iterations give the same parameters as k + j iterations in one run.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import pickle
import signal
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import save_file

from corridor_safe.core.env import ARRIVED
from corridor_safe.core.io import atomic_path, write_json_atomic
from corridor_safe.core.observation import OBS_SPEC_VERSION

from .config import TrainConfig
from .models import make_model, parameter_count
from .ppo import (
    Curriculum,
    behaviour_cloning,
    collect_rollout,
    iteration_seed,
    make_env,
    make_optimizer,
    ppo_update,
    set_learning_rate,
)

__all__ = [
    "run_training",
    "stop_reason",
    "load_checkpoint",
    "CHECKPOINT",
    "EXTENDABLE",
    "TrainingInterrupted",
]

CHECKPOINT = "checkpoint.pt"
CHECKPOINT_FORMAT = 1
EXTENDABLE = ("total_iterations", "max_seconds")  # config fields a resumed run may change (extend it)


class TrainingInterrupted(Exception):
    """Raised inside the training loop by SIGINT or SIGTERM."""


@contextmanager
def _interruptible():
    """Turn SIGINT and SIGTERM into TrainingInterrupted while training (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise TrainingInterrupted(signal.Signals(signum).name)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def load_checkpoint(path: str | Path) -> dict:
    """Read a checkpoint written by :func:`run_training` (tensors and primitives only)."""
    try:
        state = torch.load(Path(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ValueError(f"{path}: no such checkpoint file") from None
    except pickle.UnpicklingError:  # not a torch.save file, or one holding more than tensors and primitives
        raise ValueError(f"{path}: not a checkpoint written by corridor-safe train") from None
    except (RuntimeError, EOFError, OSError) as exc:  # a truncated or damaged torch.save archive
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"{path}: not a checkpoint written by corridor-safe train ({reason})") from None
    checkpoint_format = state.get("format") if isinstance(state, dict) else None
    if checkpoint_format != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: unknown checkpoint format {checkpoint_format!r}")
    if state["obs_spec_version"] != OBS_SPEC_VERSION:
        raise ValueError(
            f"{path}: observation spec version {state['obs_spec_version']} != current "
            f"{OBS_SPEC_VERSION}; the policy was trained on a different observation"
        )
    return state


def _warm_start(model, path: str) -> None:
    """Load the model weights of the checkpoint at ``path`` (a run's checkpoint.pt or a snapshot)."""
    init = load_checkpoint(path)
    try:
        model.load_state_dict(init["model"])
    except RuntimeError as exc:
        raise ValueError(f"warm start {path}: its weights do not fit this config's model ({exc})") from None
    print(
        f"warm start: model weights of {path} (iteration {init['iteration']}, "
        f"{init['agent_steps']} agent-steps)",
        file=sys.stderr,
    )


_RESUME_ONLY = ("optimizer", "torch_rng", "numpy_rng")  # checkpoint entries a snapshot leaves out


def _capture(model, optimizer, rng, curriculum, counters) -> dict:
    """The complete training state at an iteration boundary, as an in-memory copy."""
    return {
        "format": CHECKPOINT_FORMAT,
        "obs_spec_version": OBS_SPEC_VERSION,
        "model": {k: v.detach().clone() for k, v in model.state_dict().items()},
        "optimizer": copy.deepcopy(optimizer.state_dict()),
        "torch_rng": torch.get_rng_state(),
        "numpy_rng": json.dumps(rng.bit_generator.state),
        "curriculum": curriculum.state_dict(),
        **counters,
    }


def _save_state(path: Path, state: dict, config: TrainConfig) -> None:
    """``state`` with the config beside it, written atomically to ``path`` (read by
    :func:`load_checkpoint`)."""
    with atomic_path(path) as tmp:
        torch.save(dict(state, config=config.to_dict()), tmp)


def _write_snapshot(out: Path, state: dict, config: TrainConfig) -> None:
    """``snapshots/iter_<i>.pt``: :func:`_save_state` of ``state`` less its resume-only entries."""
    (out / "snapshots").mkdir(exist_ok=True)
    _save_state(
        out / "snapshots" / f"iter_{state['iteration']}.pt",
        {k: v for k, v in state.items() if k not in _RESUME_ONLY},
        config,
    )


def _write(out: Path, state: dict, config: TrainConfig) -> None:
    _save_state(out / CHECKPOINT, state, config)
    meta = {
        "model": config.model,
        "obs_spec_version": str(OBS_SPEC_VERSION),
        "iteration": str(state["iteration"]),
        "config": json.dumps(config.to_dict()),
    }
    with atomic_path(out / "model.safetensors") as tmp:
        save_file({k: v.contiguous() for k, v in state["model"].items()}, str(tmp), metadata=meta)
    write_json_atomic(
        out / "config.json",
        {"obs_spec_version": OBS_SPEC_VERSION, "iteration": state["iteration"], "config": config.to_dict()},
    )


def _progress_bar(total: int, initial: int):
    """Iterations on stderr, only when it is a terminal; the line is erased on close."""
    from tqdm import tqdm

    return tqdm(
        total=total,
        initial=initial,
        unit="it",
        file=sys.stderr,
        dynamic_ncols=True,
        leave=False,
        disable=not sys.stderr.isatty(),
    )


def curriculum_done(
    config: TrainConfig, curriculum: Curriculum, iterations_done: int, stop_at_end: bool
) -> bool:
    """Whether the run ends here: with fine-tuning, once its iterations after the last milestone are done;
    otherwise at the milestone itself if ``stop_at_end``."""
    if not curriculum.finished:
        return False
    if config.finetune_iterations and curriculum.finished_at is not None:
        return iterations_done >= curriculum.finished_at + config.finetune_iterations
    return stop_at_end


def stop_reason(config: TrainConfig, curriculum: Curriculum, counters: dict, stop_at_end: bool) -> str | None:
    """Why the run ends at this iteration boundary, or None while it goes on: ``"total_iterations"``,
    ``"finetune_iterations"`` (done after the curriculum's last milestone), ``"curriculum_end"`` (the last
    milestone, with ``stop_at_curriculum_end``) or ``"max_seconds"`` (training seconds used up)."""
    if counters["iteration"] >= config.total_iterations:
        return "total_iterations"
    if curriculum_done(config, curriculum, counters["iteration"], stop_at_end):
        finetuned = config.finetune_iterations and curriculum.finished_at is not None
        return "finetune_iterations" if finetuned else "curriculum_end"
    if config.max_seconds and counters["seconds"] >= config.max_seconds:
        return "max_seconds"
    return None


def run_training(
    config: TrainConfig,
    out_dir: str | Path,
    resume: bool = False,
    max_iterations: int | None = None,
    stop_at_curriculum_end: bool | None = None,
    snapshot_every: int = 0,
    rollouts=None,
) -> dict:
    """Train ``config.model`` into ``out_dir``; with ``resume``, continue from ``out_dir/checkpoint.pt``.

    ``max_iterations`` bounds the iterations run by this call (the run can be resumed later);
    ``stop_at_curriculum_end`` (None: the config's) False keeps training at zeta_max after the last
    milestone (``--keep-training``; the config, and so the checkpoint, are unchanged); ``snapshot_every``
    > 0 keeps a copy of the state after every N-th iteration under ``snapshots/``; ``rollouts`` (an open
    :class:`.rollout_workers.RolloutPool`) collects each iteration's rollout on Ray workers instead of in
    this process.  A resumed run may raise the fields in :data:`EXTENDABLE` above those it was stopped by
    (the learning rate's linear anneal then runs over the new ``total_iterations``); a resumed run with
    nothing left to do returns at once, having written nothing.  Returns a summary: iteration,
    agent_steps, seconds, zeta, arrival_rate, curriculum_finished, interrupted, iterations_run (by this
    call) and stopped_by (:func:`stop_reason`, ``"max_iterations"``, ``"interrupted"``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stop_at_end = config.stop_at_curriculum_end if stop_at_curriculum_end is None else stop_at_curriculum_end
    torch.set_num_threads(config.num_threads)
    torch.manual_seed(config.seed)  # the initial weights; a resumed run restores its RNG state below
    model = make_model(config.model, config)
    optimizer = make_optimizer(model, config)
    curriculum = Curriculum(config)
    if resume:
        state = load_checkpoint(out / CHECKPOINT)
        stored = TrainConfig.from_dict(state["config"])
        if dataclasses.replace(stored, **{f: getattr(config, f) for f in EXTENDABLE}) != config:
            raise ValueError(f"{out / CHECKPOINT} was written with a different config")
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        rng = np.random.default_rng()
        rng.bit_generator.state = json.loads(state["numpy_rng"])
        curriculum.load_state_dict(state["curriculum"])
        counters = {k: state[k] for k in ("iteration", "agent_steps", "seconds")}
        finished = stop_reason(config, curriculum, counters, stop_at_end)
        if finished is not None:
            return _summary(counters, curriculum, iterations_run=0, stopped_by=finished)
    else:
        rng = np.random.default_rng(config.seed)
        counters = {"iteration": 0, "agent_steps": 0, "seconds": 0.0}
        if config.init_from:
            _warm_start(model, config.init_from)
        if config.bc_steps:
            t0 = time.perf_counter()
            bc = behaviour_cloning(model, config, rng)
            counters["seconds"] += time.perf_counter() - t0
            print(
                f"behaviour cloning: {config.bc_steps} steps on {int(bc['bc_transitions'])} scripted "
                f"transitions, final NLL {bc['bc_nll']:.3f}",
                file=sys.stderr,
            )

    progress_path = out / "progress.jsonl"
    history = progress_path.read_text().splitlines() if resume and progress_path.exists() else []
    history = [line for line in history if json.loads(line)["iteration"] <= counters["iteration"]]
    progress_path.write_text("".join(line + "\n" for line in history))

    writer = None
    if config.tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        # Scalars are indexed by agent steps; purging drops what an interrupted run logged after its
        # checkpoint.
        writer = SummaryWriter(str(out / "tb"), purge_step=counters["agent_steps"] + 1 if resume else None)
        writer.add_text("config", json.dumps(config.to_dict(), indent=1), counters["agent_steps"])
        writer.add_scalar("model/parameters", parameter_count(model), 0)
    env = make_env(config, curriculum.zeta) if rollouts is None else None
    shield = None
    if config.shield and rollouts is None:
        from corridor_safe.shields import CBFShield

        shield = CBFShield()
    bar = _progress_bar(config.total_iterations, counters["iteration"])
    first = counters["iteration"]
    written = first if resume else None  # iteration whose state is on disk
    snapshot = _capture(model, optimizer, rng, curriculum, counters)
    try:
        with _interruptible():
            while (stopped_by := stop_reason(config, curriculum, counters, stop_at_end)) is None:
                if max_iterations is not None and counters["iteration"] - first >= max_iterations:
                    stopped_by = "max_iterations"
                    break
                it = counters["iteration"]
                t0 = time.perf_counter()
                lr_frac = set_learning_rate(optimizer, config, it, curriculum.finished_at)
                zeta_used = curriculum.zeta  # applies to the episodes generated from now on
                if rollouts is None:
                    env.zeta = zeta_used
                    rollout = collect_rollout(model, env, config, iteration_seed(config, it), shield)
                else:
                    rollout = rollouts.collect(model, zeta_used, it)
                losses = ppo_update(model, optimizer, rollout, config, rng)
                curriculum.record(rollout.outcomes)
                curriculum.advance(it + 1)
                dt = time.perf_counter() - t0
                n = len(rollout.actions)
                counters = {
                    "iteration": it + 1,
                    "agent_steps": counters["agent_steps"] + n,
                    "seconds": counters["seconds"] + dt,
                }
                record = _log(writer, bar, counters, rollout, losses, curriculum, zeta_used, lr_frac, n / dt)
                with progress_path.open("a") as f:
                    f.write(json.dumps(record) + "\n")
                snapshot = _capture(model, optimizer, rng, curriculum, counters)
                if counters["iteration"] % config.checkpoint_every == 0:
                    _write(out, snapshot, config)
                    written = counters["iteration"]
                if snapshot_every and counters["iteration"] % snapshot_every == 0:
                    _write_snapshot(out, snapshot, config)
    except TrainingInterrupted as exc:
        stopped_by = "interrupted"
        bar.close()  # erase the progress line first
        print(
            f"{exc}: saving the state after iteration {snapshot['iteration']} to {out / CHECKPOINT}",
            file=sys.stderr,
        )
    except Exception:
        if written != snapshot["iteration"]:
            _write(out, snapshot, config)  # the last finished iteration, to resume from
        raise
    finally:
        bar.close()
        if writer is not None:
            writer.close()
    if written != snapshot["iteration"]:
        _write(out, snapshot, config)
    curriculum.load_state_dict(snapshot["curriculum"])  # an interrupted iteration may have touched it
    return _summary(snapshot, curriculum, snapshot["iteration"] - first, stopped_by)


def _summary(counters: dict, curriculum: Curriculum, iterations_run: int, stopped_by: str) -> dict:
    """What :func:`run_training` returns (see there)."""
    return {
        "iteration": counters["iteration"],
        "agent_steps": counters["agent_steps"],
        "seconds": counters["seconds"],
        "zeta": curriculum.zeta,
        "arrival_rate": curriculum.arrival_rate,
        "curriculum_finished": curriculum.finished,
        "interrupted": stopped_by == "interrupted",
        "iterations_run": iterations_run,
        "stopped_by": stopped_by,
    }


def _log(
    writer,
    bar,
    counters: dict,
    rollout,
    losses: dict,
    curriculum: Curriculum,
    zeta: float,
    lr_frac: float,
    steps_per_s: float,
) -> dict:
    """One iteration's scalars to TensorBoard, the progress bar and the returned progress record."""
    ep_arrival = [float(np.mean(o.status == ARRIVED)) for o in rollout.outcomes]
    record = {
        "iteration": counters["iteration"],
        "agent_steps": counters["agent_steps"],
        "seconds": round(counters["seconds"], 3),
        "zeta": zeta,
        "next_zeta": curriculum.zeta,
        "curriculum_finished": curriculum.finished,
        "episodes": len(rollout.outcomes),
        "arrival_rate": float(np.mean(ep_arrival)) if ep_arrival else None,
        "window_arrival_rate": curriculum.arrival_rate,
        "uav_return": float(np.mean(rollout.uav_returns)) if rollout.uav_returns else None,
        "agent_steps_per_s": round(steps_per_s, 1),
        "rollout_seconds": round(rollout.seconds, 3),
        "env_steps": rollout.env_steps,
        "lr_fraction": lr_frac,
        **{k: round(v, 6) for k, v in losses.items()},
    }
    if writer is not None:
        step = counters["agent_steps"]
        for k, v in record.items():
            if k not in ("iteration", "agent_steps") and isinstance(v, (int, float)) and v is not None:
                writer.add_scalar(f"train/{k}", float(v), step)
    bar.set_postfix(
        zeta=zeta,
        arrival=f"{record['window_arrival_rate'] or 0:.2f}",
        ret=f"{record['uav_return'] or 0:.1f}",
        steps_s=f"{steps_per_s:.0f}",
        refresh=False,
    )
    bar.update(1)
    return record
