"""The `Head` interface and the small building blocks every head shares.

A head is built from the `ReprSpec` its backend promises plus keyword-only knobs, and consumes only a
`SceneRepr`, so every head runs on every backend. Call order, per batch:

    head = HEAD.get(name).from_config(params, spec, anchors=...)   # once
    out = head(repr)                  # -> PlannerOutput (trajectory, candidates, scores, stages)
    losses = head.loss(out, targets)  # -> {"name": scalar tensor, ...}, already weighted

Config-to-args mapping lives in one place per head: its pydantic `Params` model, whose field names
are the dotted keys `model.head.params.<field>` that sweeps set.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import torch
from torch import nn

from gfexp.configbase import Strict, parse_block
from gfexp.data.contract import STATUS_DIM, Targets
from gfexp.models.repr import PlannerOutput, ReprSpec, SceneRepr


def parse_params(model: type[Strict], params: dict[str, Any], *, prefix: str,
                 file: str | None = None) -> Strict:
    """Validate a params dict against `model`; errors name the dotted key, the value and the choices."""
    return parse_block(model, params, key=prefix, file=file)


def sine_embed(xy: torch.Tensor, num_feats: int = 64, range_m: float = 32.0,
               temperature: float = 10000.0) -> torch.Tensor:
    """Sinusoidal embedding of BEV coordinates, DAB-DETR style (docs/reference.md §1.5).

    Args:
        xy: [..., 2] metres, ego frame; normalised by `range_m` before the frequencies.
        num_feats: features per coordinate (even).
    Returns:
        [..., 2 * num_feats] with the x features first, then y; (sin, cos) interleaved.
    """
    dim_t = torch.arange(num_feats, dtype=torch.float32, device=xy.device)
    dim_t = temperature ** (2 * torch.div(dim_t, 2, rounding_mode="floor") / num_feats)
    pos = (xy.float() / range_m)[..., None] * (2 * math.pi) / dim_t  # [..., 2, F]
    emb = torch.stack([pos[..., 0::2].sin(), pos[..., 1::2].cos()], dim=-1).flatten(-2)  # [..., 2, F]
    return emb.flatten(-2).to(xy.dtype)


def mlp(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    """Linear-ReLU-Linear, the two-layer MLP of TransFuser's heads."""
    return nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, out_dim))


def poses_from_raw(raw: torch.Tensor, xy_offset: torch.Tensor | None = None, *,
                   xy_scale: float = 1.0) -> torch.Tensor:
    """Turn a raw [..., T, 3] prediction into poses: heading = tanh * pi, xy scaled, optionally offset."""
    xy = raw[..., :2] * xy_scale if xy_scale != 1.0 else raw[..., :2]
    xy = xy if xy_offset is None else xy + xy_offset
    return torch.cat([xy, torch.tanh(raw[..., 2:3]) * math.pi], dim=-1)


class TokenMemory(nn.Module):
    """Keys/values a head attends to: tokens projected to the head width plus a position embedding.

    Args:
        token_dim: D of the backend's tokens.
        dim: the head's width.
        pos_embed: add a learned projection of the tokens' sinusoidal BEV position (a gfexp guess;
            default on, so heads see geometry even when a backend does not encode it in its tokens).
    """

    def __init__(self, token_dim: int, dim: int, *, pos_embed: bool = True):
        super().__init__()
        self.proj = nn.Identity() if token_dim == dim else nn.Linear(token_dim, dim)
        self.pos = nn.Linear(128, dim) if pos_embed else None

    def forward(self, repr: SceneRepr) -> torch.Tensor:
        """[B, N, D] tokens -> [B, N, dim]."""
        mem = self.proj(repr.tokens)
        if self.pos is not None:
            mem = mem + self.pos(sine_embed(repr.positions, 64).to(mem.dtype))
        return mem


class QueryDecoder(nn.Module):
    """TransFuser's query decoder: learned queries cross-attend, through a transformer decoder, to the
    memory plus an optional ego-status token (Linear(8 -> dim), appended to the keys).

    Args:
        dim, num_heads, ffn_dim, num_layers, dropout: the decoder (TransFuser: 256, 8, 1024, 3, 0).
        num_queries: learned queries (1 for the ego trajectory).
        status_token: append the status token to the keys.
    """

    def __init__(self, dim: int, num_heads: int, ffn_dim: int, num_layers: int, dropout: float = 0.0, *,
                 num_queries: int = 1, status_token: bool = True):
        super().__init__()
        self.status = status_encoder(dim) if status_token else None
        self.query = nn.Parameter(torch.randn(1, num_queries, dim) * 0.02)
        layer = nn.TransformerDecoderLayer(dim, num_heads, ffn_dim, dropout, batch_first=True)
        self.decoder = nn.TransformerDecoder(layer, num_layers)

    def forward(self, mem: torch.Tensor, status: torch.Tensor) -> torch.Tensor:
        """mem [B, N, dim], status [B, 8] -> decoded queries [B, num_queries, dim]."""
        if self.status is not None:
            mem = torch.cat([mem, self.status(status.to(mem.dtype))[:, None]], dim=1)
        return self.decoder(self.query.expand(mem.shape[0], -1, -1).to(mem.dtype), mem)


class Head(nn.Module, ABC):
    """A planning head: SceneRepr -> trajectory (+ candidates and scores), and its own loss.

    Subclasses set `Params` (a Strict pydantic model of their knobs) and implement `forward` and
    `loss`. `from_config` maps a params dict to constructor keywords; anchors are passed only to
    heads whose `uses_anchors` is True; such a head's Params field `vocabulary_key` says how many (`anchor_count`).
    """

    Params: ClassVar[type[Strict]]
    uses_anchors: ClassVar[bool] = False
    vocabulary_key: ClassVar[str] = "num_anchors"  # the Params field `anchor_count` reads (errors name it)

    def __init__(self, spec: ReprSpec):
        super().__init__()
        self.spec = spec

    @classmethod
    def from_config(cls, params: dict[str, Any], spec: ReprSpec | None = None, *,
                    anchors: torch.Tensor | None = None, prefix: str = "model.head.params",
                    file: str | None = None) -> "Head | Strict":
        """Validate `params` and build the head for `spec`.

        With `spec=None` it only validates (config checks before any model exists, e.g.
        `gfexp.config.check_registry_names`): it returns the params model, and error keys are
        relative to the params block (`stages`, not `model.head.params.stages`).
        """
        if spec is None:
            return parse_params(cls.Params, params or {}, prefix="", file=file)
        knobs = parse_params(cls.Params, params or {}, prefix=prefix, file=file).model_dump()
        if cls.uses_anchors:
            knobs["anchors"] = anchors
        return cls(spec, **knobs)

    @classmethod
    def anchor_count(cls, params: dict[str, Any], *, prefix: str = "model.head.params",
                     file: str | None = None) -> int | None:
        """How many trajectory anchors this head needs for `params` (its Params' `vocabulary_key`,
        the default applied), None when it uses none: the trainer clusters that many from the data."""
        if not cls.uses_anchors:
            return None
        return getattr(parse_params(cls.Params, params or {}, prefix=prefix, file=file), cls.vocabulary_key)

    def bind_data(self, datasets, **scorer) -> None:
        """Trainer hook, called once before training with the train (and val) datasets: a head whose
        loss needs per-sample targets beyond `Targets` (the scorer head's sub-scores) gets them here."""

    def step_scalars(self) -> dict[str, float]:
        """Trainer hook: extra per-step figures of the last loss call for the curves (`train/<name>`)."""
        return {}

    @abstractmethod
    def forward(self, repr: SceneRepr) -> PlannerOutput:
        """Plan from the scene representation; `trajectory` is [B, 8, 3] (x, y, heading)."""

    @abstractmethod
    def loss(self, output: PlannerOutput, targets: Targets) -> dict[str, torch.Tensor]:
        """Weighted loss terms, each a scalar tensor; the Planner sums them into "total"."""


def status_encoder(dim: int) -> nn.Linear:
    """Linear(8 -> dim) encoding of the ego status (TransFuser, docs/reference.md §2.3)."""
    return nn.Linear(STATUS_DIM, dim)
