"""The level loop of `ms_deform_attn` (split / unbind, shared points) against the per-level slicing
implementation it replaced: same values and gradients (1e-5, float32) on random inputs."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from gfexp.models.ops.deform_attn import DeformableAggregation, ms_deform_attn, ms_deform_attn_shared


def per_level_slicing(value, spatial_shapes, level_start_index, sampling_locations, attention_weights):
    """The implementation before the rewrite (as of commit 60acabe), verbatim."""
    b, _, m, c = value.shape
    q, p = sampling_locations.shape[1], sampling_locations.shape[4]
    grids = 2.0 * sampling_locations - 1.0
    out = value.new_zeros(b * m, c, q)
    for lvl, (h, w) in enumerate(spatial_shapes.tolist()):
        start = int(level_start_index[lvl])
        v = value[:, start:start + h * w].permute(0, 2, 3, 1).reshape(b * m, c, h, w)
        g = grids[:, :, :, lvl].transpose(1, 2).reshape(b * m, q, p, 2)
        sampled = F.grid_sample(v, g, mode="bilinear", padding_mode="zeros", align_corners=False)
        weight = attention_weights[:, :, :, lvl].transpose(1, 2).reshape(b * m, 1, q, p)
        out = out + (sampled * weight).sum(-1)
    return out.view(b, m, c, q).permute(0, 3, 1, 2).reshape(b, q, m * c)


def inputs(seed: int, shapes, *, b=3, m=4, c=8, q=17, p=5, starts=None):
    g = torch.Generator().manual_seed(seed)
    shapes = torch.tensor(shapes)
    sizes = shapes[:, 0] * shapes[:, 1]
    if starts is None:
        starts = torch.cat([sizes.new_zeros(1), sizes.cumsum(0)[:-1]])
    starts = torch.as_tensor(starts)
    total = int((starts + sizes).max())
    value = torch.randn(b, total, m, c, generator=g)
    loc = torch.rand(b, q, m, len(shapes), p, 2, generator=g) * 1.4 - 0.2  # some outside the map
    weights = torch.rand(b, q, m, len(shapes), p, generator=g)
    return value, shapes, starts, loc, weights


def grads(fn, value, shapes, starts, loc, weights, seed=0):
    leaves = [t.clone().requires_grad_() for t in (value, loc, weights)]
    out = fn(leaves[0], shapes, starts, leaves[1], leaves[2])
    out.backward(torch.randn(out.shape, generator=torch.Generator().manual_seed(seed)))
    return out.detach(), [t.grad for t in leaves]


CASES = {
    "four_levels": [[16, 28], [8, 14], [4, 7], [2, 4]],
    "one_level": [[5, 9]],
    "growing_levels": [[2, 3], [7, 5], [11, 13]],
}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("seed", [0, 1])
def test_matches_the_per_level_implementation(case, seed):
    args = inputs(seed, CASES[case])
    want, want_grads = grads(per_level_slicing, *args)
    got, got_grads = grads(ms_deform_attn, *args)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    for g, w in zip(got_grads, want_grads):
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-5)


def test_levels_stored_with_a_gap_and_out_of_order():
    shapes = [[4, 6], [3, 3]]
    args = inputs(2, shapes, starts=[13, 0])  # level 1 first, positions 9..12 unused
    want, want_grads = grads(per_level_slicing, *args)
    got, got_grads = grads(ms_deform_attn, *args)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    for g, w in zip(got_grads, want_grads):
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("case", list(CASES))
def test_shared_points_equal_the_expanded_locations(case):
    value, shapes, starts, loc, weights = inputs(3, CASES[case])
    b, q, m, n_lvl, p, _ = loc.shape
    points = loc[:, :, 0, 0]  # [B, Q, P, 2]
    want, want_grads = grads(lambda v, s, st, pts, w: per_level_slicing(
        v, s, st, pts[:, :, None, None].expand(b, q, m, n_lvl, p, 2), w), value, shapes, starts, points, weights)
    got, got_grads = grads(ms_deform_attn_shared, value, shapes, starts, points, weights)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    for g, w in zip(got_grads, want_grads):
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-5)


def test_aggregation_module_unchanged_by_the_shared_path(monkeypatch):
    """DeformableAggregation through ms_deform_attn_shared equals it through the old op on expanded points."""
    torch.manual_seed(0)
    agg = DeformableAggregation(dim=16, num_groups=4, num_levels=2, num_points=3, num_views=2)
    torch.nn.init.normal_(agg.weights.weight)
    shapes, starts = torch.tensor([[6, 8], [3, 4]]), torch.tensor([0, 48])
    value = torch.randn(2 * 2, 60, 4, 4)
    query = torch.randn(2, 5, 16)
    points = torch.rand(2, 2, 5, 3, 2) * 1.2 - 0.1
    valid = torch.rand(2, 2, 5, 3) > 0.3
    got = agg(query, points, valid, value, shapes, starts)

    import gfexp.models.ops.deform_attn as mod

    def expanded(v, s, st, pts, w, valid=None):  # valid: the weights are 0 where False
        bv, q, k, _ = pts.shape
        return per_level_slicing(v, s, st, pts[:, :, None, None].expand(bv, q, w.shape[2], w.shape[3], k, 2), w)

    monkeypatch.setattr(mod, "ms_deform_attn_shared", expanded)
    want = agg(query, points, valid, value, shapes, starts)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("block", [1, 40, 200, 500, 10**6])  # 1 and 3 queries, 16 queries, rows of 2, whole
def test_blocked_sampling_matches(monkeypatch, block):
    """Cutting each level into blocks of batch x heads rows and of queries changes no value or gradient."""
    import gfexp.models.ops.deform_attn as mod

    monkeypatch.setattr(mod, "SAMPLE_BLOCK", block)
    for fn, args in ((ms_deform_attn, inputs(4, CASES["four_levels"], c=4, p=3)),
                     (ms_deform_attn_shared, None)):
        if args is None:
            value, shapes, starts, loc, weights = inputs(5, CASES["growing_levels"], c=4, p=3)
            b, q, m, n_lvl, p, _ = loc.shape
            args = (value, shapes, starts, loc[:, :, 0, 0], weights)
            ref = lambda v, s, st, pts, w: per_level_slicing(  # noqa: E731
                v, s, st, pts[:, :, None, None].expand(b, q, m, n_lvl, p, 2), w)
        else:
            ref = per_level_slicing
        want, want_grads = grads(ref, *args)
        got, got_grads = grads(fn, *args)
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
        for g, w in zip(got_grads, want_grads):
            torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-5)


def test_inference_path_equals_the_autograd_path(monkeypatch):
    """Without autograd the weights are applied in place; the values are the same."""
    import gfexp.models.ops.deform_attn as mod

    monkeypatch.setattr(mod, "SAMPLE_BLOCK", 200)
    value, shapes, starts, loc, weights = inputs(6, CASES["four_levels"], c=4, p=3)
    with torch.no_grad():
        plain = ms_deform_attn(value, shapes, starts, loc, weights)
        shared = ms_deform_attn_shared(value, shapes, starts, loc[:, :, 0, 0], weights)
    torch.testing.assert_close(plain, grads(ms_deform_attn, value, shapes, starts, loc, weights)[0])
    torch.testing.assert_close(shared, grads(ms_deform_attn_shared, value, shapes, starts, loc[:, :, 0, 0], weights)[0])
    torch.testing.assert_close(plain, per_level_slicing(value, shapes, starts, loc, weights), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("fraction", [0.0, 0.45])
@pytest.mark.parametrize("case", list(CASES))
def test_masked_sampling_matches_per_level_slicing(case, fraction):
    """With `valid` (weights 0 elsewhere): the values and gradients of the expanded op's per-level slicing."""
    value, shapes, starts, loc, weights = inputs(7, CASES[case])
    b, q, m, n_lvl, p, _ = loc.shape
    points = loc[:, :, 0, 0]
    valid = torch.rand(b, q, p, generator=torch.Generator().manual_seed(8)) < fraction
    valid[0] = False  # a batch row with no valid point at all
    weights = weights * valid[:, :, None, None, :]
    want, want_grads = grads(lambda v, s, st, pts, w: per_level_slicing(
        v, s, st, pts[:, :, None, None].expand(b, q, m, n_lvl, p, 2), w), value, shapes, starts, points, weights)
    got, got_grads = grads(lambda v, s, st, pts, w: ms_deform_attn_shared(v, s, st, pts, w, valid=valid),
                           value, shapes, starts, points, weights)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    for g, w in zip(got_grads[:2], want_grads[:2]):  # value, points
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-5)
    mask = valid[:, :, None, None, :].expand_as(weights)  # the weights' gradient where they may move
    torch.testing.assert_close(got_grads[2][mask], want_grads[2][mask], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("spread", [1.0, 300.0])  # 300: logits hundreds apart, masked ones the largest too
def test_multiview_aggregation_gathering_valid_points_matches_dense(monkeypatch, spread):
    """The module's output and every gradient (query, maps, points) equal the dense sampling's,
    whose softmax runs over every point with the masked ones filled: the gathered softmax's shift
    must come from the valid points alone, or exp() underflows where a masked logit is far larger."""
    import gfexp.models.ops.deform_attn as mod

    torch.manual_seed(0)
    agg = DeformableAggregation(dim=16, num_groups=4, num_levels=2, num_points=6, num_views=3)
    torch.nn.init.normal_(agg.weights.weight, std=spread)
    shapes, starts = torch.tensor([[6, 8], [3, 4]]), torch.tensor([0, 48])
    base = (torch.randn(2, 5, 16), torch.rand(2, 3, 5, 6, 2) * 1.2 - 0.1, torch.randn(2 * 3, 60, 4, 4))
    valid = torch.rand(2, 3, 5, 6) < 0.2

    def run():
        query, points, value = (t.clone().requires_grad_() for t in base)
        out = agg(query, points, valid, value, shapes, starts)
        out.backward(torch.randn(out.shape, generator=torch.Generator().manual_seed(1)))
        return out.detach(), query.grad, points.grad, value.grad, agg.weights.weight.grad.clone()

    agg.zero_grad()
    got = run()
    agg.zero_grad()
    monkeypatch.setattr(mod, "COMPACT_BELOW", -1.0)  # never gather: the dense path
    want = run()
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-5)


def test_inference_gathering_valid_points_matches_dense():
    """Without autograd too (inference on CPU gathers the valid points): the output of the dense op."""
    from gfexp.models.ops.deform_attn import dense_sampling

    torch.manual_seed(0)
    agg = DeformableAggregation(dim=16, num_groups=4, num_levels=2, num_points=6, num_views=3)
    torch.nn.init.normal_(agg.weights.weight)
    shapes, starts = torch.tensor([[6, 8], [3, 4]]), torch.tensor([0, 48])
    query, points, value = torch.randn(2, 5, 16), torch.rand(2, 3, 5, 6, 2) * 1.2 - 0.1, torch.randn(6, 60, 4, 4)
    valid = torch.rand(2, 3, 5, 6) < 0.2
    with torch.no_grad():
        got = agg(query, points, valid, value, shapes, starts)
        with dense_sampling():
            want = agg(query, points, valid, value, shapes, starts)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("grad", [False, True])
def test_weights_of_masked_points_are_ignored(grad):
    """`valid` masks the weights: whatever the masked points hold, the result is that of zeros."""
    value, shapes, starts, loc, weights = inputs(9, CASES["four_levels"])
    b, q, m, n_lvl, p, _ = loc.shape
    points = loc[:, :, 0, 0]
    valid = torch.rand(b, q, p, generator=torch.Generator().manual_seed(10)) < 0.3
    valid[0, 0] = False  # a query with no valid point
    with torch.set_grad_enabled(grad):
        got = ms_deform_attn_shared(value, shapes, starts, points, weights, valid=valid)
    want = per_level_slicing(value, shapes, starts, points[:, :, None, None].expand(b, q, m, n_lvl, p, 2),
                             weights * valid[:, :, None, None, :])
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
