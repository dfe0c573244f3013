"""Seeded Monte-Carlo evaluation: many episodes of one setting, batched into CorridorEnv environments."""

from __future__ import annotations

from typing import Callable

import numpy as np

from .env import CorridorEnv, EpisodeOutcome
from .metrics import summarize

__all__ = ["episode_seeds", "run_episodes", "evaluate_setting"]


def episode_seeds(seed: int, episodes: int) -> list[int]:
    """Seed of each episode of a setting: a function of (seed, episode index) only, so an episode is the
    same whatever the batch size."""
    return [int(np.random.SeedSequence([seed, i]).generate_state(1)[0]) for i in range(episodes)]


def run_episodes(make_controller: Callable[[], Callable], episodes: int, seed: int, batch: int = 50,
                 progress: Callable[[int], None] | None = None, **env_kwargs) -> list[EpisodeOutcome]:
    """Fly ``episodes`` seeded episodes, ``batch`` at a time, with a fresh controller per batch."""
    seeds = episode_seeds(seed, episodes)
    outcomes: list[EpisodeOutcome] = []
    for start in range(0, episodes, batch):
        chunk = seeds[start:start + batch]
        env = CorridorEnv(num_envs=len(chunk), **env_kwargs)
        env.reset(episode_seeds=chunk)
        controller = make_controller()
        finished: dict[int, EpisodeOutcome] = {}
        while len(finished) < len(chunk):
            result = env.step(controller(env))
            for e in np.flatnonzero(result.episode_done):
                if e not in finished:
                    finished[int(e)] = env._outcome(int(e))
        outcomes.extend(finished[e] for e in range(len(chunk)))
        if progress is not None:
            progress(len(chunk))
    return outcomes


def evaluate_setting(make_controller, path: str, uavs: int, episodes: int, seed: int, batch: int = 50,
                     progress=None, **env_kwargs) -> dict:
    outcomes = run_episodes(make_controller, episodes, seed, batch, progress, patterns=(path,),
                            num_uavs=uavs, **env_kwargs)
    return summarize(outcomes, path=path, uavs=uavs, seed=seed)
