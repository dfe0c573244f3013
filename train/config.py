"""Every training hyperparameter in one flat dataclass, filled from a TOML file (``configs/*.toml``).

Units: metres, seconds; rewards in the paper's units before ``reward_scale``.  TOML has no null, so
``object_capacity = 0`` means "every sensed object".
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path

from corridor_safe.core.geometry import PATTERNS_TRAINING

__all__ = ["TrainConfig", "load_config"]


@dataclass(frozen=True)
class TrainConfig:
    # --- run
    seed: int = 0
    total_iterations: int = 2000  # PPO iterations; the learning rate anneals linearly over them
    stop_at_curriculum_end: bool = True  # stop once the milestone at zeta_max is reached
    finetune_iterations: int = 0  # > 0: after that milestone, this many iterations at zeta_max with the
    # learning rate decaying linearly to 0, then stop (either way)
    checkpoint_every: int = 10  # iterations between checkpoints (also written on SIGINT/SIGTERM)
    max_seconds: float = 0.0  # training wall-clock budget, BC warm start included; 0 = none
    num_threads: int = 1  # torch intra-op threads (one was faster than two on 2 cores)
    tensorboard: bool = True
    # --- model (see models.py)
    model: str = "HTransRL-T"  # family + "-T" (one-hot corridor order) or "-F"
    d_model: int = 128  # token width
    n_heads: int = 4
    ffn_dim: int = 128  # position-wise feed-forward width in encoders and decoders
    embed_hidden: tuple[int, ...] = (64, 64)  # hidden widths of each token-embedding MLP
    embed_norm: str = "layernorm"  # output normalisation of the embeddings: layernorm | softmax | none
    head_hidden: tuple[int, ...] = (128, 128, 128)  # shared actor-critic head
    n_encoders: int = 2  # HTransRL
    n_decoders: int = 2  # HTransRL
    hd_decoders: int = 3  # HD (decoder only)
    nno_objects: int = 3  # NNO: nearest objects kept, zero-padded
    # --- environment (CorridorEnv)
    num_envs: int = 16
    num_uavs: tuple[int, int] = (4, 12)  # inclusive range drawn per episode
    patterns: tuple[str, ...] = PATTERNS_TRAINING
    static_ncfos: int = 4
    mobile_ncfos: int = 3
    object_capacity: int = 0  # nearest objects passed to the policy; 0 = all sensed
    # --- PPO-GAE
    batch_transitions: int = 16384  # transitions collected per iteration (whole episodes, at least this)
    minibatch_size: int = 1024
    epochs: int = 4
    bucket_by_objects: bool = False  # group minibatches by sensed-object count (less padding compute)
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_coef: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.001
    max_grad_norm: float = 0.5
    actor_lr: float = 1.5e-3  # trunk + policy output (paper: actor 1.5e-3)
    critic_lr: float = 1.5e-4  # value output (paper: critic 1.5e-4)
    anneal_lr: bool = True
    adam_eps: float = 1e-5
    action_eps: float = 1e-5  # stored Beta samples are clamped to [eps, 1 - eps]
    reward_scale: float = 0.01  # rewards (paper units) are multiplied by this before GAE
    shaping_coef: float = 0.0  # reward per metre of centre-line progress; 0 = off
    shield: bool = False  # fly rollouts through the CBF-QP shield (PPO keeps the policy's sample)
    intervention_penalty: float = 0.0  # reward per (m/s^2)^2 of |a_shielded - a_policy|^2, with the shield
    # --- curriculum (paper Algorithm 1)
    curriculum: bool = True
    zeta_start: float = 0.1
    zeta_step: float = 0.1
    zeta_max: float = 1.0
    milestone_arrival: float = 0.8  # mean arrival rate over the window must exceed this
    milestone_episodes: int = 50  # window of finished episodes
    # --- behaviour-cloning warm start from the scripted controller
    bc_steps: int = 0  # gradient steps; 0 = off
    bc_transitions: int = 20000  # scripted transitions collected for it
    bc_zeta: float = 1.0  # complexity of the scripted episodes
    bc_lr: float = 1e-3
    bc_minibatch: int = 1024
    bc_margin: float = 0.02  # scripted targets are clamped to [margin, 1 - margin]
    # --- warm start from a trained run instead (fine-tuning).  Never read from a TOML file: set by
    # `corridor-safe train --init-from CHECKPOINT` and recorded with the run's config (checkpoint.pt,
    # config.json), so a resumed run and an export find it there; the path as given, relative to the
    # working directory of that command
    init_from: str = ""  # a checkpoint.pt whose model weights start this run; "" = off

    def __post_init__(self):
        for name in ("embed_hidden", "head_hidden", "num_uavs", "patterns"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if self.embed_norm not in ("layernorm", "softmax", "none"):
            raise ValueError(f"embed_norm must be layernorm, softmax or none, got {self.embed_norm!r}")
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model {self.d_model} is not divisible by n_heads {self.n_heads}")
        if len(self.num_uavs) != 2 or not 1 <= self.num_uavs[0] <= self.num_uavs[1]:
            raise ValueError(f"num_uavs must be an inclusive range [low, high], got {self.num_uavs}")
        if (
            min(
                self.total_iterations,
                self.checkpoint_every,
                self.batch_transitions,
                self.minibatch_size,
                self.epochs,
                self.num_envs,
                self.num_threads,
            )
            < 1
        ):
            raise ValueError("iterations, batch sizes, epochs, envs and threads must be >= 1")
        if self.init_from and self.bc_steps:
            raise ValueError("init_from and bc_steps are two warm starts; set one of them")

    def to_dict(self) -> dict:
        return {
            f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
            for f in dataclasses.fields(self)
        }

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown training config keys: {', '.join(unknown)}")
        return cls(**data)


def load_config(path: str | Path) -> TrainConfig:
    """Read a flat TOML file of TrainConfig fields (missing keys keep their defaults).  A ``base = "FILE"``
    key (relative to this file) reads that config first and overrides it with this file's keys, so a
    variant (e.g. an ablation) states only what it changes.  A config names no checkpoint: ``init_from``
    in a file is refused (the warm start is a command-line argument, ``--init-from``)."""
    data = _read_toml(Path(path), ())
    if "init_from" in data:
        raise ValueError(
            f"training config {path} sets init_from: a config names no checkpoint; give the warm start "
            "on the command line (corridor-safe train --init-from CHECKPOINT)"
        )
    return TrainConfig.from_dict(data)


def _read_toml(path: Path, chain: tuple[Path, ...]) -> dict:
    path = path.resolve()
    if path in chain:
        raise ValueError(f"config base chain loops: {' -> '.join(map(str, chain + (path,)))}")
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ValueError(f"training config {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"training config {path} is not valid TOML: {exc}") from None
    base = data.pop("base", None)
    if base is None:
        return data
    return {**_read_toml(path.parent / base, chain + (path,)), **data}
