"""Deformable attention in pure torch (grid_sample), and the aggregation modules built on it.

`ms_deform_attn` keeps the standard signature of Deformable DETR's CUDA op (DESIGN.md, Models), so
a fused kernel can later be checked against it; it is one function so the FLOP counter can
register a formula for it. `ms_deform_attn_shared` is the same op when every head and level samples
the same points (the key-point aggregations below), without materialising them per head and level.
On top of them:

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

import contextlib
import contextvars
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
    b, _, m, _ = value.shape
    q, p = sampling_locations.shape[1], sampling_locations.shape[4]
    # One affine map and one unbind for all levels: indexing level by level would make autograd
    # allocate (and zero) a full-size gradient of the locations once per level.
    grids = [g.permute(0, 2, 3, 1, 4).reshape(b * m, p, q, 2) for g in (2.0 * sampling_locations - 1.0).unbind(3)]
    return _sample_levels(value, spatial_shapes, level_start_index, grids, attention_weights)


def ms_deform_attn_shared(value: torch.Tensor, spatial_shapes: torch.Tensor, level_start_index: torch.Tensor,
                          points: torch.Tensor, attention_weights: torch.Tensor,
                          valid: torch.Tensor | None = None) -> torch.Tensor:
    """`ms_deform_attn` where every head and level samples the same points [B, Q, P, 2] (x, y) in [0, 1].

    Equal to `ms_deform_attn(value, ..., points[:, :, None, None].expand(B, Q, M, L, P, 2), weights)`
    but the locations and their gradient are never materialised per head and level.

    valid: optional [B, Q, P] bool, False at masked points, whose weights (every head's and level's)
    are then taken as 0 whatever they hold. (Sampling only the valid points is the caller's:
    `DeformableAggregation` gathers them before its softmax.)
    """
    if valid is not None:
        attention_weights = attention_weights * valid[:, :, None, None, :]
    b, _, m, _ = value.shape
    q, p = points.shape[1], points.shape[2]
    grid = (2.0 * points - 1.0).transpose(1, 2)[:, None].expand(b, m, p, q, 2).reshape(b * m, p, q, 2)
    return _sample_levels(value, spatial_shapes, level_start_index, [grid] * len(spatial_shapes),
                          attention_weights)


_DENSE = contextvars.ContextVar("gfexp_dense_sampling", default=False)


@contextlib.contextmanager
def dense_sampling():
    """Within it, `DeformableAggregation` samples every point, masked or not.

    The FLOP counter (`gfexp.eval.flops.count_flops`) runs under it: it counts the grid_sample calls
    made, and the model's cost is that of the dense op (the paper's MACs), not of how many points
    one input happens to put inside a camera.
    """
    token = _DENSE.set(True)
    try:
        yield
    finally:
        _DENSE.reset(token)


# `DeformableAggregation` gathers the valid points when at most this fraction of them (the most of
# any (batch, view) row) is valid. Multi-view aggregations mask most points: a BEV cell or a
# Gaussian projects into one or two of the three cameras, and the half of the scene behind the ego
# into none; 5-13 % of the image points were valid in the bev and gaussian backends at the tiny and
# small presets, and 6-13 % at inference at the paper preset (the LiDAR BEV aggregations, ~98 %
# valid, stay dense).
COMPACT_BELOW = 0.5


def valid_first(valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor] | None:
    """[R, N] bool -> (sel [R, E] indices into N, each row's valid ones first in order, padded to the
    largest row count E with invalid ones; keep [R, E], False at the padding), or None where some
    row has more than COMPACT_BELOW of its entries valid (sample densely then)."""
    if not valid.numel():
        return None
    count = int(valid.sum(1).max())
    if count > COMPACT_BELOW * valid.shape[1]:
        return None
    count = max(count, 1)  # a batch with no valid point samples one (weight 0) per row
    # valid points first, each row in its own order (a stable sort of the 0/1 "invalid" flags)
    sel = (~valid).to(torch.uint8).argsort(dim=1, stable=True)[:, :count]
    return sel, valid.gather(1, sel)


def _sample_gathered(value: torch.Tensor, spatial_shapes: torch.Tensor, level_start_index: torch.Tensor,
                     points: torch.Tensor, sel: torch.Tensor, weights: torch.Tensor, owner: torch.Tensor,
                     rows: int) -> torch.Tensor:
    """The points `sel` [R, E] picks from points [R, N, 2], sampled as R x E queries of one point
    with weights [R, E, M, L, 1], each added into its output row `owner` [R * E] of [rows, M * C]."""
    r, count = sel.shape
    pts = points.gather(1, sel[..., None].expand(r, count, 2))
    sampled = ms_deform_attn_shared(value, spatial_shapes, level_start_index, pts[:, :, None], weights)
    return sampled.new_zeros(rows, sampled.shape[-1]).index_add(0, owner, sampled.reshape(r * count, -1))


# Largest sampled block [n, C, q, P] one grid_sample call produces on CPU, in elements (4 MiB in fp32).
# A whole level's samples run to tens or hundreds of MiB at the paper preset; blocks above glibc's
# mmap threshold (32 MiB at most) are fresh pages that fault on every use, and even below it a
# block that outgrows the caches makes the weighting (a multiply and a sum) memory-bound. Blocks of
# this size, split over batch x heads and then over queries, were measured faster than one call per
# level on a (loaded) 2-core CPU, 1 thread: 1.2-1.4x per training step at the tiny preset (gaussian,
# bev), 1.5-1.9x per inference at the paper preset. Results are identical (each output element is
# computed by the same operations). CUDA takes each level whole.
SAMPLE_BLOCK = 1 << 20


def _sample_levels(value: torch.Tensor, spatial_shapes: torch.Tensor, level_start_index: torch.Tensor,
                   grids: list[torch.Tensor], attention_weights: torch.Tensor) -> torch.Tensor:
    """The per-level work of `ms_deform_attn`: grids[l] [B * M, P, Q, 2] in grid_sample's [-1, 1].

    Levels differ in size, so each is sampled on its own (all heads and, for the multi-view callers,
    all views batched together), in blocks of at most SAMPLE_BLOCK samples x channels on CPU; levels
    and blocks are cut with split / unbind, whose backward is a single cat / stack. (Batching all
    levels into one call by padding them to the largest map was measured 1.2-1.5x slower per
    training step: the samples, not the calls, are the cost.)

    The grids are points-major so that the samples come out [n, C, P, q] and the weighted sum over
    the points runs over an outer dim, vectorised along the queries. Queries-major, the sum over an
    innermost dim of 4 points and the multiply by strided weights took longer than grid_sample
    itself: the bev backend's LiDAR attention ran 1.6x faster points-major (paper preset,
    inference, 1 thread; training steps unchanged).
    """
    b, s, m, c = value.shape
    p, q = grids[0].shape[1], grids[0].shape[2]
    shapes = [(int(h), int(w)) for h, w in spatial_shapes.tolist()]
    sizes = [h * w for h, w in shapes]
    starts = [int(x) for x in level_start_index.tolist()]
    if starts == [sum(sizes[:i]) for i in range(len(sizes))] and sum(sizes) == s:
        values = value.split(sizes, dim=1)
    else:  # levels stored out of order or with gaps
        values = [value[:, start:start + n] for start, n in zip(starts, sizes)]
    block = b * m * c * q * p if value.is_cuda else SAMPLE_BLOCK
    n_block = max(1, block // (c * q * p))  # rows of batch x heads per call
    q_block = q if c * q * p <= block else max(1, block // (c * p))  # queries per call when one row is too big
    # Without autograd the weights are multiplied into the samples and each block is added into
    # the output in place: no block to allocate for the product, nor for cat / sum over levels.
    # (With autograd, cat and sum: in-place adds into slices would clone the gradient per block.)
    inplace = not (torch.is_grad_enabled() and any(t.requires_grad for t in (value, attention_weights, *grids)))
    # [B * M, L, 1, P, Q] in one copy: the per-level weights must be contiguous, as a strided view
    # (which reshape returns at batch 1) made multiplying them in cost more than the sampling
    weights = attention_weights.permute(0, 2, 3, 4, 1).contiguous().view(b * m, len(shapes), 1, p, q)
    out = value.new_zeros(b * m, c, q) if inplace else None
    for (h, w), v, g, weight in zip(shapes, values, grids, weights.unbind(1)):
        v = v.permute(0, 2, 3, 1).reshape(b * m, c, h, w)
        rows = []
        for i, (v_n, g_n, w_n) in enumerate(zip(v.split(n_block), g.split(n_block), weight.split(n_block))):
            cols = []
            for j, (g_q, w_q) in enumerate(zip(g_n.split(q_block, 2), w_n.split(q_block, 3))):
                sampled = F.grid_sample(v_n, g_q, mode="bilinear", padding_mode="zeros", align_corners=False)
                term = _weighted_sum(sampled, w_q, inplace)  # [n, C, q]
                if inplace:
                    out[i * n_block:(i + 1) * n_block, :, j * q_block:(j + 1) * q_block] += term
                else:
                    cols.append(term)
            if not inplace:
                rows.append(cols[0] if len(cols) == 1 else torch.cat(cols, -1))
        if not inplace:
            term = rows[0] if len(rows) == 1 else torch.cat(rows, 0)  # [B * M, C, Q]
            out = term if out is None else out + term
    return out.view(b, m, c, q).permute(0, 3, 1, 2).reshape(b, q, m * c)


def _weighted_sum(sampled: torch.Tensor, weight: torch.Tensor, inplace: bool) -> torch.Tensor:
    """Samples [n, C, P, q] x weights [n, 1, P, q] summed over the points -> [n, C, q].

    In place where allowed (not e.g. bf16 samples x fp32 weights). One point (the valid-point
    path samples one per query) is selected, not summed: a reduction over a dim of 1 costs a fill
    and a pass over the block.
    """
    fits = inplace and torch.result_type(sampled, weight) == sampled.dtype
    product = sampled.mul_(weight) if fits else sampled * weight
    return product[:, :, 0] if product.shape[2] == 1 else product.sum(2)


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
        # offsets are in cells: x 1 / (W_l, H_l), as one factor per output of the linear layer. The
        # same product broadcast over [B, Q, M, L, P, 2] took 7x longer (a strided inner loop of 2),
        # 22 ms a layer of the bev backend at the paper preset (inference, 1 thread).
        per_cell = 1.0 / spatial_shapes.flip(-1).to(query.dtype)  # [L, 2]
        per_cell = per_cell[None, :, None, :].expand(self.m, self.l, self.p, 2).reshape(-1)
        loc = (self.sampling_offsets(query) * per_cell).view(b, q, -1, 2) + reference[:, :, None, :]
        loc = loc.view(b, q, self.m, self.l, self.p, 2)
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
        compact = None if value.is_cuda or _DENSE.get() else valid_first(valid.reshape(b * self.v, q * self.k))
        if compact is not None:
            out = self._aggregate_valid(logits, points, value, spatial_shapes, level_start_index, *compact)
            return self.output_proj(out)
        mask = valid.permute(0, 2, 1, 3)[:, :, None, :, None, :]  # [B, Q, 1, V, 1, K]
        # A finite fill instead of -inf: an all-masked row then softmaxes to uniform, whose weights
        # the op ignores (`valid`), instead of producing NaN in forward and backward. In place: the
        # linear layer's backward does not need its output.
        logits = logits.masked_fill_(~mask, torch.finfo(logits.dtype).min)
        w = logits.flatten(3).softmax(-1).view_as(logits)
        w = w.permute(0, 3, 1, 2, 4, 5).reshape(b * self.v, q, self.g, self.l, self.k)
        # the same points for every group and level: sampled without expanding them
        points = points.reshape(b * self.v, q, self.k, 2)
        out = ms_deform_attn_shared(value, spatial_shapes, level_start_index, points, w,
                                    valid=valid.reshape(b * self.v, q, self.k))
        return self.output_proj(out.view(b, self.v, q, -1).sum(1))

    def _aggregate_valid(self, logits: torch.Tensor, points: torch.Tensor, value: torch.Tensor,
                         spatial_shapes: torch.Tensor, level_start_index: torch.Tensor, sel: torch.Tensor,
                         keep: torch.Tensor) -> torch.Tensor:
        """The aggregation over the valid points only, softmax included: [B, Q, D].

        `valid_first` picked them per (batch, view) row: sel [B * V, E] into Q * K, keep [B * V, E]
        False at the padding. Each one's logits [G, L] are gathered, softmaxed with the other valid
        points of its (batch, query, group) (max and normaliser scattered per owner), sampled as a
        query of one point, and added into its owner. The dense path's value up to the order of
        the sums: its masked points weigh exactly 0. A multi-view aggregation masks most points
        (a bev cell sees one or two of three cameras), and at the paper preset the dense softmax
        over all of them (4.9 M logits a bev layer) with its masked fill and permuted copy took
        longer than sampling the valid ones.
        """
        b, q, g, v, n_lvl, k = logits.shape
        count = sel.shape[1]
        row = torch.arange(b * v, device=sel.device)[:, None]  # [B * V, 1] = batch * V + view
        batch, view = torch.div(row, v, rounding_mode="floor"), row % v
        query, point = torch.div(sel, k, rounding_mode="floor"), sel % k
        owner = (batch * q + query).flatten()  # [B * V * E]: the (batch, query) each point belongs to
        c = logits[batch, query, :, view, :, point]  # [B * V, E, G, L]
        lowest = torch.finfo(c.dtype).min  # the padding's logits, as the dense path's masked ones
        c = c.reshape(-1, g, n_lvl).masked_fill(~keep.reshape(-1, 1, 1), lowest)
        with torch.no_grad():  # a softmax's shift: no gradient
            peak = c.new_full((b * q, g), lowest).scatter_reduce_(0, owner[:, None].expand(-1, g), c.amax(-1), "amax")
        e = (c - peak[owner][..., None]).exp() * keep.reshape(-1, 1, 1)  # 0 at the padding, never inf
        den = e.new_zeros(b * q, g).index_add(0, owner, e.sum(-1))  # >= 1 where its owner has a valid point
        w = e / torch.where(den > 0, den, 1.0)[owner][..., None]
        out = _sample_gathered(value, spatial_shapes, level_start_index, points.reshape(b * v, q * k, 2), sel,
                               w.view(b * v, count, g, n_lvl, 1), owner, b * q)
        return out.view(b, q, -1)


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
