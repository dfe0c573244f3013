"""Seeded Monte-Carlo evaluation: many episodes of one setting, batched into CorridorEnv environments,
optionally flown through the CBF shield."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .env import CorridorEnv, EpisodeOutcome
from .metrics import summarize

__all__ = ["episode_seeds", "ShieldStats", "run_episodes", "evaluate_setting"]

DEADLOCK_SPEED = 0.05   # m/s: a UAV this slow ...
DEADLOCK_STEPS = 20     # ... with the shield intervening this many steps in a row counts as deadlocked


def episode_seeds(seed: int, episodes: int) -> list[int]:
    """Seed of each episode of a setting: a function of (seed, episode index) only, so an episode is the
    same whatever the batch size."""
    return [int(np.random.SeedSequence([seed, i]).generate_state(1)[0]) for i in range(episodes)]


@dataclass
class ShieldStats:
    """Shield activity summed over the agent-steps flown (zero when flying without the shield)."""

    agent_steps: int = 0
    interventions: int = 0
    backups: int = 0
    relaxed: int = 0
    slack_sum: float = 0.0
    deadlocked_uavs: int = 0
    solve_us: float = 0.0

    def add(self, other: "ShieldStats") -> None:
        for name in self.__dataclass_fields__:
            setattr(self, name, getattr(self, name) + getattr(other, name))

    def as_record(self) -> dict:
        steps = max(self.agent_steps, 1)
        return {"shield_interventions": self.interventions, "shield_intervention_rate": self.interventions / steps,
                "shield_backups": self.backups, "shield_backup_rate": self.backups / steps,
                "shield_relaxed": self.relaxed, "shield_slack_mean": self.slack_sum / steps,
                "deadlocks": self.deadlocked_uavs, "agent_steps": self.agent_steps}


def run_episodes(make_controller: Callable[[], Callable], episodes: int, seed: int, batch: int = 50,
                 progress: Callable[[int], None] | None = None, shield=None,
                 **env_kwargs) -> tuple[list[EpisodeOutcome], ShieldStats]:
    """Fly ``episodes`` seeded episodes, ``batch`` at a time, with a fresh controller per batch; with a
    ``shield`` (a :class:`corridor_safe.shields.CBFShield`) every command is filtered before it is flown."""
    from .shields import STATUSES

    relaxed_code = STATUSES.index("relaxed")
    seeds = episode_seeds(seed, episodes)
    outcomes: list[EpisodeOutcome] = []
    stats = ShieldStats()
    for start in range(0, episodes, batch):
        chunk = seeds[start:start + batch]
        env = CorridorEnv(num_envs=len(chunk), **env_kwargs)
        env.reset(episode_seeds=chunk)
        controller = make_controller()
        finished: dict[int, EpisodeOutcome] = {}
        stuck = np.zeros(env.flying.shape, np.int64)
        deadlocked = np.zeros(env.flying.shape, bool)
        while len(finished) < len(chunk):
            accel = controller(env)
            flying = env.flying
            stats.agent_steps += int(flying.sum())
            if shield is not None:
                shielded = shield.filter_batch(env, accel)
                accel = shielded.accel
                stats.interventions += int(shielded.intervened.sum())
                stats.backups += int(shielded.backup.sum())
                stats.relaxed += int((shielded.status == relaxed_code).sum())
                stats.slack_sum += float(shielded.slack.sum())
                stats.solve_us += shielded.solve_us
                slow = flying & shielded.intervened & (np.linalg.norm(env.vel, axis=-1) < DEADLOCK_SPEED)
                stuck = np.where(slow, stuck + 1, 0)
                deadlocked |= stuck >= DEADLOCK_STEPS
            result = env.step(accel)
            for e, outcome in zip(np.flatnonzero(result.episode_done), result.outcomes):
                finished[int(e)] = outcome
        stats.deadlocked_uavs += int(deadlocked.sum())
        outcomes.extend(finished[e] for e in range(len(chunk)))
        if progress is not None:
            progress(len(chunk))
    return outcomes, stats


def evaluate_setting(make_controller, path: str, uavs: int, episodes: int, seed: int, batch: int = 50,
                     progress=None, shield=None, **env_kwargs) -> dict:
    outcomes, stats = run_episodes(make_controller, episodes, seed, batch, progress, shield, patterns=(path,),
                                   num_uavs=uavs, **env_kwargs)
    record = summarize(outcomes, path=path, uavs=uavs, seed=seed, shield=shield is not None)
    record.update(stats.as_record())
    return record
