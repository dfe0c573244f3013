"""Evaluation batches as Ray tasks: a local pool of worker processes or a Ray cluster flies the batches of
a setting, and the driver merges them into the record a serial run (:func:`.evaluation.evaluate_setting`)
returns.

Each task receives a :class:`BatchRecipe` (how to build a controller factory and a shield, and the
simulator's keyword arguments) and the seeds of its episodes, and builds its own simulator, controller and
shield; nothing heavier is pickled per task.  Episode i is seeded from (seed, i) alone
(:func:`.evaluation.episode_seeds`), and batches are merged in episode order.  A task whose worker process
dies is retried (``BATCH_RETRIES``); finished batches go to the :class:`.evaluation.BatchStore` as they
arrive, so an interrupted run resumes.  Ray (the ``scale`` extra) is imported only when a pool is opened.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from corridor_safe.core.arguments import int_at_least, require_extra
from corridor_safe.core.env import EpisodeOutcome

from .evaluation import BatchStore, NcfoHits, ShieldStats, episode_seeds, run_batch, setting_record

__all__ = [
    "BATCH_RETRIES",
    "BatchRecipe",
    "RayPool",
    "RaySession",
    "SettingRun",
    "setting_run",
    "add_distributed_args",
    "pool_from_args",
]

BATCH_RETRIES = 3  # times a batch is flown again after its worker process died
_HANDLED_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@dataclass(frozen=True)
class BatchRecipe:
    """What a Ray task builds to fly a batch.  ``build_controllers()`` returns a zero-argument controller
    factory (as :func:`.evaluation.run_batch` takes); ``make_shield()`` returns a shield
    (:class:`corridor_safe.shields.CBFShield` or a ``functools.partial`` of it), None flies unshielded.
    Both are pickled by reference, so they must be module-level callables or partials of them.
    ``env_kwargs`` go to :class:`corridor_safe.core.env.CorridorEnv`."""

    build_controllers: Callable[[], Callable[[], Callable]]
    make_shield: Callable[[], object] | None = None
    env_kwargs: dict = field(default_factory=dict)


@dataclass
class SettingRun:
    """One setting for :meth:`RayPool.run_settings`: its recipe, episodes and seed, its batch size, a
    progress callback (called with each finished batch's episode count) and its batch store."""

    recipe: BatchRecipe
    episodes: int
    seed: int
    batch: int = 50
    progress: Callable[[int], None] | None = None
    store: BatchStore | None = None


def _merged(batches: dict[int, tuple]) -> tuple[list[EpisodeOutcome], ShieldStats, NcfoHits]:
    """Batches keyed by their first episode, merged in episode order."""
    outcomes: list[EpisodeOutcome] = []
    stats, hits = ShieldStats(), NcfoHits()
    for start in sorted(batches):
        outcomes.extend(batches[start][0])
        stats.add(batches[start][1])
        hits.add(batches[start][2])
    return outcomes, stats, hits


def setting_run(
    build_controllers: Callable[[], Callable[[], Callable]],
    path: str,
    uavs: int,
    episodes: int,
    seed: int,
    batch: int = 50,
    progress: Callable[[int], None] | None = None,
    make_shield: Callable[[], object] | None = None,
    store: BatchStore | None = None,
    **env_kwargs,
) -> tuple[SettingRun, tuple]:
    """One setting for :meth:`RayPool.evaluate_settings`: the arguments of
    :func:`.evaluation.evaluate_setting`, with the controller factory and the shield as recipes.  Returns
    its :class:`SettingRun` and the (path, UAVs, seed, shield flag) its record names."""
    recipe = BatchRecipe(build_controllers, make_shield, dict(env_kwargs, patterns=(path,), num_uavs=uavs))
    return SettingRun(recipe, episodes, seed, batch, progress, store), (
        path,
        uavs,
        seed,
        make_shield is not None,
    )


def fly_batch(recipe: BatchRecipe, seeds: list[int]) -> tuple[list[EpisodeOutcome], ShieldStats, NcfoHits]:
    """The body of one Ray task: build the controller factory and the shield, fly ``seeds`` together."""
    shield = recipe.make_shield() if recipe.make_shield is not None else None
    return run_batch(recipe.build_controllers(), seeds, shield, **recipe.env_kwargs)


class RaySession:
    """A Ray session used as a context manager: ``workers`` starts a local Ray with that many CPUs;
    otherwise ``address`` joins a running cluster ("auto": the one this machine belongs to or
    RAY_ADDRESS).  Ray's log lines stay off stdout (workers' output is not forwarded, the driver logs
    warnings and worse to stderr), and the process's SIGINT/SIGTERM handlers are restored after shutdown.
    ``ray``: the ray module while the session is open; ``startup_s``: seconds ``ray.init`` took."""

    def __init__(self, workers: int | None = None, address: str | None = None):
        if (workers is None) == (address is None):
            raise ValueError(f"{type(self).__name__} takes either a local worker count or a cluster address")
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers, self.address = workers, address
        self.startup_s: float | None = None
        self.ray = None
        self._handlers: dict = {}

    def __enter__(self):
        try:
            import ray
        except ImportError as exc:
            raise ImportError(
                f"Ray needs the scale extra: pip install 'corridor-safe[scale]' ({exc})"
            ) from None
        self._handlers = {s: signal.getsignal(s) for s in _HANDLED_SIGNALS}
        t0 = time.perf_counter()
        ray.init(
            address="local" if self.workers is not None else self.address,
            num_cpus=self.workers,
            include_dashboard=False,
            log_to_driver=False,
            logging_level=logging.WARNING,
        )
        self.startup_s = time.perf_counter() - t0
        self.ray = ray
        return self

    def __exit__(self, *exc_info) -> None:
        self.ray.shutdown()
        for s, handler in self._handlers.items():
            signal.signal(s, handler)
        self.ray = None


class RayPool(RaySession):
    """A :class:`RaySession` that flies evaluation batches, one batch per CPU at a time."""

    def __enter__(self) -> RayPool:
        super().__enter__()
        self._fly = self.ray.remote(max_retries=BATCH_RETRIES)(fly_batch)
        return self

    def run_episodes(
        self,
        recipe: BatchRecipe,
        episodes: int,
        seed: int,
        batch: int = 50,
        progress: Callable[[int], None] | None = None,
        store: BatchStore | None = None,
    ) -> tuple[list[EpisodeOutcome], ShieldStats, NcfoHits]:
        """:func:`.evaluation.run_episodes` on the pool: the same episodes in the same batches, stored
        batches read back, the others flown as Ray tasks and saved to ``store`` as each finishes;
        ``progress`` is called with each finished batch's episode count.  On an exception (Ctrl-C
        included) the batches still in flight are cancelled."""
        return self.run_settings([SettingRun(recipe, episodes, seed, batch, progress, store)])[0]

    def run_settings(
        self,
        runs: list[SettingRun],
        on_done: Callable[[int, tuple[list[EpisodeOutcome], ShieldStats, NcfoHits]], None] | None = None,
    ) -> list[tuple[list[EpisodeOutcome], ShieldStats, NcfoHits]]:
        """:meth:`run_episodes` for several settings at once: the batches of every setting are in flight
        together, so a grid of small settings keeps every worker busy.  ``on_done(i, result)`` is called as
        soon as setting ``i`` has all its batches (stored ones included); results come back in ``runs``
        order, each merged in episode order."""
        if self.ray is None:
            raise RuntimeError("RayPool.run_settings outside its 'with' block")
        finished: list[dict[int, tuple]] = [{} for _ in runs]
        waiting = [0] * len(runs)
        in_flight: dict = {}

        def record(i: int, start: int, done: tuple) -> None:
            finished[i][start] = done
            if runs[i].progress is not None:
                runs[i].progress(len(done[0]))

        def complete(i: int) -> None:
            if on_done is not None:
                on_done(i, _merged(finished[i]))

        try:
            for i, run in enumerate(runs):
                seeds = episode_seeds(run.seed, run.episodes)
                for start in range(0, run.episodes, run.batch):
                    chunk = seeds[start : start + run.batch]
                    done = run.store.load(start, len(chunk)) if run.store is not None else None
                    if done is None:
                        in_flight[self._fly.remote(run.recipe, chunk)] = (i, start)
                        waiting[i] += 1
                    else:
                        record(i, start, done)
                if waiting[i] == 0:
                    complete(i)
            while in_flight:
                [ref], _ = self.ray.wait(list(in_flight), num_returns=1)
                i, start = in_flight.pop(ref)
                done = self.ray.get(ref)
                if runs[i].store is not None:
                    runs[i].store.save(start, *done)
                record(i, start, done)
                waiting[i] -= 1
                if waiting[i] == 0:
                    complete(i)
        finally:
            for ref in in_flight:
                self.ray.cancel(ref, force=True)
        return [_merged(f) for f in finished]

    def evaluate_setting(self, *args, **kwargs) -> dict:
        """:func:`.evaluation.evaluate_setting` on the pool: the same record, the controller factory and
        the shield built in each task (see :class:`BatchRecipe`); arguments as :func:`setting_run`."""
        return self._evaluate([setting_run(*args, **kwargs)])[0]

    def evaluate_settings(
        self, settings: list[dict], on_record: Callable[[int, dict], None] | None = None
    ) -> list[dict]:
        """:meth:`evaluate_setting` for several settings (each a dict of :func:`setting_run`'s keyword
        arguments), all their batches in flight together; ``on_record(i, record)`` is called as setting
        ``i`` completes."""
        return self._evaluate([setting_run(**s) for s in settings], on_record)

    def _evaluate(self, settings: list[tuple[SettingRun, tuple]], on_record=None) -> list[dict]:
        out: dict[int, dict] = {}

        def done(i: int, result: tuple) -> None:
            out[i] = setting_record(*result, *settings[i][1])
            if on_record is not None:
                on_record(i, out[i])

        self.run_settings([run for run, _ in settings], done)
        return [out[i] for i in range(len(settings))]


def add_distributed_args(parser: argparse.ArgumentParser) -> None:
    """``--workers N`` and ``--ray [ADDRESS]`` (mutually exclusive) on an evaluation command."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--workers",
        type=int_at_least(1),
        metavar="N",
        help="fly the batches on a local Ray pool of N worker processes (needs the scale extra)",
    )
    group.add_argument(
        "--ray",
        nargs="?",
        const="auto",
        metavar="ADDRESS",
        help="fly the batches on a running Ray cluster: ADDRESS, or without it the one this machine "
        "belongs to (RAY_ADDRESS or 'ray start'); every node needs corridor-safe installed and a "
        "controller file at the same path; needs the scale extra",
    )


def pool_from_args(args: argparse.Namespace) -> contextlib.AbstractContextManager[RayPool | None]:
    """A context manager yielding the pool ``--workers``/``--ray`` ask for, or None for a serial run.
    Raises ValueError when they are given without Ray installed."""
    if args.workers is None and args.ray is None:
        return contextlib.nullcontext(None)
    require_extra("--workers and --ray", "scale", "ray")
    return RayPool(workers=args.workers, address=args.ray)
