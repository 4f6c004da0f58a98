"""Deformable attention in pure torch (grid_sample), and the aggregation modules built on it.

`ms_deform_attn` keeps the standard signature of Deformable DETR's CUDA op (DESIGN.md, Models), so
a fused kernel can later be checked against it; it is one function so the FLOP counter can
register a formula for it. On top of it:

- `MSDeformAttn`: Deformable DETR attention, sampling offsets and weights predicted from the query
  around a reference point (the `bev` backend's LiDAR attention).
- `DeformableAggregation`: features at *given* key points (Sparse4D / GaussianFormer style), one
  weight per group x view x level x point, softmaxed jointly over views, levels and points with the
  invalid points masked out (paper Eq. 1 and 3: the sum over query points).
- `MultiViewDeformAttn`: the multi-view wrapper, which projects 3D ego points into every camera with
  `lidar2img`, masks points behind a camera or outside its image, then aggregates.

Notation: B batch, Q queries, M heads (groups), C channels per head, L levels, P points per level
(K key points), V views, S = sum_l H_l W_l flattened positions. Locations are (x, y) = (column,
row) normalised to [0, 1] over the map, as in Deformable DETR; with align_corners=False, 0 and 1
are the outer edges of the map.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def ms_deform_attn(value: torch.Tensor, spatial_shapes: torch.Tensor, level_start_index: torch.Tensor,
                   sampling_locations: torch.Tensor, attention_weights: torch.Tensor) -> torch.Tensor:
    """Multi-scale deformable attention, bilinear sampling with zero padding.

    Args:
        value: [B, S, M, C] the L maps flattened row-major and concatenated.
        spatial_shapes: [L, 2] int (H_l, W_l).
        level_start_index: [L] int, offset of level l in S.
        sampling_locations: [B, Q, M, L, P, 2] (x, y) in [0, 1].
        attention_weights: [B, Q, M, L, P] (already normalised by the caller).

    Returns:
        [B, Q, M * C]: sum over levels and points of weight x bilinear sample.
    """
    b, _, m, c = value.shape
    q, p = sampling_locations.shape[1], sampling_locations.shape[4]
    grids = 2.0 * sampling_locations - 1.0  # grid_sample wants [-1, 1]
    out = value.new_zeros(b * m, c, q)
    for lvl, (h, w) in enumerate(spatial_shapes.tolist()):
        start = int(level_start_index[lvl])
        v = value[:, start:start + h * w].permute(0, 2, 3, 1).reshape(b * m, c, h, w)
        g = grids[:, :, :, lvl].transpose(1, 2).reshape(b * m, q, p, 2)
        sampled = F.grid_sample(v, g, mode="bilinear", padding_mode="zeros", align_corners=False)  # [BM, C, Q, P]
        weight = attention_weights[:, :, :, lvl].transpose(1, 2).reshape(b * m, 1, q, p)
        out = out + (sampled * weight).sum(-1)
    return out.view(b, m, c, q).permute(0, 3, 1, 2).reshape(b, q, m * c)


def flatten_levels(maps: list[torch.Tensor], num_heads: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """L maps [N, D, H_l, W_l] -> (value [N, S, M, D / M], spatial_shapes [L, 2], level_start_index [L])."""
    shapes = torch.tensor([m.shape[-2:] for m in maps], dtype=torch.long, device=maps[0].device)
    starts = torch.cat([shapes.new_zeros(1), (shapes[:, 0] * shapes[:, 1]).cumsum(0)[:-1]])
    n, d = maps[0].shape[:2]
    value = torch.cat([m.flatten(2) for m in maps], dim=2).transpose(1, 2)  # [N, S, D]
    return value.reshape(n, -1, num_heads, d // num_heads), shapes, starts


class MSDeformAttn(nn.Module):
    """Deformable DETR attention (Zhu et al. 2021): per head, level and point an offset and a weight.

    Offsets are in units of the level's cells around the reference point; weights are softmaxed
    over levels x points per head.
    """

    def __init__(self, *, dim: int, num_heads: int, num_levels: int, num_points: int):
        super().__init__()
        self.m, self.l, self.p = num_heads, num_levels, num_points
        self.sampling_offsets = nn.Linear(dim, num_heads * num_levels * num_points * 2)
        self.attention_weights = nn.Linear(dim, num_heads * num_levels * num_points)
        self.value_proj = nn.Linear(dim, dim)
        self.output_proj = nn.Linear(dim, dim)
        self._reset()

    def _reset(self) -> None:
        # Start from a ring: head h looks along direction 2*pi*h/M, point k at k+1 cells.
        nn.init.zeros_(self.sampling_offsets.weight)
        angle = torch.arange(self.m, dtype=torch.float32) * (2 * math.pi / self.m)
        ring = torch.stack([angle.cos(), angle.sin()], -1)
        ring = ring / ring.abs().max(-1, keepdim=True).values
        bias = ring[:, None, None, :] * torch.arange(1, self.p + 1, dtype=torch.float32)[None, None, :, None]
        with torch.no_grad():
            self.sampling_offsets.bias.copy_(bias.expand(self.m, self.l, self.p, 2).flatten())
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)

    def forward(self, query: torch.Tensor, reference: torch.Tensor, value: torch.Tensor,
                spatial_shapes: torch.Tensor, level_start_index: torch.Tensor) -> torch.Tensor:
        """query [B, Q, D], reference [B, Q, 2] (x, y) in [0, 1], value [B, S, D] -> [B, Q, D]."""
        b, q, _ = query.shape
        v = self.value_proj(value).view(b, value.shape[1], self.m, -1)
        offsets = self.sampling_offsets(query).view(b, q, self.m, self.l, self.p, 2)
        cells = spatial_shapes.flip(-1).to(query.dtype)  # (W_l, H_l): offsets are in cells
        loc = reference[:, :, None, None, None, :] + offsets / cells[None, None, None, :, None, :]
        weights = self.attention_weights(query).view(b, q, self.m, self.l * self.p).softmax(-1)
        out = ms_deform_attn(v, spatial_shapes, level_start_index, loc, weights.view(b, q, self.m, self.l, self.p))
        return self.output_proj(out)


class DeformableAggregation(nn.Module):
    """Features at given key points, weighted jointly over views x levels x points per group.

    f' = W_o sum_{v, l, k} softmax_{v,l,k}(w(q))_{g, v, l, k} * M_l^v(p_{v,k})   (paper Eq. 1 / 3)
    with the logits of invalid points (behind a camera, outside its image or map) set to -inf.
    """

    def __init__(self, *, dim: int, num_groups: int, num_levels: int, num_points: int, num_views: int = 1):
        super().__init__()
        if dim % num_groups:
            raise ValueError(f"dim {dim} is not divisible by num_groups {num_groups}")
        self.g, self.v, self.l, self.k = num_groups, num_views, num_levels, num_points
        self.weights = nn.Linear(dim, num_groups * num_views * num_levels * num_points)
        self.output_proj = nn.Linear(dim, dim)
        nn.init.zeros_(self.weights.weight)  # uniform weights over the valid points at the start
        nn.init.zeros_(self.weights.bias)

    def forward(self, query: torch.Tensor, points: torch.Tensor, valid: torch.Tensor, value: torch.Tensor,
                spatial_shapes: torch.Tensor, level_start_index: torch.Tensor) -> torch.Tensor:
        """Aggregate.

        Args:
            query: [B, Q, D] (feature + positional embedding) predicting the weights.
            points: [B, V, Q, K, 2] (x, y) in [0, 1] on each view's maps.
            valid: [B, V, Q, K] bool.
            value: [B * V, S, M, D / M] from `flatten_levels` over the views' maps.

        Returns:
            [B, Q, D]; a query with no valid point gets the output projection's bias only.
        """
        b, q, _ = query.shape
        logits = self.weights(query).view(b, q, self.g, self.v, self.l, self.k)
        mask = valid.permute(0, 2, 1, 3)[:, :, None, :, None, :]  # [B, Q, 1, V, 1, K]
        # A finite fill instead of -inf: an all-masked row then softmaxes to uniform and is zeroed
        # by the mask, instead of producing NaN in forward and backward.
        logits = logits.masked_fill(~mask, torch.finfo(logits.dtype).min)
        w = logits.flatten(3).softmax(-1).view_as(logits) * mask
        w = w.permute(0, 3, 1, 2, 4, 5).reshape(b * self.v, q, self.g, self.l, self.k)
        loc = points.reshape(b * self.v, q, 1, 1, self.k, 2).expand(-1, -1, self.g, self.l, -1, -1)
        out = ms_deform_attn(value, spatial_shapes, level_start_index, loc, w)
        return self.output_proj(out.view(b, self.v, q, -1).sum(1))


def project_points(points: torch.Tensor, lidar2img: torch.Tensor, image_hw: tuple[int, int],
                   eps: float = 1e-5) -> tuple[torch.Tensor, torch.Tensor]:
    """Project ego-frame 3D points into every view.

    Args:
        points: [B, Q, K, 3] ego frame (x forward, y left, z up), metres.
        lidar2img: [B, V, 4, 4], (x, y, z, 1) -> (u d, v d, d, 1) in pixels.
        image_hw: (H, W) of the images the matrices refer to.

    Returns:
        (uv [B, V, Q, K, 2] in [0, 1] as (u / W, v / H), valid [B, V, Q, K] bool: depth > eps and
        inside the image).
    """
    b, q, k, _ = points.shape
    homo = torch.cat([points, torch.ones_like(points[..., :1])], -1).view(b, 1, q * k, 4)
    cam = homo @ lidar2img.transpose(-1, -2)  # [B, V, QK, 4]
    depth = cam[..., 2:3]
    uv = cam[..., :2] / depth.clamp(min=eps)
    uv = uv / torch.tensor([image_hw[1], image_hw[0]], dtype=uv.dtype, device=uv.device)
    valid = (depth[..., 0] > eps) & (uv >= 0).all(-1) & (uv <= 1).all(-1)
    v = lidar2img.shape[1]
    return uv.view(b, v, q, k, 2), valid.view(b, v, q, k)


def bev_points_to_grid(points: torch.Tensor, range_m: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Ego (x, y) points [B, Q, K, 2] -> locations on a LiDAR-layout BEV map ([.., x-bin, y-bin]
    over x, y in [-range_m, range_m]) as (loc [B, 1, Q, K, 2], valid [B, 1, Q, K]).

    The map's rows index x and its columns y, so the (column, row) location is (y, x) rescaled.
    """
    loc = (points.flip(-1) + range_m) / (2 * range_m)
    valid = (loc >= 0).all(-1) & (loc <= 1).all(-1)
    return loc[:, None], valid[:, None]


def lift_pillars(points: torch.Tensor, z_top: torch.Tensor, z_min: float, num_pillar: int) -> torch.Tensor:
    """Lift 2D points to pillars: n_p heights uniform from z_min (bottom) to z_top (paper Sec. 3.2 ICA).

    Args:
        points: [B, Q, K, 2] ego (x, y).
        z_top: [B, Q] (or broadcastable) top of each query's pillars, metres.

    Returns:
        [B, Q, K * n_p, 3], pillar-major within each 2D point.
    """
    b, q, k, _ = points.shape
    frac = torch.linspace(0.0, 1.0, num_pillar, dtype=points.dtype, device=points.device)
    z = z_min + (z_top.expand(b, q)[..., None] - z_min) * frac  # [B, Q, n_p]
    xy = points[:, :, :, None, :].expand(b, q, k, num_pillar, 2)
    z = z[:, :, None, :, None].expand(b, q, k, num_pillar, 1)
    return torch.cat([xy, z], -1).reshape(b, q, k * num_pillar, 3)


class MultiViewDeformAttn(DeformableAggregation):
    """The multi-view wrapper: 3D ego points -> every camera (lidar2img) -> masked joint softmax."""

    def forward_3d(self, query: torch.Tensor, points3d: torch.Tensor, lidar2img: torch.Tensor,
                   image_hw: tuple[int, int], value: torch.Tensor, spatial_shapes: torch.Tensor,
                   level_start_index: torch.Tensor) -> torch.Tensor:
        """query [B, Q, D], points3d [B, Q, K, 3], lidar2img [B, V, 4, 4], value [B * V, S, M, C] -> [B, Q, D]."""
        uv, valid = project_points(points3d, lidar2img, image_hw)
        return self.forward(query, uv, valid, value, spatial_shapes, level_start_index)
