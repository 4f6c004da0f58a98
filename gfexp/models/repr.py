"""What flows between the parts of a Planner: backbones -> fusion -> SceneRepr -> heads.

Every fusion backend returns a `SceneRepr`, and every head consumes only a `SceneRepr`, so any head
runs on any backend (the fairness the paper's tables rely on). A backend reports its `ReprSpec`
at construction, and heads are built from that spec, never from literal shapes.

Notation (per batch element): N tokens of width D at BEV positions (ego frame, metres; x forward,
y left); P Gaussians; C foreground semantic classes (6: contract classes 1..6).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch


@dataclass
class GaussianSet:
    """2D Gaussians in the BEV plane (paper Sec. 3.1, App. A)."""

    means: torch.Tensor  # [B, P, 2] metres, ego frame
    scales: torch.Tensor  # [B, P, 2] metres, > 0
    rotations: torch.Tensor  # [B, P, 2] (sin, cos), unit norm
    logits: torch.Tensor  # [B, P, C] semantic logits over the foreground classes
    opacity: torch.Tensor  # [B, P] existence prior a_i in (0, 1)


@dataclass
class SceneRepr:
    tokens: torch.Tensor  # [B, N, D] scene tokens the heads attend to
    positions: torch.Tensor  # [B, N, 2] BEV position of each token (metres, ego frame)
    status: torch.Tensor  # [B, 8] the raw ego status feature (heads decide how to inject it)
    bev: torch.Tensor | None = None  # [B, Cb, Hg, Wg] dense BEV grid over x, y in [-32, 32] m (dense backends)
    gaussians: GaussianSet | None = None  # Gaussian backend only
    extras: dict[str, torch.Tensor] = field(default_factory=dict)  # backend-specific, for visualisation
    # The Gaussians after each encoder block, first to last (the last is `gaussians`), with their
    # gradients: the map loss of every block (`model.map_params.block_decay`). Gaussian backend only.
    block_gaussians: list[GaussianSet] = field(default_factory=list)


@dataclass(frozen=True)
class ReprSpec:
    """The shape contract a backend promises; heads are built from it."""

    dim: int  # D
    num_tokens: int  # N
    bev_channels: int | None = None  # Cb when `bev` is produced
    bev_hw: tuple[int, int] | None = None  # (Hg, Wg)
    num_gaussians: int | None = None  # P when `gaussians` is produced
    gaussian_classes: int | None = None  # C


@dataclass
class PlannerOutput:
    trajectory: torch.Tensor  # [B, 8, 3] (x, y, heading), current ego frame: the plan
    candidates: torch.Tensor | None = None  # [B, K, 8, 3] per-anchor trajectories of the last stage
    scores: torch.Tensor | None = None  # [B, K] classification logits of the candidates
    stages: list = field(default_factory=list)  # per-stage (candidates, scores) for the cascade loss
    # per-candidate logits by name, [B, K] each: the scorer head's sub-scores (nc, dac, ...), its
    # learned total ('epdms') and imitation score ('imitation')
    sub_scores: dict = field(default_factory=dict)
    bev_logits: torch.Tensor | None = None  # [B, 7, Hb, Wb] map prediction on the target grid (training only)
    bev_probs: torch.Tensor | None = None  # [B, 7, Hb, Wb] when the head produces probabilities (Gaussian map)
    bev_block_logits: list = field(default_factory=list)  # earlier blocks' maps, first to last (block_decay)
    agent_boxes: torch.Tensor | None = None  # [B, 30, 5]
    agent_logits: torch.Tensor | None = None  # [B, 30]
