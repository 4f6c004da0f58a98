"""The FLOP counter against hand counts (FLOPs = 2 x multiply-accumulates)."""

import torch
import torch.nn as nn
import torch.nn.functional as F

from gfexp.eval.flops import add_flops, count_flops, count_parameters, gaussian_superposition_flops


def test_conv2d_hand_count():
    conv = nn.Conv2d(3, 8, kernel_size=3, padding=1, bias=False)
    rep = count_flops(conv, torch.rand(1, 3, 16, 20))
    assert rep.macs == 3 * 3 * 3 * 8 * 16 * 20
    assert rep.total_flops == 2 * rep.macs


def test_linear_hand_count():
    lin = nn.Linear(32, 10)
    rep = count_flops(lin, torch.rand(4, 32))
    assert rep.total_flops == 2 * 4 * 32 * 10
    assert count_parameters(lin) == 32 * 10 + 10


def test_attention_layer_hand_count():
    """nn.MultiheadAttention in eval mode takes the fused CPU path that torch does not count."""
    e, h, lq, lk = 16, 2, 5, 7
    mha = nn.MultiheadAttention(e, h, batch_first=True).eval()
    q, kv = torch.rand(1, lq, e), torch.rand(1, lk, e)
    rep = count_flops(mha, (q, kv, kv), need_weights=False)
    proj = lq * e * e + 2 * lk * e * e + lq * e * e  # q, k, v in-projections + output projection
    attn = 2 * lq * lk * e  # Q K^T and A V over all heads
    assert rep.macs == proj + attn


def test_sdpa_on_cpu_is_counted():
    q, k = torch.rand(2, 4, 6, 8), torch.rand(2, 4, 9, 8)
    rep = count_flops(F.scaled_dot_product_attention, (q, k, k))
    assert rep.macs == 2 * 2 * 4 * 6 * 9 * 8


def test_grid_sample_hand_count():
    x, grid = torch.rand(2, 5, 8, 8), torch.rand(2, 3, 4, 2) * 2 - 1
    rep = count_flops(F.grid_sample, (x, grid), align_corners=False)
    assert rep.macs == 4 * 2 * 5 * 3 * 4  # 4 taps per output element and channel
    assert rep.by_op == {"grid_sampler_2d": 2 * rep.macs}
    nearest = count_flops(F.grid_sample, (x, grid), mode="nearest", align_corners=False)
    assert nearest.macs == 0


def test_bilinear_upsample_and_extra_flops():
    def fn(x):
        add_flops("gaussian_superposition", gaussian_superposition_flops(10, 20, 6))
        return F.interpolate(x, scale_factor=2, mode="bilinear")

    rep = count_flops(fn, torch.rand(1, 3, 4, 5))
    assert rep.by_op["upsample_bilinear2d"] == 2 * 4 * 3 * 8 * 10
    assert rep.by_op["gaussian_superposition"] == 2 * 10 * 20 * 15
    add_flops("outside", 5)  # no counter active: ignored, no error


class _QueryDecoder(nn.Module):
    """A learned query expanded to the batch and fed to a submodule (as the planning heads do)."""

    def __init__(self):
        super().__init__()
        self.query = nn.Parameter(torch.zeros(1, 3, 8))
        self.proj = nn.Linear(8, 4)

    def forward(self, x):
        return self.proj(self.query.expand(x.shape[0], -1, -1)) + x.sum()


def test_expanded_parameters_are_counted_and_grads_restored():
    m = _QueryDecoder()
    rep = count_flops(m, torch.rand(2, 5))
    assert rep.total_flops == 2 * 2 * 3 * 8 * 4
    assert rep.by_module["_QueryDecoder.proj"] == rep.total_flops
    assert all(p.requires_grad for p in m.parameters())


def test_masked_aggregation_is_counted_dense():
    """The aggregation samples only the valid points on CPU; its count is still the dense op's."""
    from gfexp.models.ops.deform_attn import DeformableAggregation

    b, v, q, k, g, c = 1, 3, 5, 6, 4, 4
    agg = DeformableAggregation(dim=g * c, num_groups=g, num_levels=2, num_points=k, num_views=v)
    shapes, starts = torch.tensor([[6, 8], [3, 4]]), torch.tensor([0, 48])
    inputs = (torch.randn(b, q, g * c), torch.rand(b, v, q, k, 2), torch.rand(b, v, q, k) < 0.1,
              torch.randn(b * v, 60, g, c), shapes, starts)
    rep = count_flops(agg, inputs)
    assert rep.by_op["grid_sampler_2d"] == 2 * 4 * (b * v * g) * c * q * k * 2  # 4 taps, 2 levels
