"""Map heads: semantic BEV map on the exact target grid, for training supervision only.

Two variants, chosen by what the backend's `SceneRepr` carries:

- `GaussianMapHead` (Gaussian backend): probabilistic Gaussian superposition, paper App. A, Eqs. 8-10.
  No parameters: the map is a function of the Gaussians, so its gradient shapes them.
- `ConvMapHead` (dense backends): convolutions on `repr.bev`, then bilinear sampling at the target
  cell centres (the dense grid covers x, y in [-32, 32] m; the target only the forward half).

Both return log-probabilities [B, 7, Hb, Wb] (class 0 background, then contract classes 1..6) and
use the same loss: CE + Lovász-softmax (GaussianFormer-2's 10 : 1, scaled by DiffusionDrive's BEV
weight 14). The Planner skips them at inference (`build_map=False`).

Notation (App. A): m_i mean, s_i scale, r_i rotation (sin, cos), a_i opacity (existence prior),
c_i semantic logits of Gaussian i; x a pixel centre.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from pydantic import Field
from torch import nn
from torch.utils.checkpoint import checkpoint

from gfexp.configbase import Strict
from gfexp.data.contract import BEV_RANGE_M, NUM_BEV_CLASSES, Preset
from gfexp.models.heads.base import parse_params
from gfexp.models.losses import lovasz_softmax, nll_from_log_probs
from gfexp.models.repr import GaussianSet, ReprSpec, SceneRepr
from gfexp.world.raster import bev_grid


def target_grid_centres(preset: Preset) -> torch.Tensor:
    """Metric centres of the contract's `bev_semantic` cells, from the one grid definition the
    rasteriser also paints with (`gfexp.world.raster.bev_grid`): rows x from 0 to 32 m forward,
    columns y from -32 m (column 0, right) to +32 m (left).

    Returns:
        [Hb, Wb, 2] (x, y) metres, ego frame.
    """
    xs, ys = bev_grid(preset).centres()
    x, y = torch.as_tensor(xs, dtype=torch.float32), torch.as_tensor(ys, dtype=torch.float32)
    return torch.stack(torch.meshgrid(x, y, indexing="ij"), dim=-1)


class MapLossParams(Strict):
    """Map loss weights (`model.map_params.*`). All UNVERIFIED for GaussianFusion (REFERENCE §1.4, §6)."""

    ce_weight: float = 10.0  # GaussianFormer-2's CE weight (ratio to Lovász)
    lovasz_weight: float = 1.0  # GaussianFormer-2's Lovász weight
    bev_weight: float = 14.0  # DiffusionDrive's BEV semantic weight, applied to the CE term's scale
    # Gaussian superposition only:
    chunk_pixels: int = Field(2048, ge=1)  # pixels at once: memory ~ 8 x [B, P, chunk] floats
    checkpoint_chunks: bool = True  # recompute chunks in backward instead of storing them
    opacity_in_background: bool = False  # p_b = prod(1 - a_i alpha_i) instead of App. A's prod(1 - alpha_i)
    eps: float = 1e-6  # clamps alpha below 1 and 1 - p_b above eps
    # Conv decoder only:
    hidden: int = 64  # TransFuser's BEV head width


def map_loss(log_probs: torch.Tensor, labels: torch.Tensor, p: MapLossParams) -> dict[str, torch.Tensor]:
    """bev_weight * (CE + lovasz_weight / ce_weight * Lovász): the CE term keeps DD's scale of 14.

    Args:
        log_probs: [B, 7, Hb, Wb]; labels: [B, Hb, Wb] int64.
    """
    ce = nll_from_log_probs(log_probs.float(), labels)
    lov = lovasz_softmax(log_probs.float().exp(), labels)
    scale = p.bev_weight / p.ce_weight
    return {"map_ce": scale * p.ce_weight * ce, "map_lovasz": scale * p.lovasz_weight * lov}


def inverse_covariance(scales: torch.Tensor, rot: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Entries (a, b, c) of Sigma^-1 = [[a, b], [b, c]] with Sigma = R S S^T R^T (Eq. 8).

    R = [[cos, -sin], [sin, cos]], so Sigma^-1 = R diag(1/s_0^2, 1/s_1^2) R^T. Shapes [B, P].
    """
    sin, cos = rot[..., 0], rot[..., 1]
    i0, i1 = scales[..., 0] ** -2, scales[..., 1] ** -2
    return cos**2 * i0 + sin**2 * i1, sin * cos * (i0 - i1), sin**2 * i0 + cos**2 * i1


def _superpose_chunk(means, scales, rot, logits, opacity, xy, opacity_in_background: bool, eps: float):
    """App. A Eqs. 8-10 for one chunk of pixels. Shapes: Gaussians [B, P, *], xy [q, 2] -> [B, q, C+1]."""
    a, b, c = (t[..., None] for t in inverse_covariance(scales, rot))  # [B, P, 1]
    dx = xy[:, 0] - means[..., 0:1]  # [B, P, q] x - m_i
    dy = xy[:, 1] - means[..., 1:2]
    alpha = torch.exp(-0.5 * (a * dx * dx + 2 * b * dx * dy + c * dy * dy))  # Eq. 8
    # Eq. 9: p(x|G_i) a_i up to the constant (2 pi)^-1, which cancels in the ratio; |Sigma|^1/2 = s_0 s_1.
    w = alpha * (opacity / (scales[..., 0] * scales[..., 1]))[..., None]
    o = torch.bmm(w.transpose(1, 2), logits) / (w.sum(1)[..., None] + eps)  # [B, q, C]
    a_bg = alpha * opacity[..., None] if opacity_in_background else alpha
    log_pb = torch.log1p(-a_bg.clamp(max=1 - eps)).sum(1)  # Eq. 10: log prod(1 - alpha_i), [B, q]
    log_fg = torch.log((-torch.expm1(log_pb)).clamp(min=eps))  # log(1 - p_b)
    log_pf = log_fg[..., None] + torch.log_softmax(o, dim=-1)  # log((1 - p_b) softmax(o))
    return torch.cat([log_pb[..., None], log_pf], dim=-1)


def gaussian_superposition(g: GaussianSet, xy: torch.Tensor, *, chunk_pixels: int = 2048,
                           opacity_in_background: bool = False, eps: float = 1e-6,
                           use_checkpoint: bool = False) -> torch.Tensor:
    """Render log [p_b; p_f] at the pixel centres `xy` (paper App. A), in float32, chunked over pixels.

    Args:
        g: Gaussians with means/scales/rotations [B, P, 2], logits [B, P, C], opacity [B, P].
        xy: [Q, 2] pixel centres, metres.
    Returns:
        [B, C+1, Q] log-probabilities (background first).
    """
    with torch.autocast(device_type=xy.device.type, enabled=False):
        args = [t.float() for t in (g.means, g.scales, g.rotations, g.logits, g.opacity)]
        out = []
        for xy_chunk in xy.float().split(chunk_pixels):
            if use_checkpoint and torch.is_grad_enabled():
                out.append(checkpoint(_superpose_chunk, *args, xy_chunk, opacity_in_background, eps,
                                      use_reentrant=False))
            else:
                out.append(_superpose_chunk(*args, xy_chunk, opacity_in_background, eps))
        return torch.cat(out, dim=1).transpose(1, 2).contiguous()


class GaussianMapHead(nn.Module):
    """Map by Gaussian superposition on the exact target grid (paper App. A). No parameters."""

    def __init__(self, spec: ReprSpec, preset: Preset, params: MapLossParams):
        super().__init__()
        if spec.gaussian_classes is not None and spec.gaussian_classes != NUM_BEV_CLASSES - 1:
            raise ValueError(f"Gaussian map needs {NUM_BEV_CLASSES - 1} foreground classes, "
                             f"the backend has {spec.gaussian_classes}")
        self.params = params
        self.bev_hw = preset.bev_hw
        self.register_buffer("centres", target_grid_centres(preset).reshape(-1, 2), persistent=False)

    def forward(self, repr: SceneRepr) -> torch.Tensor:
        """SceneRepr with `gaussians` -> [B, 7, Hb, Wb] log-probabilities."""
        p = self.params
        out = gaussian_superposition(repr.gaussians, self.centres, chunk_pixels=p.chunk_pixels,
                                     opacity_in_background=p.opacity_in_background, eps=p.eps,
                                     use_checkpoint=p.checkpoint_chunks and self.training)
        return out.reshape(out.shape[0], out.shape[1], *self.bev_hw)


class ConvMapHead(nn.Module):
    """Conv decoder on a dense BEV grid, sampled at the target cell centres (dense backends).

    `repr.bev` is [B, Cb, Hg, Wg] over x, y in [-32, 32] m with rows along x and columns along y,
    both increasing (the LiDAR BEV's [x-bin, y-bin] order).
    """

    def __init__(self, spec: ReprSpec, preset: Preset, params: MapLossParams):
        super().__init__()
        if spec.bev_channels is None:
            raise ValueError("a conv map head needs a backend that produces `bev`")
        h = params.hidden
        self.params = params
        self.decoder = nn.Sequential(
            nn.Conv2d(spec.bev_channels, h, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(h, h, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(h, NUM_BEV_CLASSES, 1))
        centres = target_grid_centres(preset)  # [Hb, Wb, 2] (x, y)
        lidar_range = BEV_RANGE_M  # the dense grid's half-width (same 32 m as the LiDAR square)
        # grid_sample wants (column coordinate, row coordinate) in [-1, 1]: (y, x) normalised.
        grid = torch.stack([centres[..., 1], centres[..., 0]], dim=-1) / lidar_range
        self.register_buffer("grid", grid[None], persistent=False)

    def forward(self, repr: SceneRepr) -> torch.Tensor:
        """SceneRepr with `bev` -> [B, 7, Hb, Wb] log-probabilities."""
        logits = self.decoder(repr.bev)
        grid = self.grid.expand(logits.shape[0], -1, -1, -1).to(logits.dtype)
        sampled = F.grid_sample(logits, grid, mode="bilinear", align_corners=False)
        return torch.log_softmax(sampled.float(), dim=1)


def build_map_head(spec: ReprSpec, preset: Preset, params: dict, *,
                   prefix: str = "model.map_params") -> nn.Module:
    """Gaussian superposition when the backend produces Gaussians, else the conv decoder on `bev`."""
    p = parse_params(MapLossParams, params, prefix=prefix)
    if spec.num_gaussians is not None:
        return GaussianMapHead(spec, preset, p)
    return ConvMapHead(spec, preset, p)
