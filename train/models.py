"""HTransRL (paper section IV-A/B) and its baselines HD, DS and NNO (section V-B), each -T or -F.

Input: the five arrays of :class:`corridor_safe.core.observation.EncodedObservation` as torch tensors (see
:func:`to_tensors`), all in the UAV's current-corridor frame and scaled to O(1) by the encoder:
self_state (B, 6), corridors (B, 4, 15), corridor_valid (B, 4), objects (B, K, 10), object_valid (B, K).
Output: Beta parameters alpha, beta (B, 3) = softplus + 1 (> 1; float32 rounds to exactly 1 only for very
negative logits), for the Beta-domain action u in [0, 1]^3 (rho, theta,
phi of paper Eq. 12 after the affine maps in
:func:`corridor_safe.core.kinematics.policy_action_to_local_accel`), and the state value (B,) in
scaled-reward units.

Shared by all families (the paper's "same embedding networks and actor-critic network"):

* token embeddings: one MLP each for the self token, corridor tokens and object tokens, plus a separate
  self-state embedding for the decoder query (H^dec); ``-T`` appends the one-hot order pre/cur/next/next2 to
  each corridor token, ``-F`` does not.  Absent corridors and padding objects are masked wherever attention
  or pooling runs; the self token is always a valid key, so no attention row is fully masked.
* the actor-critic head: ``head_hidden`` ReLU layers, then 6 Beta logits (softplus + 1) and one value.

The paper's sizes (configs/paper.toml: width 128, 4 heads, feed-forward 128, embeddings 64-64-128, head
3 x 128, 2 encoders + 2 decoders) give 501,575 parameters for HTransRL-T.  Against the paper's text, two
sets of weights that cannot affect the output are left out: those on the embedding inputs the paper
zero-pads to 32, and the decoders' self-attention over their single query token (lab/NOTES.md compares
the counts).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.distributions import Beta

from corridor_safe.core.observation import (
    CORRIDOR_DIM,
    CORRIDOR_TOKENS,
    OBJECT_DIM,
    SELF_DIM,
    EncodedObservation,
    trim_objects,
)

from .config import TrainConfig

__all__ = [
    "FAMILIES",
    "PolicyNet",
    "HTransRL",
    "HD",
    "DS",
    "NNO",
    "make_model",
    "to_tensors",
    "beta_distribution",
    "parameter_count",
]

Tensors = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]


def to_tensors(obs: EncodedObservation) -> Tensors:
    """Model input tensors (float32 features, bool masks) of a flat batch of observations, trimmed."""
    obs = trim_objects(obs)
    return (
        torch.from_numpy(np.ascontiguousarray(obs.self_state, np.float32)),
        torch.from_numpy(np.ascontiguousarray(obs.corridors, np.float32)),
        torch.from_numpy(np.ascontiguousarray(obs.corridor_valid, bool)),
        torch.from_numpy(np.ascontiguousarray(obs.objects, np.float32)),
        torch.from_numpy(np.ascontiguousarray(obs.object_valid, bool)),
    )


def beta_distribution(alpha: torch.Tensor, beta: torch.Tensor) -> Beta:
    """Independent Beta distributions over the 3 action components (argument validation off: it costs
    time on every call and the inputs are > 1 by construction)."""
    return Beta(alpha, beta, validate_args=False)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


class Embedding(nn.Module):
    """Token MLP: in_dim -> hidden (ReLU) -> d_model, then the output normalisation ``norm``
    (layernorm; softmax as in the paper; or none)."""

    def __init__(self, in_dim: int, hidden: tuple[int, ...], d_model: int, norm: str):
        super().__init__()
        dims = (in_dim, *hidden)
        layers: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            layers += [nn.Linear(a, b), nn.ReLU()]
        layers.append(nn.Linear(dims[-1], d_model))
        self.mlp = nn.Sequential(*layers)
        self.norm = {
            "layernorm": nn.LayerNorm(d_model),
            "softmax": nn.Softmax(dim=-1),
            "none": nn.Identity(),
        }[norm]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(self.mlp(x))


class Attention(nn.Module):
    """Multi-head scaled dot-product attention of queries (B, Lq, d) over keys/values (B, Lk, d), keys with
    ``pad`` (B, Lk) True ignored.  Batch-first throughout (cheaper on CPU than nn.MultiheadAttention's
    sequence-first packed projection); same parameter count as nn.MultiheadAttention."""

    def __init__(self, d_model: int, n_heads: int):
        super().__init__()
        self.n_heads = n_heads
        self.q = nn.Linear(d_model, d_model)
        self.kv = nn.Linear(d_model, 2 * d_model)
        self.out = nn.Linear(d_model, d_model)

    def forward(self, query: torch.Tensor, memory: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
        b, lq, d = query.shape
        h = self.n_heads
        q = self.q(query).view(b, lq, h, d // h).transpose(1, 2)
        k, v = self.kv(memory).view(b, -1, 2, h, d // h).permute(2, 0, 3, 1, 4)
        o = F.scaled_dot_product_attention(q, k, v, attn_mask=~pad[:, None, None, :])
        return self.out(o.transpose(1, 2).reshape(b, lq, d))


class EncoderLayer(nn.Module):
    """Post-norm transformer encoder layer (paper: multi-head self-attention, add & norm, position-wise
    feed-forward, add & norm), no dropout."""

    def __init__(self, d_model: int, n_heads: int, ffn_dim: int):
        super().__init__()
        self.attn = Attention(d_model, n_heads)
        self.norm1 = nn.LayerNorm(d_model)
        self.ff = nn.Sequential(nn.Linear(d_model, ffn_dim), nn.ReLU(), nn.Linear(ffn_dim, d_model))
        self.norm2 = nn.LayerNorm(d_model)

    def forward(self, x: torch.Tensor, memory: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
        x = self.norm1(x + self.attn(x, memory, pad))
        return self.norm2(x + self.ff(x))


class DecoderLayer(EncoderLayer):
    """Paper decoder: the queries attend to the encoder output (keys/values) with its padding mask, add &
    norm, then feed-forward, add & norm.  No self-attention sub-layer: the query is a single token."""


def _mlp_init(module: nn.Module, gain: float = math.sqrt(2.0)) -> None:
    """Orthogonal weights, zero biases (CleanRL's layer_init) on every Linear of ``module``."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.orthogonal_(m.weight, gain)
            nn.init.zeros_(m.bias)


class PolicyNet(nn.Module):
    """Embeddings + actor-critic head shared by every family; subclasses implement :meth:`features`."""

    def __init__(self, config: TrainConfig, one_hot: bool):
        super().__init__()
        d, h, norm = config.d_model, config.embed_hidden, config.embed_norm
        self.one_hot = one_hot
        self.self_embed = Embedding(SELF_DIM, h, d, norm)
        self.corridor_embed = Embedding(CORRIDOR_DIM + (CORRIDOR_TOKENS if one_hot else 0), h, d, norm)
        self.object_embed = Embedding(OBJECT_DIM, h, d, norm)
        dims = (d, *config.head_hidden)
        layers: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            layers += [nn.Linear(a, b), nn.ReLU()]
        self.head = nn.Sequential(*layers)
        self.policy_out = nn.Linear(dims[-1], 6)  # 3 x (alpha, beta) logits
        self.value_out = nn.Linear(dims[-1], 1)
        self.register_buffer("order", torch.eye(CORRIDOR_TOKENS), persistent=False)

    def init_weights(self) -> None:
        """Orthogonal init (gain sqrt 2) on the embeddings and head; 0.01 on the policy output so the
        initial Beta distributions are all nearly Beta(1.69, 1.69); 1 on the value output."""
        _mlp_init(self.self_embed)
        _mlp_init(self.corridor_embed)
        _mlp_init(self.object_embed)
        _mlp_init(self.head)
        _mlp_init(self.policy_out, 0.01)
        _mlp_init(self.value_out, 1.0)
        if hasattr(self, "query_embed"):
            _mlp_init(self.query_embed)

    def tokens(self, self_state, corridors, corridor_valid, objects, object_valid):
        """Embedded tokens [self, 4 corridors, K objects] (B, 5 + K, d) and the key padding mask (True =
        ignore), with the self token always valid."""
        if self.one_hot:
            corridors = torch.cat([corridors, self.order.expand(corridors.shape[0], -1, -1)], dim=-1)
        x = torch.cat(
            [
                self.self_embed(self_state)[:, None],
                self.corridor_embed(corridors),
                self.object_embed(objects),
            ],
            dim=1,
        )
        valid = torch.cat([torch.ones_like(corridor_valid[:, :1]), corridor_valid, object_valid], dim=1)
        return x, ~valid

    def features(self, self_state, corridors, corridor_valid, objects, object_valid) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, self_state, corridors, corridor_valid, objects, object_valid):
        """-> alpha (B, 3), beta (B, 3), value (B,)."""
        h = self.head(self.features(self_state, corridors, corridor_valid, objects, object_valid))
        ab = F.softplus(self.policy_out(h)) + 1.0
        return ab[:, :3], ab[:, 3:], self.value_out(h)[:, 0]

    @staticmethod
    def deterministic(alpha: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
        """The deterministic action: the Beta mean alpha / (alpha + beta)."""
        return alpha / (alpha + beta)


class HTransRL(PolicyNet):
    """2 encoder layers over [self, corridors, objects], then 2 decoder layers whose single query is the
    separate self-state embedding H^dec."""

    def __init__(self, config: TrainConfig, one_hot: bool, n_encoders: int, n_decoders: int):
        super().__init__(config, one_hot)
        d = config.d_model
        self.query_embed = Embedding(SELF_DIM, config.embed_hidden, d, config.embed_norm)
        self.encoders = nn.ModuleList(
            [EncoderLayer(d, config.n_heads, config.ffn_dim) for _ in range(n_encoders)]
        )
        self.decoders = nn.ModuleList(
            [DecoderLayer(d, config.n_heads, config.ffn_dim) for _ in range(n_decoders)]
        )

    def features(self, self_state, corridors, corridor_valid, objects, object_valid):
        x, pad = self.tokens(self_state, corridors, corridor_valid, objects, object_valid)
        for layer in self.encoders:
            x = layer(x, x, pad)
        q = self.query_embed(self_state)[:, None]
        for layer in self.decoders:
            q = layer(q, x, pad)
        return q[:, 0]


class HD(HTransRL):
    """Decoder only: ``hd_decoders`` decoder layers attend straight to the embedded tokens."""

    def __init__(self, config: TrainConfig, one_hot: bool):
        super().__init__(config, one_hot, 0, config.hd_decoders)


class DS(PolicyNet):
    """Deep Sets: masked mean and max pooling of the embedded tokens, concatenated with the self embedding,
    then rho = Linear + ReLU into the head."""

    def __init__(self, config: TrainConfig, one_hot: bool):
        super().__init__(config, one_hot)
        self.rho = nn.Sequential(nn.Linear(3 * config.d_model, config.d_model), nn.ReLU())

    def init_weights(self) -> None:
        super().init_weights()
        _mlp_init(self.rho)

    def features(self, self_state, corridors, corridor_valid, objects, object_valid):
        x, pad = self.tokens(self_state, corridors, corridor_valid, objects, object_valid)
        keep = (~pad)[..., None]
        mean = (x * keep).sum(dim=1) / keep.sum(dim=1)
        top = x.masked_fill(~keep, float("-inf")).amax(dim=1)
        return self.rho(torch.cat([x[:, 0], mean, top], dim=-1))


class NNO(PolicyNet):
    """Nearest-neighbour observation: the ``nno_objects`` nearest objects (by the distance feature, so the
    input order does not matter except among objects at exactly equal distance), zero embeddings for
    missing ones and for absent corridors, all tokens concatenated with the self embedding into Linear +
    ReLU; no transformer."""

    DISTANCE = OBJECT_DIM - 1  # distance / sensing radius column of an object token

    def __init__(self, config: TrainConfig, one_hot: bool):
        super().__init__(config, one_hot)
        self.n = config.nno_objects
        self.rho = nn.Sequential(
            nn.Linear((1 + CORRIDOR_TOKENS + self.n) * config.d_model, config.d_model), nn.ReLU()
        )

    def init_weights(self) -> None:
        super().init_weights()
        _mlp_init(self.rho)

    def features(self, self_state, corridors, corridor_valid, objects, object_valid):
        b, k = objects.shape[0], objects.shape[1]
        if k < self.n:  # zero-pad to n objects
            objects = torch.cat([objects, objects.new_zeros(b, self.n - k, OBJECT_DIM)], dim=1)
            object_valid = torch.cat([object_valid, object_valid.new_zeros(b, self.n - k)], dim=1)
        dist = objects[..., self.DISTANCE].masked_fill(~object_valid, float("inf"))
        # Each object's rank in a stable nearest-first sort (ties keep the encoder's order), by pairwise
        # comparison: the same selection as torch.sort(stable=True), and it exports to ONNX (sort does not).
        k = dist.shape[1]
        before = torch.ones(k, k, dtype=torch.bool, device=dist.device).tril(-1)  # [i, j]: j precedes i
        closer = (dist[:, None, :] < dist[:, :, None]) | ((dist[:, None, :] == dist[:, :, None]) & before)
        rank = closer.sum(dim=2)  # (B, K)
        pick = (rank[:, None, :] == torch.arange(self.n, device=dist.device)[None, :, None]).to(objects.dtype)
        objects = pick @ objects  # (B, n, OBJECT_DIM)
        object_valid = (pick @ object_valid.to(objects.dtype)[..., None])[..., 0] > 0.5
        x, pad = self.tokens(self_state, corridors, corridor_valid, objects, object_valid)
        return self.rho((x * (~pad)[..., None]).flatten(1))


FAMILIES = ("HTransRL", "HD", "DS", "NNO")


def make_model(family: str, config: TrainConfig) -> PolicyNet:
    """Build e.g. "HTransRL-T", "HD-F", "DS-F", "NNO-T" with ``config``'s sizes, initialised."""
    name, _, variant = family.rpartition("-")
    if name not in FAMILIES or variant not in ("T", "F"):
        raise ValueError(f"model must be one of {', '.join(f + '-T/-F' for f in FAMILIES)}, got {family!r}")
    one_hot = variant == "T"
    if name == "HTransRL":
        model: PolicyNet = HTransRL(config, one_hot, config.n_encoders, config.n_decoders)
    else:
        model = {"HD": HD, "DS": DS, "NNO": NNO}[name](config, one_hot)
    model.init_weights()
    return model
