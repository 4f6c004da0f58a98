"""Deformable attention against a direct per-point bilinear computation, and the multi-view wrapper."""

from __future__ import annotations

import math

import pytest
import torch

from gfexp.models.ops.deform_attn import (
    DeformableAggregation,
    MSDeformAttn,
    MultiViewDeformAttn,
    bev_points_to_grid,
    flatten_levels,
    lift_pillars,
    ms_deform_attn,
    project_points,
)


def bilinear(img: torch.Tensor, x: float, y: float) -> torch.Tensor:
    """Sample img [C, H, W] at normalised (x, y) in [0, 1] (align_corners=False, zeros outside)."""
    c, h, w = img.shape
    px, py = x * w - 0.5, y * h - 0.5  # pixel centres at (i + 0.5) / size
    x0, y0 = math.floor(px), math.floor(py)
    out = torch.zeros(c, dtype=img.dtype)
    for xi, yi in ((x0, y0), (x0 + 1, y0), (x0, y0 + 1), (x0 + 1, y0 + 1)):
        wgt = (1 - abs(px - xi)) * (1 - abs(py - yi))
        if 0 <= xi < w and 0 <= yi < h:
            out += wgt * img[:, yi, xi]
    return out


def reference(value, shapes, starts, loc, weights):
    """The loop over batch, query, head, level and point that the op must reproduce."""
    b, _, m, c = value.shape
    q, n_lvl, p = loc.shape[1], loc.shape[3], loc.shape[4]
    out = torch.zeros(b, q, m, c, dtype=value.dtype)
    for bi in range(b):
        for lvl in range(n_lvl):
            h, w = shapes[lvl].tolist()
            s = int(starts[lvl])
            maps = value[bi, s:s + h * w].view(h, w, m, c).permute(2, 3, 0, 1)  # [M, C, H, W]
            for qi in range(q):
                for mi in range(m):
                    for pi in range(p):
                        x, y = loc[bi, qi, mi, lvl, pi].tolist()
                        out[bi, qi, mi] += weights[bi, qi, mi, lvl, pi] * bilinear(maps[mi], x, y)
    return out.view(b, q, m * c)


def test_ms_deform_attn_matches_per_point_bilinear():
    g = torch.Generator().manual_seed(0)
    shapes = torch.tensor([[5, 7], [3, 4]])
    starts = torch.tensor([0, 35])
    b, m, c, q, p = 2, 2, 3, 4, 3
    value = torch.randn(b, 35 + 12, m, c, generator=g, dtype=torch.float64)
    # Locations reach a little outside [0, 1], so the zero padding is exercised too.
    loc = torch.rand(b, q, m, 2, p, 2, generator=g, dtype=torch.float64) * 1.2 - 0.1
    weights = torch.rand(b, q, m, 2, p, generator=g, dtype=torch.float64)
    got = ms_deform_attn(value, shapes, starts, loc, weights)
    want = reference(value, shapes, starts, loc, weights)
    assert got.shape == (b, q, m * c)
    torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-10)


def test_sampling_at_a_cell_centre_returns_that_cell():
    maps = [torch.arange(12.0).view(1, 1, 3, 4)]
    value, shapes, starts = flatten_levels(maps, 1)
    loc = torch.tensor([(2 + 0.5) / 4, (1 + 0.5) / 3]).view(1, 1, 1, 1, 1, 2)  # column 2, row 1
    out = ms_deform_attn(value, shapes, starts, loc, torch.ones(1, 1, 1, 1, 1))
    assert out.item() == pytest.approx(6.0)


def test_flatten_levels_layout():
    maps = [torch.randn(2, 8, 3, 5), torch.randn(2, 8, 2, 2)]
    value, shapes, starts = flatten_levels(maps, num_heads=2)
    assert value.shape == (2, 15 + 4, 2, 4)
    assert shapes.tolist() == [[3, 5], [2, 2]] and starts.tolist() == [0, 15]
    # position (row 1, col 2) of level 0, channels 4..7 = head 1
    torch.testing.assert_close(value[1, 1 * 5 + 2, 1], maps[0][1, 4:, 1, 2])


def test_project_points_pinhole_and_masks():
    h, w = 20, 40
    f = 10.0
    # Camera looking along ego +x, depth d = x: u = w/2 - f y / x, v = h/2 - f z / x.
    m = torch.tensor([[w / 2, -f, 0.0, 0.0], [h / 2, 0.0, -f, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    pts = torch.tensor([[4.0, 0.0, 0.0], [4.0, 4.0, 0.0], [-4.0, 0.0, 0.0], [2.0, -10.0, 0.0]]).view(1, 1, 4, 3)
    uv, valid = project_points(pts, m.view(1, 1, 4, 4), (h, w))
    assert valid[0, 0, 0].tolist() == [True, True, False, False]  # behind, and outside the image
    torch.testing.assert_close(uv[0, 0, 0, 0], torch.tensor([0.5, 0.5]))
    torch.testing.assert_close(uv[0, 0, 0, 1], torch.tensor([(20 - 10) / 40, 0.5]))


def test_bev_points_to_grid_rows_are_x_columns_are_y():
    pts = torch.tensor([[[[-32.0, -32.0], [32.0, 0.0], [0.0, 40.0]]]])
    loc, valid = bev_points_to_grid(pts, 32.0)
    torch.testing.assert_close(loc[0, 0, 0], torch.tensor([[0.0, 0.0], [0.5, 1.0], [72 / 64, 0.5]]))
    assert valid[0, 0, 0].tolist() == [True, True, False]


def test_lift_pillars_heights():
    pts = torch.tensor([[[[1.0, 2.0], [3.0, 4.0]]]])  # [1, 1, 2, 2]
    out = lift_pillars(pts, torch.tensor([[2.0]]), -2.0, 3)
    assert out.shape == (1, 1, 6, 3)
    assert out[0, 0, :, 2].tolist() == [-2.0, 0.0, 2.0, -2.0, 0.0, 2.0]
    assert out[0, 0, 3:, :2].tolist() == [[3.0, 4.0]] * 3


def test_aggregation_joint_softmax_ignores_invalid_points():
    """With zero-initialised logits the weights are uniform over the valid (view, level, point)
    triples: the output is the mean of the valid samples, whatever lies under the masked ones."""
    torch.manual_seed(0)
    agg = DeformableAggregation(dim=4, num_groups=1, num_levels=1, num_points=2, num_views=2)
    with torch.no_grad():
        agg.output_proj.weight.copy_(torch.eye(4))
        agg.output_proj.bias.zero_()
    maps = torch.stack([torch.full((4, 2, 2), 1.0), torch.full((4, 2, 2), 5.0)])  # view 0 ones, view 1 fives
    value, shapes, starts = flatten_levels([maps], 1)
    points = torch.full((1, 2, 1, 2, 2), 0.5)
    valid = torch.tensor([[[[True, True]], [[True, False]]]])  # 3 valid: two ones, one five
    out = agg(torch.randn(1, 1, 4), points, valid, value, shapes, starts)
    torch.testing.assert_close(out, torch.full((1, 1, 4), (1 + 1 + 5) / 3))
    none = agg(torch.randn(1, 1, 4), points, torch.zeros_like(valid), value, shapes, starts)
    assert torch.all(none == 0)  # no valid point: nothing aggregated, no NaN


def test_multiview_wrapper_gradients_are_finite_with_masked_points():
    torch.manual_seed(0)
    mv = MultiViewDeformAttn(dim=8, num_groups=2, num_levels=2, num_points=3, num_views=3)
    torch.nn.init.normal_(mv.weights.weight)  # non-uniform weights, so masking matters
    maps = [torch.randn(3, 8, 4, 6, requires_grad=True), torch.randn(3, 8, 2, 3, requires_grad=True)]
    value, shapes, starts = flatten_levels(maps, 2)
    eye = torch.eye(4)
    eye[0, 0], eye[1, 1], eye[2] = 3.0, 2.0, torch.tensor([0.0, 0.0, 1.0, 0.0])  # u = 3x/z, v = 2y/z
    l2i = eye.expand(1, 3, 4, 4).clone()
    pts = torch.randn(1, 5, 3, 3) * 2  # some behind the camera (z <= 0), some outside
    q = torch.randn(1, 5, 8, requires_grad=True)
    out = mv.forward_3d(q, pts, l2i, (4, 6), value, shapes, starts)
    out.sum().backward()
    assert out.shape == (1, 5, 8) and torch.isfinite(out).all()
    assert torch.isfinite(q.grad).all() and torch.isfinite(maps[0].grad).all()


def test_msdeformattn_shapes_and_gradient():
    torch.manual_seed(0)
    attn = MSDeformAttn(dim=16, num_heads=4, num_levels=2, num_points=2)
    maps = [torch.randn(2, 16, 6, 6), torch.randn(2, 16, 3, 3)]
    value, shapes, starts = flatten_levels(maps, 1)
    q = torch.randn(2, 7, 16, requires_grad=True)
    out = attn(q, torch.rand(2, 7, 2), value.flatten(2), shapes, starts)
    out.pow(2).sum().backward()
    assert out.shape == (2, 7, 16)
    # Offsets and weights start from zero weights (a fixed ring), so the gradient reaches the
    # query through them only after a step; their own weights get one at once.
    assert attn.sampling_offsets.weight.grad.abs().sum() > 0
    assert attn.attention_weights.weight.grad.abs().sum() > 0
    moved = attn(q, torch.rand(2, 7, 2), value.flatten(2), shapes, starts)
    assert not torch.allclose(out, moved)  # the reference point matters
