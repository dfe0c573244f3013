"""PettingZoo ``ParallelEnv`` facade over one environment of the batched core :class:`CorridorEnv`.

Agents are ``"uav_0" ... "uav_{M-1}"``, one per UAV slot.  Per agent:

* observation: a ``gymnasium.spaces.Dict`` with the encoder's fields (see
  :mod:`corridor_safe.core.observation`; local frame of the UAV's current corridor, scaled to O(1),
  float32) and the masks as int8;
  ``objects`` always has ``K = (M - 1) + number of NCFOs`` rows (every other body), padding rows zero.
* action: the paper's Beta-domain action ``u`` in ``[0, 1]^3`` (Eq. 12), mapped to a local-frame
  acceleration (m/s^2, norm <= a_max) by :func:`policy_action_to_local_accel` and rotated into the
  global frame with :meth:`CorridorEnv.local_to_global`.  Values outside ``[0, 1]`` are clipped.

Seeding: ``reset(seed=s)`` gives the same episode as ``CorridorEnv(num_envs=1).reset(seed=s)``; a later
``reset()`` without a seed draws the next episode from a ``SeedSequence`` stream rooted at ``s`` (fresh OS
entropy if never seeded).  No global RNG is used.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from .env import STATUS_NAMES, CorridorEnv
from .kinematics import policy_action_to_local_accel
from .observation import CORRIDOR_DIM, CORRIDOR_TOKENS, OBJECT_DIM, SELF_DIM

__all__ = ["CorridorParallelEnv", "parallel_env"]

AgentID = str
ObsDict = dict[str, np.ndarray]
ACTION_DIM = 3


class CorridorParallelEnv(ParallelEnv[AgentID, ObsDict, np.ndarray]):
    """Parallel multi-agent view of a single :class:`CorridorEnv` episode (``num_envs=1``, no autoreset).

    Keyword arguments are forwarded to :class:`CorridorEnv`; ``num_uavs`` must be a single int so that
    ``possible_agents`` is fixed, and ``object_capacity`` is set here (to ``K``).
    """

    metadata = {"name": "corridor_safe_v0", "render_modes": []}

    def __init__(self, **kwargs: Any):
        num_uavs = kwargs.get("num_uavs", 12)
        if isinstance(num_uavs, (bool, np.bool_)) or not isinstance(num_uavs, (int, np.integer)):
            raise ValueError(
                f"num_uavs must be a single int for the parallel facade (fixed possible_agents), "
                f"got {num_uavs!r}"
            )
        if kwargs.pop("num_envs", 1) != 1:
            raise ValueError("the parallel facade always uses num_envs=1")
        if kwargs.pop("autoreset", False):
            raise ValueError("the parallel facade always uses autoreset=False")
        if kwargs.pop("object_capacity", None) is not None:
            raise ValueError("object_capacity is fixed by the parallel facade to (num_uavs - 1) + NCFOs")
        probe = CorridorEnv(num_envs=1, autoreset=False, **kwargs)  # validates kwargs, counts NCFOs
        m = probe.num_uavs
        self.object_capacity: int = (m - 1) + probe.n_ncfos
        self.core = CorridorEnv(num_envs=1, autoreset=False, object_capacity=self.object_capacity, **kwargs)
        self.scenario = self.core.scenario
        self.render_mode = None
        self.possible_agents: list[AgentID] = [f"uav_{i}" for i in range(m)]
        self.agents: list[AgentID] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        k = self.object_capacity
        self._observation_spaces = {
            a: spaces.Dict(
                {
                    "self_state": spaces.Box(-np.inf, np.inf, (SELF_DIM,), np.float32),
                    "corridors": spaces.Box(-np.inf, np.inf, (CORRIDOR_TOKENS, CORRIDOR_DIM), np.float32),
                    "corridor_valid": spaces.MultiBinary(CORRIDOR_TOKENS),
                    "objects": spaces.Box(-np.inf, np.inf, (k, OBJECT_DIM), np.float32),
                    "object_valid": spaces.MultiBinary(k),
                }
            )
            for a in self.possible_agents
        }
        self._action_spaces = {
            a: spaces.Box(0.0, 1.0, (ACTION_DIM,), np.float32) for a in self.possible_agents
        }
        self._seed_stream: np.random.SeedSequence | None = None

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: AgentID) -> spaces.Dict:
        """The (cached, always the same object) observation space of ``agent``."""
        return self._observation_spaces[agent]

    def action_space(self, agent: AgentID) -> spaces.Box:
        """The (cached, always the same object) Beta-domain action space ``[0, 1]^3`` of ``agent``."""
        return self._action_spaces[agent]

    # ------------------------------------------------------------------ episodes
    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[AgentID, ObsDict], dict[AgentID, dict]]:
        """Start a new episode; returns observations and infos of every agent in it (``options`` unused)."""
        if seed is not None:
            self._seed_stream = np.random.SeedSequence(seed)
            encoded = self.core.reset(seed=seed)
        else:
            if self._seed_stream is None:
                self._seed_stream = np.random.SeedSequence()
            child = self._seed_stream.spawn(1)[0]
            words = child.generate_state(2, np.uint64)
            encoded = self.core.reset(episode_seeds=[int(words[0]) << 64 | int(words[1])])
        flying = self.core.flying[0]
        self.agents = [a for a in self.possible_agents if flying[self._index[a]]]
        observations = self._observations(encoded, self.agents)
        return observations, self._infos(self.agents)

    def step(
        self, actions: dict[AgentID, np.ndarray]
    ) -> tuple[
        dict[AgentID, ObsDict],
        dict[AgentID, float],
        dict[AgentID, bool],
        dict[AgentID, bool],
        dict[AgentID, dict],
    ]:
        """Advance one control period (``scenario.dt`` s) with Beta-domain actions keyed by agent.

        Live agents missing from ``actions`` get a zero acceleration; actions of agents no longer in the
        episode are ignored.  The returned dicts are keyed by the agents alive at the start of this step;
        agents that terminated or were truncated are then removed from ``agents``.
        """
        live = list(self.agents)
        if not live:
            return {}, {}, {}, {}, {}
        m = self.core.num_uavs
        u = np.zeros((m, ACTION_DIM))
        given = np.zeros(m, bool)
        for agent, action in actions.items():
            if agent not in self._index:
                raise ValueError(f"unknown agent {agent!r} in actions")
            try:
                a = np.asarray(action, dtype=float)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"action of {agent} is not numeric: {action!r}") from exc
            if a.shape != (ACTION_DIM,):
                raise ValueError(f"action of {agent} must have shape ({ACTION_DIM},), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"action of {agent} is not finite: {a}")
            i = self._index[agent]
            u[i], given[i] = np.clip(a, 0.0, 1.0), True
        local = np.where(given[:, None], policy_action_to_local_accel(u, self.scenario), 0.0)
        result = self.core.step(self.core.local_to_global(local[None]))

        idx = [self._index[a] for a in live]
        observations = self._observations(result.observation, live)
        rewards = {a: float(result.reward[0, i]) for a, i in zip(live, idx)}
        terminations = {a: bool(result.terminated[0, i]) for a, i in zip(live, idx)}
        truncations = {a: bool(result.truncated[0, i]) for a, i in zip(live, idx)}
        infos = self._infos(live)
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    # ------------------------------------------------------------------ helpers
    def _observations(self, encoded, agents: list[AgentID]) -> dict[AgentID, ObsDict]:
        """Per-agent copies of the encoded (1, M, ...) observation; masks as int8."""
        out = {}
        for agent in agents:
            i = self._index[agent]
            out[agent] = {
                "self_state": encoded.self_state[0, i].copy(),
                "corridors": encoded.corridors[0, i].copy(),
                "corridor_valid": encoded.corridor_valid[0, i].astype(np.int8),
                "objects": encoded.objects[0, i].copy(),
                "object_valid": encoded.object_valid[0, i].astype(np.int8),
            }
        return out

    def _infos(self, agents: list[AgentID]) -> dict[AgentID, dict]:
        """``{"status": name}`` per agent from :data:`corridor_safe.core.env.STATUS_NAMES`."""
        status = self.core.status[0]
        return {a: {"status": STATUS_NAMES.get(int(status[self._index[a]]), "absent")} for a in agents}


def parallel_env(**kwargs: Any) -> CorridorParallelEnv:
    """Build the PettingZoo parallel facade; ``kwargs`` go to :class:`CorridorEnv` (``num_uavs`` an int)."""
    return CorridorParallelEnv(**kwargs)
