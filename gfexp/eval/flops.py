"""Parameters and FLOPs at batch 1, with torch's FlopCounterMode plus the ops it does not count.

Convention: FLOPs = 2 x multiply-accumulates (torch's convention); `macs` is half of it (the
fvcore / mmcv convention that many papers print as "FLOPs", the paper's Table 6 among them).
Like both tools, only multiply-accumulate work is counted: element-wise ops (activations, norms,
softmax, exp) are not.

torch 2.13's FlopCounterMode counts matmuls, convolutions and the CUDA attention kernels, but
reports 0 for these, so formulas are registered here (docs/reference.md §7):

    op                                         MACs
    grid_sampler_2d (bilinear / bicubic)       4 / 16 per output element per channel (nearest: 0)
    grid_sampler_3d (trilinear)                8 per output element per channel
    _scaled_dot_product_flash_attention_for_cpu  as the CUDA kernels: QK^T + AV
    _native_multi_head_attention (nn.MultiheadAttention eval fast path): in/out projections + QK^T + AV
    upsample_bilinear2d / bicubic2d / nearest2d  4 / 16 / 0 per output element

Counts are of the dense ops: the multi-view aggregations sample only the points inside a camera
on CPU (`gfexp.models.ops.deform_attn`), which would make the count depend on the input and fall
below the paper's; `count_flops` makes them sample every point (`dense_sampling`).

Gaussian superposition (App. A) is a custom loop in the map head, detached at inference; code that
wants it counted calls `add_flops("gaussian_superposition", gaussian_superposition_flops(...))`
inside the counted call.
"""

from __future__ import annotations

import contextvars
from dataclasses import dataclass, field
from math import prod

import torch
from torch.utils.flop_counter import FlopCounterMode, sdpa_flop_count

from gfexp.models.ops.deform_attn import dense_sampling

aten = torch.ops.aten

_EXTRA: contextvars.ContextVar[dict | None] = contextvars.ContextVar("gfexp_extra_flops", default=None)

CONVENTION = "FLOPs = 2 x multiply-accumulates (MACs); element-wise ops not counted"


@dataclass
class FlopReport:
    total_flops: int  # 2 x MACs
    macs: int
    by_op: dict[str, int] = field(default_factory=dict)  # FLOPs per op name
    by_module: dict[str, int] = field(default_factory=dict)  # FLOPs per module (top two levels)

    @property
    def gflops(self) -> float:
        return self.total_flops / 1e9

    @property
    def gmacs(self) -> float:
        return self.macs / 1e9


def count_parameters(model: torch.nn.Module, *, trainable_only: bool = False) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)


# ---- formulas for the ops FlopCounterMode misses (shapes in, FLOPs out) -----------------------

_SAMPLE_MACS = {0: 4, 1: 0, 2: 16}  # grid_sample interpolation_mode: bilinear, nearest, bicubic


def _grid_sampler_2d(input_shape, grid_shape, interpolation_mode, *args, out_shape=None, **kwargs) -> int:
    n, c = input_shape[:2]
    return 2 * _SAMPLE_MACS.get(int(interpolation_mode), 4) * n * c * grid_shape[1] * grid_shape[2]


def _grid_sampler_3d(input_shape, grid_shape, interpolation_mode, *args, out_shape=None, **kwargs) -> int:
    n, c = input_shape[:2]
    macs = 8 if int(interpolation_mode) == 0 else 0
    return 2 * macs * n * c * prod(grid_shape[1:4])


def _sdpa_cpu(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
    return sdpa_flop_count(query_shape, key_shape, value_shape)


def _native_mha(query_shape, key_shape, value_shape, embed_dim, num_heads, *args, out_shape=None,
                **kwargs) -> int:
    """In-projections of q, k, v, attention, output projection (batch_first [B, L, E])."""
    b, lq, e = query_shape
    lk = key_shape[1]
    proj = b * (lq * e * e + 2 * lk * e * e + lq * e * e)
    attn = sdpa_flop_count((b, num_heads, lq, e // num_heads), (b, num_heads, lk, e // num_heads),
                           (b, num_heads, lk, e // num_heads)) // 2
    return 2 * (proj + attn)


def _upsample(macs_per_output: int):
    def formula(input_shape, *args, out_shape=None, **kwargs) -> int:
        return 2 * macs_per_output * prod(out_shape)

    return formula


CUSTOM_FORMULAS = {
    aten.grid_sampler_2d: _grid_sampler_2d,
    aten.grid_sampler_3d: _grid_sampler_3d,
    aten._scaled_dot_product_flash_attention_for_cpu: _sdpa_cpu,
    aten._native_multi_head_attention: _native_mha,
    aten.upsample_bilinear2d: _upsample(4),
    aten.upsample_bicubic2d: _upsample(16),
    aten.upsample_nearest2d: _upsample(0),
}


def gaussian_superposition_flops(num_gaussians: int, num_cells: int, num_classes: int) -> int:
    """FLOPs of splatting P Gaussians onto N cells with C classes (paper App. A), per sample.

    Per (Gaussian, cell): offset and Mahalanobis form (6 MACs), opacity x alpha (1), background
    product (1), class-weighted sum (C) and its normaliser (1): (C + 9) MACs.
    """
    return 2 * num_gaussians * num_cells * (num_classes + 9)


def add_flops(name: str, flops: int) -> None:
    """Add FLOPs for work the counter cannot see (no-op outside `count_flops`)."""
    extra = _EXTRA.get()
    if extra is not None:
        extra[name] = extra.get(name, 0) + int(flops)


def count_flops(model, inputs, **kwargs) -> FlopReport:
    """FLOPs of one forward call `model(inputs, **kwargs)` (a tuple `inputs` is unpacked).

    Runs under `torch.no_grad()` and `dense_sampling()`; put the model in eval mode first for
    inference cost.
    """
    extra: dict[str, int] = {}
    token = _EXTRA.set(extra)
    args = inputs if isinstance(inputs, tuple) else (inputs,)
    # Parameters stop requiring grad while counting: a view of a parameter made under no_grad
    # still requires grad but has no grad_fn, which trips FlopCounterMode's module tracker.
    params = [p for p in model.parameters() if p.requires_grad] if isinstance(model, torch.nn.Module) else []
    try:
        for p in params:
            p.requires_grad_(False)
        with (torch.no_grad(), dense_sampling(),
              FlopCounterMode(display=False, custom_mapping=CUSTOM_FORMULAS) as counter):
            model(*args, **kwargs)
    finally:
        _EXTRA.reset(token)
        for p in params:
            p.requires_grad_(True)
    counts = counter.get_flop_counts()
    by_op = {str(k).replace("aten.", ""): int(v) for k, v in counts.get("Global", {}).items()}
    by_op.update(extra)
    by_module = {name: int(sum(v.values())) for name, v in counts.items()
                 if name != "Global" and name.count(".") <= 1}
    total = sum(by_op.values())
    return FlopReport(total_flops=total, macs=total // 2, by_op=dict(sorted(by_op.items())),
                      by_module=by_module)
