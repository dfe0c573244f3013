"""PPO-GAE with the paper's curriculum (Algorithm 1) on the batched CorridorEnv, CleanRL-style.

One iteration (:func:`collect_rollout` then :func:`ppo_update`):

1. **Whole episodes, as in Algorithm 1.**  The E environments are reset with a seed derived from
   (config.seed, iteration) and autoreset; every step, all flying UAVs of all environments go through the
   model in one forward pass.  Once ``batch_transitions`` transitions are stored, each environment stops
   recording when its current episode ends, so the buffer holds complete episodes only and the next
   iteration starts afresh (no simulator state crosses an iteration, which makes resuming exact).
2. **Per-UAV trajectories.**  Each UAV slot of each environment is its own trajectory; slots that are not
   flying store nothing; an autoreset starts new trajectories.  A UAV that leaves (arrival, collision,
   breach: ``terminated``) does not bootstrap; one cut at T_max (``truncated``) bootstraps with the value of
   its last observation (the core's autoreset discards the post-step observation, so V(s_T) is not
   available; V(s_{T-1}) stands in for it).
3. **GAE** (gamma, lambda) per trajectory; returns = advantages + values.
4. **Update**: ``epochs`` passes over shuffled minibatches; clipped surrogate objective, value loss
   0.5 (V - R)^2, entropy bonus, per-minibatch advantage normalisation, gradient-norm clipping, Adam with
   eps 1e-5; linear learning-rate annealing per iteration (:func:`set_learning_rate`).  The paper's separate
   actor and critic learning rates are two parameter groups: the shared trunk and the policy output learn at
   ``actor_lr``, the value output at ``critic_lr`` (the value loss reaches the trunk through ``vf_coef``).

Tricks, each named where it happens: **reward scaling** (a constant ``reward_scale``; the paper standardises
raw rewards), **Beta clamping** (stored samples in [eps, 1 - eps] so log-probabilities stay finite),
**progress shaping** (``shaping_coef`` per metre of centre-line progress, see
:meth:`corridor_safe.core.geometry.RouteArrays.remaining_length`), **behaviour-cloning warm start**
(:func:`behaviour_cloning`), **object trimming** (each forward pass drops object columns beyond its batch's
largest sensed count) and optional **object bucketing** (:func:`_minibatches`).

Frames and units: the policy acts in each UAV's current-corridor frame (Beta domain, paper Eq. 12); actions
are rotated into the global frame for the simulator.  Accelerations m/s^2, lengths m.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from corridor_safe.core.controllers import ScriptedController
from corridor_safe.core.env import ARRIVED, CorridorEnv, EpisodeOutcome
from corridor_safe.core.kinematics import beta_action_from_local_accel, policy_action_to_local_accel
from corridor_safe.core.observation import EncodedObservation, concat_observations, trim_objects

from .config import TrainConfig
from .models import PolicyNet, beta_distribution, to_tensors

__all__ = [
    "make_env",
    "Curriculum",
    "Rollout",
    "concat_rollouts",
    "collect_rollout",
    "ppo_update",
    "make_optimizer",
    "set_learning_rate",
    "scripted_dataset",
    "behaviour_cloning",
    "iteration_seed",
]


def make_env(config: TrainConfig, zeta: float) -> CorridorEnv:
    return CorridorEnv(
        num_envs=config.num_envs,
        num_uavs=config.num_uavs,
        patterns=config.patterns,
        zeta=zeta,
        static_ncfos=config.static_ncfos,
        mobile_ncfos=config.mobile_ncfos,
        object_capacity=config.object_capacity or None,
        autoreset=True,
    )


def iteration_seed(config: TrainConfig, iteration: int) -> int:
    """Seed of the simulator episodes of one iteration: a function of (config.seed, iteration) only."""
    return int(np.random.SeedSequence([config.seed, iteration]).generate_state(1)[0])


# ----------------------------------------------------------------------------- curriculum
class Curriculum:
    """Paper Algorithm 1: zeta starts at ``zeta_start``; after an iteration, if the mean arrival rate of
    the last ``milestone_episodes`` finished episodes generated at the current zeta exceeds
    ``milestone_arrival``, zeta rises by ``zeta_step`` (new episodes use it) and the window empties; the
    milestone at ``zeta_max`` completes the curriculum.  With ``config.curriculum`` off, zeta stays put."""

    def __init__(self, config: TrainConfig):
        self.config = config
        self.level = 0
        self.finished = False
        self.finished_at: int | None = None  # iterations completed when the last milestone was passed
        self.window: deque[float] = deque(maxlen=config.milestone_episodes)

    @property
    def zeta(self) -> float:
        c = self.config
        return round(min(c.zeta_start + self.level * c.zeta_step, c.zeta_max), 10)

    @property
    def arrival_rate(self) -> float | None:
        return float(np.mean(self.window)) if self.window else None

    def record(self, outcomes: list[EpisodeOutcome]) -> None:
        self.window.extend(float(np.mean(o.status == ARRIVED)) for o in outcomes)

    def advance(self, iterations_done: int | None = None) -> bool:
        """Apply the milestone test at the end of an iteration (``iterations_done`` counts it); True if zeta
        changed or the curriculum ended."""
        c = self.config
        if not c.curriculum or self.finished or len(self.window) < c.milestone_episodes:
            return False
        if self.arrival_rate <= c.milestone_arrival:
            return False
        if self.zeta >= c.zeta_max - 1e-9:
            self.finished = True
            self.finished_at = iterations_done
        else:
            self.level += 1
        self.window.clear()
        return True

    def state_dict(self) -> dict:
        return {
            "level": self.level,
            "finished": self.finished,
            "finished_at": self.finished_at,
            "window": list(self.window),
        }

    def load_state_dict(self, state: dict) -> None:
        self.level, self.finished = int(state["level"]), bool(state["finished"])
        self.finished_at = state.get(
            "finished_at"
        )  # absent in checkpoints written before fine-tuning existed
        self.window.clear()
        self.window.extend(float(v) for v in state["window"])


# ----------------------------------------------------------------------------- rollout
@dataclass
class Rollout:
    """One iteration's transitions, flat (N = transitions), in storage order (step-major)."""

    obs: EncodedObservation
    actions: np.ndarray  # (N, 3) Beta-domain samples, clamped to [eps, 1 - eps]
    log_probs: np.ndarray  # (N,) under the behaviour policy
    values: np.ndarray  # (N,) scaled-reward units
    advantages: np.ndarray  # (N,)
    returns: np.ndarray  # (N,)
    outcomes: list[EpisodeOutcome] = field(default_factory=list)  # the recorded episodes
    uav_returns: list[float] = field(default_factory=list)  # per-UAV paper-unit return (no shaping)
    env_steps: int = 0
    seconds: float = 0.0


def concat_rollouts(parts: list[Rollout]) -> Rollout:
    """Rollouts collected apart (each with its own GAE) as one, in the given order."""
    return Rollout(
        obs=concat_observations([p.obs for p in parts]),
        actions=np.concatenate([p.actions for p in parts]),
        log_probs=np.concatenate([p.log_probs for p in parts]),
        values=np.concatenate([p.values for p in parts]),
        advantages=np.concatenate([p.advantages for p in parts]),
        returns=np.concatenate([p.returns for p in parts]),
        outcomes=[o for p in parts for o in p.outcomes],
        uav_returns=[r for p in parts for r in p.uav_returns],
        env_steps=sum(p.env_steps for p in parts),
        seconds=max(p.seconds for p in parts),
    )


def generalized_advantages(steps: list[dict], n_slots: int, gamma: float, lam: float) -> np.ndarray:
    """GAE over per-slot trajectories stored step by step; returns advantages in storage order.

    A slot that is valid at t and neither terminated nor truncated continues at t + 1; a truncated one
    bootstraps with its own value at t; a terminated one with 0.
    """
    t_len = len(steps)
    val, rew = np.zeros((t_len, n_slots)), np.zeros((t_len, n_slots))
    valid, term, trunc = (np.zeros((t_len, n_slots), bool) for _ in range(3))
    for t, s in enumerate(steps):
        r = s["rows"]
        val[t, r], rew[t, r], valid[t, r], term[t, r], trunc[t, r] = (
            s["value"],
            s["reward"],
            True,
            s["term"],
            s["trunc"],
        )
    adv = np.zeros((t_len, n_slots))
    last = np.zeros(n_slots)
    for t in reversed(range(t_len)):
        cont = valid[t] & ~term[t] & ~trunc[t]
        if t + 1 < t_len:
            assert np.all(valid[t + 1][cont]), "a continuing trajectory has no next transition"
            next_v = np.where(cont, val[t + 1], np.where(trunc[t], val[t], 0.0))
        else:
            assert not cont.any(), "the rollout ended inside an episode"
            next_v = np.where(trunc[t], val[t], 0.0)
        delta = rew[t] + gamma * next_v - val[t]
        last = np.where(valid[t], delta + gamma * lam * cont * last, 0.0)
        adv[t] = last
    return adv[valid]


@torch.no_grad()
def collect_rollout(
    model: PolicyNet, env: CorridorEnv, config: TrainConfig, seed: int, shield=None
) -> Rollout:
    """Play whole episodes until at least ``batch_transitions`` UAV transitions are stored (see module doc).

    Shield in the loop (``shield``, a :class:`corridor_safe.shields.CBFShield`): the environment flies the
    shielded command, PPO learns from the policy's own pre-shield sample and its log-probability, and the
    reward gets ``-intervention_penalty * |a_safe - a_policy|^2`` (m/s^2 squared)."""
    start = time.perf_counter()
    e_n, m_n = env.num_envs, env.num_uavs
    obs = env.reset(seed=seed)
    recording = np.ones(e_n, bool)
    steps: list[dict] = []
    outcomes: list[EpisodeOutcome] = []
    uav_returns: list[float] = []
    running = np.zeros(e_n * m_n)  # paper-unit return of each slot's current trajectory
    stored = env_steps = 0
    eps = config.action_eps
    while recording.any():
        rows = np.flatnonzero((env.flying & recording[:, None]).ravel())
        step_obs = trim_objects(obs.reshape(e_n * m_n)[rows])
        alpha, beta, value = model(*to_tensors(step_obs))
        dist = beta_distribution(alpha, beta)
        u = dist.sample().clamp_(eps, 1.0 - eps)  # Beta clamping
        log_prob = dist.log_prob(u).sum(-1)
        a_local = np.zeros((e_n * m_n, 3))
        a_local[rows] = policy_action_to_local_accel(u.numpy().astype(float), env.scenario)
        accel = env.local_to_global(a_local.reshape(e_n, m_n, 3))
        before = env.route_arrays.remaining_length(env.pos, env.corridor) if config.shaping_coef else None
        penalty = 0.0
        if shield is not None:
            safe = shield.filter_batch(env.traffic(), accel).accel
            penalty = config.intervention_penalty * np.sum((safe - accel) ** 2, axis=-1).ravel()[rows]
            accel = safe
        res = env.step(accel)
        reward = res.reward.ravel()[rows]
        term, trunc = res.terminated.ravel()[rows], res.truncated.ravel()[rows]
        shaped = reward - penalty
        if config.shaping_coef:  # progress shaping, only on steps after which the UAV is still flying
            progress = (before - env.route_arrays.remaining_length(env.pos, env.corridor)).ravel()[rows]
            shaped += config.shaping_coef * np.where(term | trunc, 0.0, progress)
        steps.append(
            dict(
                rows=rows,
                obs=step_obs,
                action=u.numpy(),
                log_prob=log_prob.numpy(),
                value=value.numpy(),
                reward=config.reward_scale * shaped,
                term=term,
                trunc=trunc,
            )
        )
        running[rows] += reward
        done_rows = rows[term | trunc]
        uav_returns.extend(running[done_rows].tolist())
        running[done_rows] = 0.0
        done = np.flatnonzero(res.episode_done)
        outcomes.extend(o for e, o in zip(done, res.outcomes) if recording[e])
        stored += rows.size
        env_steps += 1
        if stored >= config.batch_transitions:
            recording[done] = False
        obs = res.observation

    values = np.concatenate([s["value"] for s in steps])
    advantages = generalized_advantages(steps, e_n * m_n, config.gamma, config.gae_lambda).astype(np.float32)
    return Rollout(
        obs=concat_observations([s["obs"] for s in steps]),
        actions=np.concatenate([s["action"] for s in steps]),
        log_probs=np.concatenate([s["log_prob"] for s in steps]),
        values=values,
        advantages=advantages,
        returns=advantages + values,
        outcomes=outcomes,
        uav_returns=uav_returns,
        env_steps=env_steps,
        seconds=time.perf_counter() - start,
    )


# ----------------------------------------------------------------------------- optimisation
def make_optimizer(model: PolicyNet, config: TrainConfig) -> torch.optim.Adam:
    """Adam (eps ``adam_eps``) with two parameter groups: "actor" (everything but the value output) at
    ``actor_lr`` and "critic" (the value output) at ``critic_lr``."""
    critic = list(model.value_out.parameters())
    critic_ids = {id(p) for p in critic}
    actor = [p for p in model.parameters() if id(p) not in critic_ids]
    return torch.optim.Adam(
        [
            {"params": actor, "lr": config.actor_lr, "name": "actor"},
            {"params": critic, "lr": config.critic_lr, "name": "critic"},
        ],
        eps=config.adam_eps,
    )


def set_learning_rate(
    optimizer: torch.optim.Optimizer,
    config: TrainConfig,
    iteration: int,
    curriculum_finished_at: int | None = None,
) -> float:
    """Linear annealing: base rate x (1 - iteration / total_iterations); once the curriculum has finished
    (after ``curriculum_finished_at`` iterations) and ``finetune_iterations`` > 0, that fraction at the
    finish decays linearly to zero over the fine-tuning iterations.  Returns the fraction used."""

    def annealed(i: int) -> float:
        return 1.0 - i / config.total_iterations if config.anneal_lr else 1.0

    frac = annealed(iteration)
    if config.finetune_iterations and curriculum_finished_at is not None:
        done = iteration - curriculum_finished_at
        frac = annealed(curriculum_finished_at) * max(0.0, 1.0 - done / config.finetune_iterations)
    base = {"actor": config.actor_lr, "critic": config.critic_lr}
    for group in optimizer.param_groups:
        group["lr"] = base[group["name"]] * frac
    return frac


def _minibatches(counts: np.ndarray, size: int, bucket: bool, rng: np.random.Generator) -> list[np.ndarray]:
    """Shuffled minibatch index sets of at most ``size``.  **Object bucketing** (``bucket``): the shuffled
    transitions are stably sorted by their sensed-object count ``counts`` before splitting and the
    minibatches are then shuffled, so each minibatch pads to a similar count (less compute on padding),
    at the price of minibatches grouped by crowding."""
    perm = rng.permutation(len(counts))
    if bucket:
        perm = perm[np.argsort(counts[perm], kind="stable")]
    batches = np.array_split(perm, max(1, -(-len(counts) // size)))
    return [batches[i] for i in rng.permutation(len(batches))] if bucket else batches


def ppo_update(
    model: PolicyNet,
    optimizer: torch.optim.Optimizer,
    rollout: Rollout,
    config: TrainConfig,
    rng: np.random.Generator,
) -> dict[str, float]:
    """``epochs`` passes of clipped-PPO minibatch updates; returns mean loss terms and diagnostics."""
    actions = torch.from_numpy(rollout.actions)
    old_log_probs = torch.from_numpy(rollout.log_probs)
    advantages = torch.from_numpy(rollout.advantages)
    returns = torch.from_numpy(rollout.returns)
    counts = rollout.obs.object_valid.sum(axis=-1)
    sums: dict[str, float] = {}
    count = 0
    for _ in range(config.epochs):
        for idx in _minibatches(counts, config.minibatch_size, config.bucket_by_objects, rng):
            alpha, beta, value = model(*to_tensors(rollout.obs[idx]))
            dist = beta_distribution(alpha, beta)
            log_prob = dist.log_prob(actions[idx]).sum(-1)
            entropy = dist.entropy().sum(-1).mean()
            log_ratio = log_prob - old_log_probs[idx]
            ratio = log_ratio.exp()
            adv = advantages[idx]
            adv = (adv - adv.mean()) / (adv.std(correction=0) + 1e-8)  # per-minibatch normalisation
            pg_loss = torch.max(
                -adv * ratio, -adv * ratio.clamp(1 - config.clip_coef, 1 + config.clip_coef)
            ).mean()
            v_loss = 0.5 * (value - returns[idx]).pow(2).mean()
            loss = pg_loss - config.ent_coef * entropy + config.vf_coef * v_loss
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = nn.utils.clip_grad_norm_(model.parameters(), config.max_grad_norm)
            optimizer.step()
            with torch.no_grad():
                stats = {
                    "policy_loss": pg_loss,
                    "value_loss": v_loss,
                    "entropy": entropy,
                    "loss": loss,
                    "approx_kl": ((ratio - 1) - log_ratio).mean(),
                    "clip_fraction": ((ratio - 1).abs() > config.clip_coef).float().mean(),
                    "grad_norm": grad_norm,
                }
            for k, v in stats.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach())
            count += 1
    out = {k: v / count for k, v in sums.items()}
    var = float(np.var(rollout.returns))
    out["explained_variance"] = (
        float("nan") if var == 0 else 1.0 - float(np.var(rollout.returns - rollout.values)) / var
    )
    return out


# ----------------------------------------------------------------------------- behaviour cloning
def scripted_dataset(
    config: TrainConfig, transitions: int, seed: int
) -> tuple[EncodedObservation, np.ndarray]:
    """Fly the scripted controller at ``bc_zeta``; return its observations and its actions mapped into the
    Beta domain (global accel -> current-corridor frame -> inverse Eq. 12), at least ``transitions`` rows."""
    env = make_env(config, config.bc_zeta)
    controller = ScriptedController(env.scenario)
    obs = env.reset(seed=seed)
    parts, targets, n = [], [], 0
    while n < transitions:
        flat = env.flying.ravel()
        accel = controller(env)
        _, rot = env.current_frames()
        local = np.einsum("emji,emj->emi", rot, accel)  # R^T a: global -> local
        parts.append(trim_objects(obs.reshape(-1)[flat]))
        targets.append(beta_action_from_local_accel(local, env.scenario).reshape(-1, 3)[flat])
        n += int(flat.sum())
        obs = env.step(accel).observation
    return concat_observations(parts), np.concatenate(targets).astype(np.float32)


def behaviour_cloning(model: PolicyNet, config: TrainConfig, rng: np.random.Generator) -> dict[str, float]:
    """Warm start: ``bc_steps`` Adam steps maximising the Beta log-likelihood of the scripted controller's
    actions (targets clamped to [bc_margin, 1 - bc_margin] so the concentrations stay moderate)."""
    obs, targets = scripted_dataset(config, config.bc_transitions, int(rng.integers(2**63)))
    targets = torch.from_numpy(np.clip(targets, config.bc_margin, 1.0 - config.bc_margin))
    optimizer = torch.optim.Adam(model.parameters(), lr=config.bc_lr, eps=config.adam_eps)
    nll = float("nan")
    for _ in range(config.bc_steps):
        idx = rng.choice(len(targets), size=min(config.bc_minibatch, len(targets)), replace=False)
        alpha, beta, _ = model(*to_tensors(obs[idx]))
        loss = -beta_distribution(alpha, beta).log_prob(targets[idx]).sum(-1).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), config.max_grad_norm)
        optimizer.step()
        nll = float(loss.detach())
    return {"bc_nll": nll, "bc_transitions": float(len(targets))}
