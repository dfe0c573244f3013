"""Every training hyperparameter in one flat dataclass, filled from a TOML file (``configs/*.toml``, also
loadable by name: ``load_config("default")``), each field checked for type and range.

Units: metres, seconds; rewards in the paper's units before ``reward_scale``.  TOML has no null, so
``object_capacity = 0`` means "every sensed object".
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path

from corridor_safe.core.arguments import did_you_mean
from corridor_safe.core.env import release_spots
from corridor_safe.core.geometry import PATTERNS_TRAINING, Route

__all__ = ["TrainConfig", "FIELD_RANGES", "CONFIG_DIR", "load_config", "config_path", "named_configs"]

# The shipped configs: the repository's configs/ in a checkout, corridor_safe/configs in an installed wheel
# (package data; pyproject.toml maps the package corridor_safe.configs to configs/).
CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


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
        hints = typing.get_type_hints(TrainConfig)
        for f in dataclasses.fields(self):
            _check_field(f.name, getattr(self, f.name), hints[f.name])
        for name in ("embed_hidden", "head_hidden", "num_uavs", "patterns"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if self.embed_norm not in ("layernorm", "softmax", "none"):
            raise ValueError(f"embed_norm must be layernorm, softmax or none, got {self.embed_norm!r}")
        if not self.patterns:
            raise ValueError("patterns must name at least one route type")
        for pattern in self.patterns:
            try:
                Route.generate(pattern, rng=0)  # the one home of the route-type rule
            except ValueError as exc:
                raise ValueError(f"patterns: {exc}") from None
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model {self.d_model} is not divisible by n_heads {self.n_heads}")
        if self.num_uavs[0] > self.num_uavs[1]:
            raise ValueError(f"num_uavs must be an inclusive range [low, high], got {list(self.num_uavs)}")
        if self.zeta_start > self.zeta_max:
            raise ValueError(f"zeta_start {self.zeta_start} exceeds zeta_max {self.zeta_max}")
        if self.init_from and self.bc_steps:
            raise ValueError("init_from and bc_steps are two warm starts; set one of them")

    def to_dict(self) -> dict:
        return {
            f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
            for f in dataclasses.fields(self)
        }

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        """A config from its fields; an unknown key is refused with the nearest field name."""
        known = [f.name for f in dataclasses.fields(cls)]
        unknown = [key for key in data if key not in known]
        if unknown:
            raise ValueError("; ".join(f"unknown key {key!r}{did_you_mean(key, known)}" for key in unknown))
        return cls(**data)


@dataclass(frozen=True)
class _Interval:
    """A closed, open or half-open range of numbers."""

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False

    def __contains__(self, value) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def __str__(self) -> str:
        if math.isinf(self.high):
            return f"{'>' if self.low_open else '>='} {self.low:g}"
        left, right = "(" if self.low_open else "[", ")" if self.high_open else "]"
        return f"in {left}{self.low:g}, {self.high:g}{right}"


_COUNT = _Interval(1)  # at least one
_NON_NEGATIVE = _Interval(0)
_POSITIVE = _Interval(0, low_open=True)
_FRACTION = _Interval(0, 1)
_ZETA = _Interval(0, 1, low_open=True)  # curriculum complexity (Route.generate)
_HALF = _Interval(0, 0.5, high_open=True)  # a margin off both ends of [0, 1]

# The range of every numeric TrainConfig field (for a tuple field: of each element).
FIELD_RANGES: dict[str, _Interval] = {
    "seed": _NON_NEGATIVE,
    "total_iterations": _COUNT,
    "finetune_iterations": _NON_NEGATIVE,
    "checkpoint_every": _COUNT,
    "max_seconds": _NON_NEGATIVE,
    "num_threads": _COUNT,
    "d_model": _COUNT,
    "n_heads": _COUNT,
    "ffn_dim": _COUNT,
    "embed_hidden": _COUNT,
    "head_hidden": _COUNT,
    "n_encoders": _NON_NEGATIVE,
    "n_decoders": _COUNT,
    "hd_decoders": _COUNT,
    "nno_objects": _COUNT,
    "num_envs": _COUNT,
    "num_uavs": _Interval(1, len(release_spots())),
    "static_ncfos": _NON_NEGATIVE,
    "mobile_ncfos": _NON_NEGATIVE,
    "object_capacity": _NON_NEGATIVE,
    "batch_transitions": _COUNT,
    "minibatch_size": _COUNT,
    "epochs": _COUNT,
    "gamma": _Interval(0, 1, low_open=True),
    "gae_lambda": _FRACTION,
    "clip_coef": _POSITIVE,
    "vf_coef": _NON_NEGATIVE,
    "ent_coef": _NON_NEGATIVE,
    "max_grad_norm": _POSITIVE,
    "actor_lr": _POSITIVE,
    "critic_lr": _POSITIVE,
    "adam_eps": _POSITIVE,
    "action_eps": _Interval(0, 0.5, low_open=True, high_open=True),
    "reward_scale": _POSITIVE,
    "shaping_coef": _NON_NEGATIVE,
    "intervention_penalty": _NON_NEGATIVE,
    "zeta_start": _ZETA,
    "zeta_step": _POSITIVE,
    "zeta_max": _ZETA,
    "milestone_arrival": _Interval(0, 1, high_open=True),  # the window's arrival rate must exceed it
    "milestone_episodes": _COUNT,
    "bc_steps": _NON_NEGATIVE,
    "bc_transitions": _COUNT,
    "bc_zeta": _ZETA,
    "bc_lr": _POSITIVE,
    "bc_minibatch": _COUNT,
    "bc_margin": _HALF,
}

_KIND = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}
_KINDS = {int: "integers", float: "numbers", str: "strings"}


def _is_kind(value, kind: type) -> bool:
    if kind is bool:
        return isinstance(value, bool)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if kind is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    return isinstance(value, kind)


def _check_field(name: str, value, hint) -> None:
    """ValueError naming ``name`` unless ``value`` has the field's type (``hint``) and range."""
    if typing.get_origin(hint) is tuple:
        kinds = typing.get_args(hint)
        fixed = kinds[-1] is not Ellipsis
        if not (
            isinstance(value, (list, tuple))
            and (len(value) == len(kinds) or not fixed)
            and all(_is_kind(v, kinds[0]) for v in value)
        ):
            count = f"{len(kinds)} " if fixed else ""
            raise ValueError(f"{name} must be a list of {count}{_KINDS[kinds[0]]}, got {value!r}")
        items, each = list(value), " (each)"
    elif not _is_kind(value, hint):
        raise ValueError(f"{name} must be {_KIND[hint]}, got {value!r}")
    else:
        items, each = [value], ""
    interval = FIELD_RANGES.get(name)
    if interval is not None and any(v not in interval for v in items):
        raise ValueError(f"{name} must be {interval}{each}, got {value!r}")


def named_configs() -> list[str]:
    """The shipped configs, by name (``default``, ``ablations/no-bc``, ...)."""
    return sorted(p.relative_to(CONFIG_DIR).with_suffix("").as_posix() for p in CONFIG_DIR.rglob("*.toml"))


def config_path(name_or_path: str | Path) -> Path:
    """A TOML file, or a shipped config by name (``default`` is ``configs/default.toml``)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = CONFIG_DIR / Path(name_or_path).with_suffix(".toml")
    if shipped.is_file():
        return shipped
    names = named_configs()
    raise ValueError(
        f"training config {str(name_or_path)!r} does not exist: it is neither a file nor a shipped config "
        f"({', '.join(names)}){did_you_mean(path.with_suffix('').as_posix(), names)}"
    )


def load_config(path: str | Path) -> TrainConfig:
    """Read a flat TOML file of TrainConfig fields (missing keys keep their defaults), or a shipped config by
    name (:func:`config_path`).  A ``base = "FILE"`` key (relative to this file) reads that config first and
    overrides it with this file's keys, so a variant (e.g. an ablation) states only what it changes.  A
    config names no checkpoint: ``init_from`` in a file is refused (the warm start is a command-line
    argument, ``--init-from``).  Every error names the file and the field."""
    path = config_path(path)
    data = _read_toml(path, ())
    if "init_from" in data:
        raise ValueError(
            f"training config {path} sets init_from: a config names no checkpoint; give the warm start "
            "on the command line (corridor-safe train --init-from CHECKPOINT)"
        )
    try:
        return TrainConfig.from_dict(data)
    except ValueError as exc:
        raise ValueError(f"training config {path}: {exc}") from None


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
    if not isinstance(base, str):
        raise ValueError(f"training config {path}: base must be a file name (a string), got {base!r}")
    return {**_read_toml(path.parent / base, chain + (path,)), **data}
