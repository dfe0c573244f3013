"""Seeded Monte-Carlo evaluation: many episodes of one setting, batched into CorridorEnv environments,
optionally flown through the CBF shield."""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from corridor_safe.core.env import COLLIDED_NCFO, CorridorEnv, EpisodeOutcome
from corridor_safe.core.io import write_json_atomic
from corridor_safe.core.kinematics import integrate, positions_in_step, segment_min_distance
from corridor_safe.core.metrics import summarize
from corridor_safe.shields import BACKUP_STATUSES, STATUSES, BatchShieldResult, correction

from .flight import FlightObservation

__all__ = [
    "episode_seeds",
    "NcfoHits",
    "ncfo_in_step_distances",
    "classify_ncfo_hits",
    "ShieldStats",
    "SafePolicyController",
    "flight_observation",
    "StepRecord",
    "run_batch",
    "run_episodes",
    "BatchStore",
    "evaluate_setting",
    "setting_record",
]

DEADLOCK_SPEED = 0.05  # m/s: a UAV this slow ...
DEADLOCK_STEPS = 20  # ... with the shield intervening this many steps in a row counts as deadlocked
UNAVOIDABLE_STEPS = 3  # a mobile-NCFO hit sensed for fewer steps than this before impact is unavoidable:
# a lateral dodge of 0.45 m from rest at the shield's authority takes ~2.7 s


def episode_seeds(seed: int, episodes: int) -> list[int]:
    """Seed of each episode of a setting: a function of (seed, episode index) only, so an episode is the
    same whatever the batch size."""
    return [int(np.random.SeedSequence([seed, i]).generate_state(1)[0]) for i in range(episodes)]


def _add_fields(self, other) -> None:
    """Add ``other``'s counters into this dataclass of counters, field by field: numbers are added, lists
    of per-episode values concatenated (``other``'s episodes after these), dicts of counts added key by
    key."""
    for name in self.__dataclass_fields__:
        mine, theirs = getattr(self, name), getattr(other, name)
        if isinstance(mine, dict):
            merged = dict(mine)
            for key, count in theirs.items():
                merged[key] = merged.get(key, 0) + count
            setattr(self, name, merged)
        else:
            setattr(self, name, mine + theirs)


@dataclass
class NcfoHits:
    """UAV-NCFO collisions split by the object hit: static, or mobile - unavoidable (sensed for fewer than
    UNAVOIDABLE_STEPS steps before the impact step), fast (faster than v_max) or avoidable (the rest)."""

    static: int = 0
    mobile_avoidable: int = 0
    mobile_unavoidable: int = 0
    mobile_fast: int = 0  # sensed long enough, but faster than v_max

    add = _add_fields

    def as_record(self) -> dict:
        return {
            "collisions_ncfo_static": self.static,
            "collisions_ncfo_mobile_avoidable": self.mobile_avoidable,
            "collisions_ncfo_mobile_unavoidable": self.mobile_unavoidable,
            "collisions_ncfo_mobile_fast": self.mobile_fast,
        }


def ncfo_in_step_distances(
    env: CorridorEnv, pos0, vel0, accel, ncfo_pos0, ncfo_step, e: int, m: int
) -> np.ndarray:
    """Closest approach (m) of UAV ``m`` of environment ``e`` to each NCFO during the step from the state
    before it (global frame), each NCFO moving by its displacement ``ncfo_step`` over the step, as the
    simulator moves it (:meth:`CorridorEnv.ncfo_step_displacement`): the rule that attributes a hit."""
    s = env.scenario
    taus = env.taus
    _, _, a_eff = integrate(pos0[e, m], vel0[e, m], np.asarray(accel[e, m], float), s)
    uav = positions_in_step(pos0[e, m], vel0[e, m], a_eff, taus, s.dt)
    obj = ncfo_pos0[e][:, None, :] + ncfo_step[e][:, None, :] * taus[:, None]
    return segment_min_distance(uav[None] - obj).min(axis=1)


def classify_ncfo_hits(
    env: CorridorEnv, pos0, vel0, accel, ncfo_pos0, ncfo_step, ncfo_vel0, event, first_sensed, hits: NcfoHits
) -> None:
    """Attribute this step's NCFO collisions (``event`` codes, (E, M)) to the NCFO with the smallest in-step
    distance and count each in ``hits``: static; mobile unavoidable (UAV m first sensed NCFO j, at step
    ``first_sensed[e, m, j]``, fewer than UNAVOIDABLE_STEPS steps before impact); mobile fast (sensed long
    enough, but the NCFO flew faster than v_max, so it can run down a UAV); or mobile avoidable (sensed for
    UNAVOIDABLE_STEPS steps or more, at a speed <= v_max).  The state is the step start's (global frame;
    m, m/s, m/s^2)."""
    for e, m in zip(*np.nonzero(event == COLLIDED_NCFO)):
        j = int(np.argmin(ncfo_in_step_distances(env, pos0, vel0, accel, ncfo_pos0, ncfo_step, e, m)))
        if np.linalg.norm(ncfo_vel0[e, j]) == 0.0:
            hits.static += 1
        elif env.t[e] - 1 - first_sensed[e, m, j] < UNAVOIDABLE_STEPS:
            hits.mobile_unavoidable += 1
        elif np.linalg.norm(ncfo_vel0[e, j]) > env.scenario.v_max:
            hits.mobile_fast += 1
        else:
            hits.mobile_avoidable += 1


@dataclass
class ShieldStats:
    """Shield activity over the agent-steps flown (zero when flying without the shield).

    Counters are integers.  A float quantity is kept per episode, in episode order (each episode's sum
    over its own steps and UAVs, a function of the episode alone), and the record sums those exactly
    (``math.fsum``): the record is the same whatever the batch size.  An intervention is an agent-step
    whose command the shield changed by more than INTERVENTION_THRESHOLD (:func:`corridor_safe.shields.
    intervened`).  ``solve_us`` is wall-clock time, not a result.
    """

    agent_steps: int = 0
    interventions: int = 0
    status_steps: dict[str, int] = field(default_factory=dict)  # agent-steps per shield status
    episode_slack_sums: list[float] = field(default_factory=list)  # slack summed over each episode
    episode_correction_sums: list[float] = field(default_factory=list)  # |a_flown - a_nominal| (m/s^2)
    deadlocked_uavs: int = 0
    solve_us: float = 0.0
    # UAVs whose body (not only the centre) reached through a tube wall at some in-step sample, shield or
    # not (StepResult.body_breached)
    body_breached_uavs: int = 0

    add = _add_fields

    def as_record(self) -> dict:
        """The record's shield fields: rates and means are per agent-step flown; ``shield_delta_a_mean``
        is the mean |a_flown - a_nominal| in m/s^2, ``shield_status_share`` the share of agent-steps per
        status (:data:`~corridor_safe.shields.STATUSES`), ``shield_solve_us_mean`` the solver time per
        agent-step the shield did not pass unchanged (status other than nominal), microseconds."""
        steps = max(self.agent_steps, 1)
        backups = sum(self.status_steps.get(name, 0) for name in BACKUP_STATUSES)
        filtered = self.agent_steps - self.status_steps.get("nominal", 0)
        return {
            "shield_interventions": self.interventions,
            "shield_intervention_rate": self.interventions / steps,
            "shield_delta_a_mean": math.fsum(self.episode_correction_sums) / steps,
            "shield_status_share": {name: self.status_steps.get(name, 0) / steps for name in STATUSES},
            "shield_backups": backups,
            "shield_backup_rate": backups / steps,
            "shield_relaxed": self.status_steps.get("relaxed", 0),
            "shield_slack_mean": math.fsum(self.episode_slack_sums) / steps,
            "shield_solve_us_mean": self.solve_us / max(filtered, 1),
            "deadlocks": self.deadlocked_uavs,
            "breaches_body": self.body_breached_uavs,
            "agent_steps": self.agent_steps,
        }


def flight_observation(env: CorridorEnv, e: int, m: int, committed: np.ndarray | None = None):
    """What flight software would hand UAV m of environment e: its state, route and current corridor, and
    every other body in the airspace (flying UAVs flagged cooperative, NCFOs not), unfiltered.
    ``committed`` (M, 3): the steps the UAVs of environment e have committed to so far (NaN rows: not
    decided), passed on for the other UAVs."""
    flying = env.flying[e].copy()
    flying[m] = False
    others = np.flatnonzero(flying)
    obj_pos = np.concatenate([env.pos[e, others], env.ncfo_pos[e]])
    obj_vel = np.concatenate([env.vel[e, others], env.ncfo_vel[e]])
    coop = np.concatenate([np.ones(len(others), bool), np.zeros(env.n_ncfos, bool)])
    obj_committed = None
    if committed is not None:
        obj_committed = np.concatenate([committed[others], np.full((env.n_ncfos, 3), np.nan)])
    return FlightObservation(
        env.pos[e, m],
        env.vel[e, m],
        env.routes[e],
        int(env.corridor[e, m]),
        obj_pos,
        obj_vel,
        coop,
        obj_committed,
    )


class SafePolicyController:
    """Flies every UAV with its own :meth:`corridor_safe.runtime.policy.SafePolicy.act` call on the
    flight-software view (:func:`flight_observation`), as on board: the UAVs of an environment decide in
    index order, each told the steps committed before it (as ``CBFShield.filter_batch`` does).  With a
    shield, returns a BatchShieldResult (the shield ran inside ``act``), so :func:`run_episodes` counts its
    interventions; without, the accelerations.
    ``timings``: a list to which each call appends (objects sensed, encode_us, inference_us, shield_us)."""

    def __init__(self, policy, timings: list | None = None):
        self.policy = policy
        self.timings = timings

    def __call__(self, env: CorridorEnv):
        accel = np.zeros(env.flying.shape + (3,))
        shape = env.flying.shape
        change, backup = np.zeros(shape), np.zeros(shape, bool)
        slack, status = np.zeros(shape), np.full(shape, -1, np.int8)
        solve_us = 0.0
        recorder = getattr(self.policy, "recorder", None)  # a flight log: calls tagged with UAV and step
        committed = np.full(env.flying.shape + (3,), np.nan)
        for e, m in zip(*np.nonzero(env.flying)):
            if recorder is not None:
                recorder.tag(env=int(e), uav=int(m), step=int(env.t[e]))
            action = self.policy.act(flight_observation(env, int(e), int(m), committed[e]))
            accel[e, m], committed[e, m] = action.accel, action.committed
            if action.status in STATUSES:
                status[e, m] = STATUSES.index(action.status)
                backup[e, m] = action.status in BACKUP_STATUSES
            change[e, m], slack[e, m] = correction(action.accel, action.nominal), action.slack
            solve_us += action.solve_us
            if self.timings is not None:
                self.timings.append(
                    (action.objects_sensed, action.encode_us, action.inference_us, action.shield_us)
                )
        if self.policy.shield is None:
            return accel
        return BatchShieldResult(accel, change, backup, slack, status, solve_us)


@dataclass(frozen=True)
class StepRecord:
    """One simulator step of :func:`run_batch`, for its ``on_step`` hook: the state before the step
    (global frame; NCFO displacement over the step as the simulator moves them), the acceleration flown,
    the shield's result for it (None unshielded), the step's incident codes (envs, uavs) and the NCFO hits
    counted so far, this step's included."""

    pos: np.ndarray
    vel: np.ndarray
    accel: np.ndarray
    ncfo_pos: np.ndarray
    ncfo_step: np.ndarray
    ncfo_vel: np.ndarray
    shielded: object
    event: np.ndarray
    hits: NcfoHits


def run_batch(
    make_controller: Callable[[], Callable],
    seeds: list[int],
    shield=None,
    on_step: Callable[[CorridorEnv, StepRecord], None] | None = None,
    **env_kwargs,
) -> tuple[list[EpisodeOutcome], ShieldStats, NcfoHits]:
    """Fly the episodes of ``seeds`` together with a fresh controller; with a ``shield`` (a
    :class:`corridor_safe.shields.CBFShield`) every command is filtered before it is flown.  ``on_step``,
    if given, is called after every step with the environment (state after the step) and a
    :class:`StepRecord` (for diagnostics such as ``lab/scripts/find_static_hits.py``)."""
    stats, hits = ShieldStats(), NcfoHits()
    env = CorridorEnv(num_envs=len(seeds), **env_kwargs)
    env.reset(episode_seeds=seeds)
    controller = make_controller()
    finished: dict[int, EpisodeOutcome] = {}
    stuck = np.zeros(env.flying.shape, np.int64)
    deadlocked = np.zeros(env.flying.shape, bool)
    body_breached = np.zeros(env.flying.shape, bool)
    first_sensed = np.full(env.flying.shape + (env.n_ncfos,), np.iinfo(np.int64).max)
    # Per episode, summed in its own step and UAV order.
    slack_sums, correction_sums = np.zeros(len(seeds)), np.zeros(len(seeds))
    status_steps = np.zeros(len(STATUSES), np.int64)
    while len(finished) < len(seeds):
        accel = controller(env)
        flying = env.flying
        stats.agent_steps += int(flying.sum())
        if isinstance(accel, BatchShieldResult):  # the controller shielded its own commands
            shielded = accel
        else:
            shielded = shield.filter_batch(env.traffic(), accel) if shield is not None else None
        if shielded is not None:
            accel = shielded.accel
            stats.interventions += int(shielded.intervened.sum())
            status_steps += np.bincount(shielded.status[shielded.status >= 0], minlength=len(STATUSES))
            slack_sums += shielded.slack.sum(axis=1)
            correction_sums += shielded.correction.sum(axis=1)
            stats.solve_us += shielded.solve_us
            slow = flying & shielded.intervened & (np.linalg.norm(env.vel, axis=-1) < DEADLOCK_SPEED)
            stuck = np.where(slow, stuck + 1, 0)
            deadlocked |= stuck >= DEADLOCK_STEPS
        sensed = (
            np.linalg.norm(env.pos[:, :, None] - env.ncfo_pos[:, None], axis=-1)
            <= env.scenario.sensing_radius
        )
        first_sensed = np.where(sensed, np.minimum(first_sensed, env.t[:, None, None]), first_sensed)
        before = (
            env.pos.copy(),
            env.vel.copy(),
            env.ncfo_pos.copy(),
            env.ncfo_step_displacement(),
            env.ncfo_vel.copy(),
        )
        result = env.step(accel)
        body_breached |= result.body_breached
        classify_ncfo_hits(env, *before[:2], accel, *before[2:], result.event, first_sensed, hits)
        if on_step is not None:
            on_step(
                env, StepRecord(*before[:2], np.asarray(accel), *before[2:], shielded, result.event, hits)
            )
        for e, outcome in zip(np.flatnonzero(result.episode_done), result.outcomes):
            finished[int(e)] = outcome
    stats.deadlocked_uavs += int(deadlocked.sum())
    stats.body_breached_uavs += int(body_breached.sum())
    stats.episode_slack_sums = slack_sums.tolist()
    stats.episode_correction_sums = correction_sums.tolist()
    stats.status_steps = {name: int(n) for name, n in zip(STATUSES, status_steps)}
    return [finished[e] for e in range(len(seeds))], stats, hits


def run_episodes(
    make_controller: Callable[[], Callable],
    episodes: int,
    seed: int,
    batch: int = 50,
    progress: Callable[[int], None] | None = None,
    shield=None,
    store: BatchStore | None = None,
    **env_kwargs,
) -> tuple[list[EpisodeOutcome], ShieldStats, NcfoHits]:
    """Fly ``episodes`` seeded episodes, ``batch`` at a time (see :func:`run_batch`).  With a ``store``
    each finished batch is saved, and batches already in it are read back instead of flown again: an
    interrupted evaluation resumes with the same result as an uninterrupted one."""
    seeds = episode_seeds(seed, episodes)
    outcomes: list[EpisodeOutcome] = []
    stats, hits = ShieldStats(), NcfoHits()
    for start in range(0, episodes, batch):
        chunk = seeds[start : start + batch]
        done = store.load(start, len(chunk)) if store is not None else None
        if done is None:
            done = run_batch(make_controller, chunk, shield, **env_kwargs)
            if store is not None:
                store.save(start, *done)
        outcomes.extend(done[0])
        stats.add(done[1])
        hits.add(done[2])
        if progress is not None:
            progress(len(chunk))
    return outcomes, stats, hits


class BatchStore:
    """Finished evaluation batches of one setting, one JSON file each in ``directory``, written
    atomically.  ``setting`` (any JSON-able description: controller, path, UAVs, seed, ...) is hashed into
    the file names, so batches of another setting are never mixed in."""

    def __init__(self, directory: str | os.PathLike, setting: dict):
        self.directory = Path(directory)
        self.setting = setting
        self.key = hashlib.sha256(json.dumps(setting, sort_keys=True).encode()).hexdigest()[:16]
        self.loaded = 0  # batches read back instead of flown

    def _file(self, start: int) -> Path:
        return self.directory / f"{self.key}_{start:06d}.json"

    def save(self, start: int, outcomes: list[EpisodeOutcome], stats: ShieldStats, hits: NcfoHits) -> None:
        write_json_atomic(
            self._file(start),
            {
                "setting": self.setting,
                "start": start,
                "stats": asdict(stats),
                "hits": asdict(hits),
                "outcomes": [
                    {
                        "pattern": o.pattern,
                        "status": o.status.tolist(),
                        "travel_time": o.travel_time.tolist(),
                        "path_length": o.path_length.tolist(),
                        "steps": o.steps,
                    }
                    for o in outcomes
                ],
            },
        )

    def load(self, start: int, count: int):
        """(outcomes, stats, hits) of the batch starting at episode ``start``, or None if not stored."""
        f = self._file(start)
        if not f.exists():
            return None
        data = json.loads(f.read_text())
        if data["setting"] != self.setting or len(data["outcomes"]) != count:
            raise ValueError(f"{f}: stored batch does not match this evaluation; delete {self.directory}")
        self.loaded += 1
        outcomes = [
            EpisodeOutcome(
                o["pattern"],
                np.array(o["status"], dtype=np.int8),
                np.array(o["travel_time"]),
                np.array(o["path_length"]),
                int(o["steps"]),
            )
            for o in data["outcomes"]
        ]
        return outcomes, ShieldStats(**data["stats"]), NcfoHits(**data["hits"])

    def clear(self) -> None:
        for f in self.directory.glob(f"{self.key}_*.json"):
            f.unlink()
        with contextlib.suppress(OSError):
            self.directory.rmdir()  # only when no other setting's batches are left in it


def evaluate_setting(
    make_controller,
    path: str,
    uavs: int,
    episodes: int,
    seed: int,
    batch: int = 50,
    progress=None,
    shield=None,
    store: BatchStore | None = None,
    **env_kwargs,
) -> dict:
    outcomes, stats, hits = run_episodes(
        make_controller,
        episodes,
        seed,
        batch,
        progress,
        shield,
        store,
        patterns=(path,),
        num_uavs=uavs,
        **env_kwargs,
    )
    return setting_record(outcomes, stats, hits, path, uavs, seed, shield is not None)


def setting_record(
    outcomes: list[EpisodeOutcome],
    stats: ShieldStats,
    hits: NcfoHits,
    path: str,
    uavs: int,
    seed: int,
    shield: bool,
) -> dict:
    """The record of one setting (what :func:`evaluate_setting` returns) from its episodes' outcomes, in
    episode order, and its summed counters; also used by ``runtime.distributed``."""
    record = summarize(outcomes, path=path, uavs=uavs, seed=seed, shield=shield)
    record.update(hits.as_record())
    record.update(stats.as_record())
    return record
