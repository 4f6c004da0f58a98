"""Map heads: semantic BEV map on the exact target grid, for training supervision only.

Two variants, chosen by what the backend's `SceneRepr` carries:

- `GaussianMapHead` (Gaussian backend): probabilistic Gaussian superposition, paper App. A, Eqs. 8-10,
  computed in log space with no eps (`gaussian_superposition`): pixels far from every Gaussian keep
  the exact class split and a gradient toward the nearest Gaussians.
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

import math

import torch
import torch.nn.functional as F
from pydantic import Field
from torch import nn
from torch.autograd.function import once_differentiable
from torch.utils.checkpoint import checkpoint

from gfexp.configbase import Strict, cite
from gfexp.data.contract import BEV_RANGE_M, NUM_BEV_CLASSES, Preset, bev_grid
from gfexp.errors import UserError
from gfexp.models.heads.base import parse_params
from gfexp.models.losses import lovasz_softmax, nll_from_log_probs
from gfexp.models.repr import GaussianSet, ReprSpec, SceneRepr


def target_grid_centres(preset: Preset) -> torch.Tensor:
    """Metric centres of the contract's `bev_semantic` cells, from the one grid definition the
    rasteriser also paints with (`gfexp.data.contract.bev_grid`): rows x from 0 to 32 m forward,
    columns y from -32 m (column 0, right) to +32 m (left).

    Returns:
        [Hb, Wb, 2] (x, y) metres, ego frame.
    """
    xs, ys = bev_grid(preset).centres()
    x, y = torch.as_tensor(xs, dtype=torch.float32), torch.as_tensor(ys, dtype=torch.float32)
    return torch.stack(torch.meshgrid(x, y, indexing="ij"), dim=-1)


GF2 = "GaussianFormer-2 config/prob/nuscenes_gs6400.py"  # docs/reference.md §1.4
R_LOSS = "gaussianfusion_loss.py@a6a3c89 _bev_occ_loss"  # the released code's map loss (docs/reference.md §8.3)


class MapLossParams(Strict):
    """Map loss weights and map head knobs (`model.map_params.*`). App. A names CE + Lovász-softmax
    without weights; each field's `source` says where its default comes from, and `released` the
    released code's value where it differs (the `official` profile sets them)."""

    ce_weight: float = Field(10.0, json_schema_extra=cite(
        f"GaussianFormer-2: CE 10 : Lovász 1 ({GF2}); released code: CE 1 ({R_LOSS})", released=1.0))
    lovasz_weight: float = Field(1.0, json_schema_extra=cite(
        f"GaussianFormer-2: Lovász 1 ({GF2}); released code: 0.1 ({R_LOSS} lovasz_loss_weight)", released=0.1))
    bev_weight: float = Field(14.0, json_schema_extra=cite(
        "DiffusionDrive: bev_semantic_weight 14 (transfuser_config.py), applied to the CE term's scale; released "
        "code: bev_semantic_weight 1 (gaussianfusion_config.py@1bdbbda)", released=1.0))
    # CE class weights (freq_c)^-class_balance from each batch's labels (0: plain CE, as TransFuser).
    # Vehicles and pedestrians are under 1 % of the cells: unweighted, a few hundred steps never
    # predict them (issue 8); GaussianFormer-2 weights its occupancy CE by class frequency too.
    class_balance: float = Field(0.5, ge=0.0, le=1.0, json_schema_extra=cite(
        f"gfexp: issue 8, rare classes were never predicted at CPU budgets; TransFuser and the released code use "
        f"plain CE, 0 ({R_LOSS} CE_wo_softmax)", released=0.0))
    lovasz_ignore_background: bool = Field(False, json_schema_extra=cite(
        f"gfexp guess: the Lovász term covers every class, background too (App. A is silent); released code "
        f"leaves class-0 pixels out (lovasz_softmax ignore=0, {R_LOSS})", released=True))
    # Earlier encoder blocks' maps in the loss: block i of L weighs block_decay^(L - 1 - i), the last 1.
    block_decay: float | None = Field(None, gt=0.0, le=1.0, json_schema_extra=cite(
        f"paper: App. C, only the last encoder block is supervised (None); released code: every block, each "
        f"earlier one x0.1 ({R_LOSS} prev_weight, decoder apply_loss_type 'all')", released=0.1))
    # Gaussian superposition only:
    chunk_pixels: int = Field(2048, ge=1, json_schema_extra=cite(
        "gfexp: pixels at once, memory only (~8 x [B, P, chunk] floats, 5 kept for backward); changes no result"))
    checkpoint_chunks: bool = Field(True, json_schema_extra=cite(
        "gfexp: recompute chunks in backward instead of storing them; memory only, changes no result"))
    opacity_in_background: bool = Field(False, json_schema_extra=cite(
        "paper: App. A Eq. 10, p_b = prod(1 - alpha_i); True multiplies each alpha_i by a_i (GaussianFormer-2's "
        "occupancy form)"))
    # Conv decoder only:
    hidden: int = Field(64, json_schema_extra=cite("TransFuser: BEV head width bev_features_channels 64"))
    # Append the grid cells' (x, y) / 32 m as two input channels (CoordConv): convolutions alone
    # cannot tell where a cell is, so they could not even learn where the ego lane usually lies.
    coord_channels: bool = Field(True, json_schema_extra=cite(
        "gfexp: issue 8, the conv map head could not tell where a cell is (TransFuser has no such channels)"))
    # > 0: read the map out per target cell instead: the BEV features bilinearly sampled there and
    # sin/cos of the cell's (x, y) at this many frequencies per axis, through a per-cell MLP. 0 is
    # TransFuser's read-out (logits on the grid, upsampled bilinearly), which cannot draw a line
    # thinner than the grid's 2-4 m cells: centreline IoU stayed 0 while each cell's most common class
    # scored 78 % on it (issue 8). Off by default so that runs trained before it still load.
    position_frequencies: int = Field(0, ge=0, le=16, json_schema_extra=cite(
        "TransFuser: 0, logits on the grid upsampled bilinearly; > 0 is gfexp's issue-8 per-cell read-out"))
    # Both heads: add a learned logit per class and target cell (the Gaussian head: to the
    # superposition's log-probabilities, then renormalised). It learns each cell's most common class,
    # which neither 2-8 m grid cells nor a few hundred Gaussians draw at CPU budgets (the no-input
    # prior beat every trained map of issue 8), and leaves the features what varies between scenes.
    # Under the Gaussian head it acts only near some Gaussian: farther, App. A's background is
    # certain to hundreds of logits, and it should be (the far field's exactness, issue 8).
    # Off by default: neither TransFuser nor the paper has it, and runs trained before it still load.
    cell_prior: bool = Field(False, json_schema_extra=cite(
        "paper: App. A has no such term (off); on is gfexp's issue-8 learned per-cell prior"))
    # Both heads: > 0 refines the map on the target grid's own cells with a residual conv stack of
    # this width (3x3 convs dilated 1, 2, 4: 15 cells of receptive field) over the map's logits and
    # the LiDAR histogram's cells under them (`Features.lidar_bev`, points above 0.2 m: vehicles,
    # pedestrians, static objects; the histogram and the target share their cell size at every preset).
    # At the small preset a pedestrian is 1-2 cells of 0.5 m and a vehicle ~4 x 9, while the dense
    # backends' BEV carries 3.2-4 m of detail and the Gaussians are fewer than the agents' cells:
    # without it pedestrians were never predicted and vehicles reached 22-48 % IoU (issue 8).
    # The map then no longer depends on the scene representation alone (objects come mostly from
    # the histogram), so off by default: neither the paper nor TransFuser has it.
    lidar_refine: int = Field(0, ge=0, json_schema_extra=cite(
        "paper: App. A, the map from the Gaussians alone (0); > 0 is gfexp's issue-8 full-resolution "
        "LiDAR refinement (a U-Net-style skip at the target's cells)"))


def map_loss(log_probs: torch.Tensor, labels: torch.Tensor, p: MapLossParams) -> dict[str, torch.Tensor]:
    """bev_weight * (CE + lovasz_weight / ce_weight * Lovász): the CE term keeps DD's scale of 14.

    Args:
        log_probs: [B, 7, Hb, Wb]; labels: [B, Hb, Wb] int64.
    """
    ce = nll_from_log_probs(log_probs.float(), labels, weight=batch_class_weights(labels, p.class_balance))
    lov = lovasz_softmax(log_probs.float().exp(), labels, ignore=0 if p.lovasz_ignore_background else None)
    scale = p.bev_weight / p.ce_weight
    return {"map_ce": scale * p.ce_weight * ce, "map_lovasz": scale * p.lovasz_weight * lov}


def block_map_loss(last: torch.Tensor, earlier: list[torch.Tensor], labels: torch.Tensor,
                   p: MapLossParams) -> dict[str, torch.Tensor]:
    """`map_loss` of the last block's map plus each earlier block's, block i of L weighed
    block_decay^(L - 1 - i) (the released code's running total x0.1 before each later block)."""
    terms = map_loss(last, labels, p)
    weight = 1.0
    for log_probs in reversed(earlier):
        weight *= p.block_decay
        for key, value in map_loss(log_probs, labels, p).items():
            terms[key] = terms[key] + weight * value
    return terms


def batch_class_weights(labels: torch.Tensor, power: float) -> torch.Tensor | None:
    """[C] weights (freq_c)^-power over the classes present in `labels`, 1 on average per cell
    (so the CE keeps its scale); absent classes get 0. None when `power` is 0."""
    if power == 0:
        return None
    freq = torch.bincount(labels.reshape(-1), minlength=NUM_BEV_CLASSES).float()
    freq = freq / freq.sum()
    w = torch.where(freq > 0, freq.clamp(min=1e-12) ** -power, torch.zeros_like(freq))
    return w / (w * freq).sum()


# --- Gaussian superposition in log space (App. A, Eqs. 8-10) -----------------------------------------
#
# Per pixel x and Gaussian i, with u_i = log alpha_i = -1/2 (x - m_i)^T Sigma_i^-1 (x - m_i) <= 0:
#   classes:     log w_i = u_i + log a_i - log s_i0 - log s_i1 (Eq. 9 up to the (2 pi)^-1 that cancels),
#                o = sum_i softmax_i(log w) c_i, a max-shifted softmax over the Gaussians;
#   background:  v_i = u_i (App. A) or u_i + log a_i (`opacity_in_background`), L_i = log(1 - e^v_i)
#                to ~2 ulp for every v (`_log1m_exp`), log p_b = sum_i L_i, kept as ell = log(-log p_b)
#                so that 1 - p_b stays exact when p_b -> 1. Where -log p_b < 1e-25 (every alpha_i below
#                ~1e-25, i.e. a pixel ~10 sigma from every Gaussian) -L_i = e^v_i to 1e-25 relative, so
#                ell = logsumexp_i v_i there, which no underflow reaches;
#   output:      log p_b = -e^ell, log(1 - p_b) = log(1 - exp(-e^ell)) (`_log1m_exp_neg_exp`), and
#                log p_f = log(1 - p_b) + log_softmax(o).
# No eps anywhere. The only clamp on a value: v_i <= -1e-7 inside L_i (a pixel within 4.5e-4 sigma of a
# mean), so that log(1 - alpha) >= -16.1 stays finite there instead of its limit -inf (p_b floors at
# 1e-7 per such Gaussian); the gradient there uses L at the clamp, finite. Far pixels keep
# log(1 - p_b) ~ logsumexp_i v_i: the nearest Gaussians still get a gradient pulling them in, and the
# class split is the nearest Gaussians' softmax, not a 50/50 guess.
#
# Speed: the [B, P, q] part is one autograd.Function with a hand-written backward
# (`_SuperposeLogSpace`), ~25 elementwise passes forward and ~12 backward over [B, P, q] (autograd of
# the eps formulas took ~50), mostly in place; the class sums and the gradient sums over pixels are
# (b)mms. Subnormal floats are avoided throughout: on x86 every op that reads or makes one (exp() of
# arguments below -87.3, products of tiny weights, MKL's bmm, log1p of ~1e-20) runs 10-50x slower, and
# the eps code spent most of its time there. So exp() arguments floor at -87 in L (e^-87 = 1.6e-38, a
# floor far under the 1e-25 switch above) and at -50 for relative weights (`_WEIGHT_EXP_MIN`), and L
# uses only exp and log (Kahan's log1p and expm1 forms; torch's log1p/expm1 are also slow on CPU).

LOG_ALPHA_MAX = -1e-7  # clamp of v inside log(1 - e^v) only: finite log(1 - alpha) at a Gaussian's mean
_FAR_NEG_LOG_PB = 1e-25  # below this -log p_b, ell = logsumexp(v) (exact to 1e-25 relative)
_LN2 = math.log(2.0)
_EXP_MIN = {torch.float32: -87.0, torch.float64: -708.0}  # exp() argument floors: normal results
# Weights relative to the largest one (softmax and gradient weights) floor at e^-50 = 2e-22 (float32),
# far above the subnormal range even after a product with a small gradient: this changes a normalised
# sum over <= 1e6 Gaussians by < 2e-16 relative, below float32 resolution.
_WEIGHT_EXP_MIN = {torch.float32: -50.0, torch.float64: -200.0}


def _exp_min(t: torch.Tensor) -> float:
    return _EXP_MIN.get(t.dtype, -87.0)


def _weight_exp_min(t: torch.Tensor) -> float:
    return _WEIGHT_EXP_MIN.get(t.dtype, -50.0)


def _log1m_exp(v: torch.Tensor) -> torch.Tensor:
    """log(1 - e^v) for v <= 0, within ~2 ulp of the exact value for v in [-87, -1e-7] (v clamped to
    that range first; below -87 the result floors at -e^-87 = -1.6e-38). Only exp and log, no branch:

    - u = e^v, w = 1 - u (< 1); Kahan's log1p: log1p(-u) = u log(w) / (1 - w), exact for any w < 1 and
      ~-u for u below 2^-24 (w clamped to 1 - 2^-24 there, where log(w) / (1 - w) rounds to -1;
      2^-53 in float64);
    - near v = 0 the rounding of u itself dominates 1 - u; Kahan's expm1 corrects it:
      1 - e^v = (1 - u) v / log(u), i.e. add log(v / log u), blended in over v in [-1, 0] where both
      forms agree to ~1e-7 relative.

    In place on two scratch tensors besides the result (each fresh [B, P, q] allocation costs about
    two in-place passes on CPU).
    """
    u = v.clamp(_exp_min(v), LOG_ALPHA_MAX).exp_()
    w = torch.rsub(u, 1.0).clamp_(max=1.0 - torch.finfo(v.dtype).eps / 2)
    lg = torch.log(w)
    lg.div_(w.neg_().add_(1.0)).mul_(u)  # log(w) / (1 - w) first: u log(w) would underflow
    log_u = u.clamp_(min=math.exp(-1.0)).log_()
    kappa = torch.clamp(v, -1.0, LOG_ALPHA_MAX, out=w).div_(log_u).log_()
    gate = torch.add(v, 1.0, out=log_u).clamp_(0.0, 1.0)
    return lg.addcmul_(gate, kappa)


def _log1m_exp_neg_exp(ell: torch.Tensor) -> torch.Tensor:
    """log(1 - exp(-e^ell)) = log(1 - p_b) for ell = log(-log p_b), stable and NaN-free in value and
    gradient for every finite ell: ell - e^ell / 2 below -20 (error < e^(2 ell)), log(-expm1(-e^ell))
    up to log(ln 2), log1p(-exp(-e^ell)) above. Each branch sees a clamped input (safe `where`)."""
    lo, mid = -20.0, math.log(_LN2)
    small = ell.clamp(max=lo)
    central = ell.clamp(lo, mid)
    large = ell.clamp(min=mid)
    return torch.where(ell < lo, small - 0.5 * small.exp(),
                       torch.where(ell < mid, torch.log(-torch.expm1(-central.exp())),
                                   torch.log1p(-torch.exp(-large.exp()))))


class _SuperposeLogSpace(torch.autograd.Function):
    """(means, a, beta, logits, bg_log, xy, centre) -> (ell [B, q], o [B, C, q]); see the comment above.

    means [B, P, 2]; a [B, P, 2, 2] = S^-1 R^T / sqrt(2), so z = a (x - m) and log alpha = -|z|^2;
    beta [B, P] = log a - log s0 - log s1; logits [B, P, C]; bg_log [B, P] (log a) or None;
    xy [q, 2] pixels; centre [2]: a point near the pixels, for better conditioned gradient sums.
    """

    @staticmethod
    def forward(ctx, means, a, beta, logits, bg_log, xy, centre):
        b, p, _ = means.shape
        dx = xy[:, 0] - means[..., 0:1]  # [B, P, q]
        dy = xy[:, 1] - means[..., 1:2]
        z0 = torch.mul(dx, a[..., 0, 0:1]).addcmul_(dy, a[..., 0, 1:2])
        z1 = dx.mul_(a[..., 1, 0:1]).addcmul_(dy, a[..., 1, 1:2])
        u = torch.mul(z0, z0, out=dy).addcmul_(z1, z1).neg_()  # log alpha_i(x), Eq. 8
        del dx, dy
        # classes: max-shifted softmax weights over the Gaussians, one bmm for the sums and normaliser
        e = u + beta[..., None]
        e.sub_(e.amax(1, keepdim=True)).clamp_(min=_weight_exp_min(e)).exp_()  # w_i / max_j w_j, in (0, 1]
        ext = torch.cat([logits, logits.new_ones(b, p, 1)], -1).transpose(1, 2)  # [B, C + 1, P]
        nd = torch.bmm(ext, e)  # [B, C + 1, q]
        den = nd[:, -1:]  # >= 1 (the max term)
        o = nd[:, :-1] / den  # [B, C, q]
        # background
        v = u if bg_log is None else u + bg_log[..., None]
        lg = _log1m_exp(v)  # log(1 - alpha_i)
        log_pb = lg.sum(1)  # [B, q]
        ell = torch.log(-log_pb)
        far = log_pb > -_FAR_NEG_LOG_PB
        if far.any():
            vf = v.transpose(1, 2)[far]  # [n_far, P]
            vf_max = vf.amax(-1, keepdim=True)
            ell[far] = (vf - vf_max).clamp_(min=_weight_exp_min(vf)).exp_().sum(-1).log_() + vf_max[:, 0]
        ctx.save_for_backward(means, a, logits, xy, centre, z0, z1, e, den, o, v, lg, ell)
        ctx.has_bg_log = bg_log is not None
        return ell, o

    @staticmethod
    @once_differentiable  # no double backward (nothing here needs one)
    def backward(ctx, g_ell, g_o):
        means, a, logits, xy, centre, z0, z1, e, den, o, v, lg, ell = ctx.saved_tensors
        # classes: o = sum_i pi_i c_i with pi = e / den, so d log w_i = pi_i (c_i - o) . g_o
        go = g_o / den  # [B, C, q]
        du = torch.bmm(logits, go)  # [B, P, q]
        du.sub_((go * o).sum(1, keepdim=True)).mul_(e)
        d_beta = du.sum(-1)
        d_logits = torch.bmm(e, go.transpose(1, 2).contiguous())
        # background: d ell / d v_i = exp(v_i - L_i - ell) (also the logsumexp's softmax where L ~ 0)
        dv = (v - lg).sub_(ell[:, None]).clamp_(min=_weight_exp_min(v)).exp_().mul_(g_ell[:, None])
        d_bg = dv.sum(-1) if ctx.has_bg_log else None
        du.add_(dv)
        # log alpha = -|z|^2 with z = a (x - m): sums over the pixels by one matmul each
        xc = torch.cat([xy - centre, xy.new_ones(xy.shape[0], 1)], 1)  # [q, 3]
        s0 = torch.matmul(torch.mul(z0, du, out=dv), xc)  # [B, P, 3]: sum z0 du (x - c), (y - c), 1
        s1 = torch.matmul(torch.mul(z1, du, out=dv), xc)
        mc = means - centre
        d_a = torch.stack([s0[..., :2] - mc * s0[..., 2:], s1[..., :2] - mc * s1[..., 2:]], -2).mul_(-2.0)
        t = torch.stack([s0[..., 2], s1[..., 2]], -1)  # sum_x z_k du
        d_means = (a.transpose(-1, -2) @ t[..., None])[..., 0].mul_(2.0)
        return d_means, d_a, d_beta, d_logits, d_bg, None, None


def _superpose_chunk(means, scales, rot, logits, opacity, xy, centre, opacity_in_background: bool):
    """App. A Eqs. 8-10 for one chunk of pixels, in log space. Shapes: Gaussians [B, P, *], xy [q, 2],
    centre [2] -> [B, C+1, q] log [p_b; p_f]."""
    sin, cos = rot[..., 0], rot[..., 1]
    k0, k1 = math.sqrt(0.5) / scales[..., 0], math.sqrt(0.5) / scales[..., 1]
    a = torch.stack([torch.stack([cos * k0, sin * k0], -1), torch.stack([-sin * k1, cos * k1], -1)], -2)
    log_a = torch.log(opacity)
    beta = log_a - torch.log(scales[..., 0]) - torch.log(scales[..., 1])  # Eq. 9: a_i / |Sigma_i|^1/2
    ell, o = _SuperposeLogSpace.apply(means, a, beta, logits, log_a if opacity_in_background else None,
                                      xy, centre)
    log_pb = -ell.exp()  # Eq. 10: log prod(1 - alpha_i)
    log_pf = _log1m_exp_neg_exp(ell)[:, None] + torch.log_softmax(o, dim=1)  # log((1 - p_b) softmax(o))
    return torch.cat([log_pb[:, None], log_pf], dim=1)


def gaussian_superposition(g: GaussianSet, xy: torch.Tensor, *, chunk_pixels: int = 2048,
                           opacity_in_background: bool = False, use_checkpoint: bool = False) -> torch.Tensor:
    """Render log [p_b; p_f] at the pixel centres `xy` (paper App. A), in log space with no eps, in
    float32 (float64 inputs stay float64), chunked over pixels.

    Args:
        g: Gaussians with means/scales/rotations [B, P, 2], logits [B, P, C], opacity [B, P].
        xy: [Q, 2] pixel centres, metres (any unit: the result depends only on ratios of lengths).
    Returns:
        [B, C+1, Q] log-probabilities (background first).
    """
    with torch.autocast(device_type=xy.device.type, enabled=False):
        dtype = torch.float64 if g.means.dtype == torch.float64 else torch.float32
        args = [t.to(dtype) for t in (g.means, g.scales, g.rotations, g.logits, g.opacity)]
        xy = xy.to(dtype)
        centre = (xy.amin(0) + xy.amax(0)) / 2
        out = []
        for xy_chunk in xy.split(chunk_pixels):
            if use_checkpoint and torch.is_grad_enabled():
                out.append(checkpoint(_superpose_chunk, *args, xy_chunk, centre, opacity_in_background,
                                      use_reentrant=False))
            else:
                out.append(_superpose_chunk(*args, xy_chunk, centre, opacity_in_background))
        return torch.cat(out, dim=2)


class CellPrior(nn.Module):
    """A learned [7, Hb, Wb] logit bias (`cell_prior`), zero at the start.

    Stored as theta with bias = GAIN * theta: Adam moves theta by about lr per step, so at lr 6e-4
    the bias itself could move only ~0.1 logit in the few hundred steps of a CPU run.
    """

    GAIN = 10.0

    def __init__(self, bev_hw: tuple[int, int]):
        super().__init__()
        self.theta = nn.Parameter(torch.zeros(NUM_BEV_CLASSES, *bev_hw))

    def forward(self, logits: torch.Tensor) -> torch.Tensor:
        """[B, 7, Hb, Wb] logits (or log-probabilities) -> log-probabilities with the bias added."""
        return torch.log_softmax(logits.float() + self.GAIN * self.theta.float(), dim=1)


def cell_prior(params: MapLossParams, preset: Preset) -> CellPrior | None:
    return CellPrior(preset.bev_hw) if params.cell_prior else None


def lidar_on_target(lidar_bev: torch.Tensor, bev_hw: tuple[int, int]) -> torch.Tensor:
    """[B, 1, G, G] LiDAR histogram (axes x-bin from -32 m, y-bin from -32 m) -> [B, 1, Hb, Wb] on the
    target grid (rows x from 0 to 32 m, columns y from -32 m): its forward half, averaged down to the
    target's cells where they are coarser (at every preset they are the same size: a slice)."""
    half = lidar_bev[:, :, lidar_bev.shape[2] // 2:, :]
    return half if tuple(half.shape[2:]) == tuple(bev_hw) else F.adaptive_avg_pool2d(half, bev_hw)


class LidarRefine(nn.Module):
    """`lidar_refine`: logits [B, 7, Hb, Wb] + GAIN x a residual from convs over the coarse map's
    probabilities p, the LiDAR cells l and their products p * l (which class a point stands on: on
    a walkway a pedestrian, on a shoulder a cone, on a lane a car). The last conv starts at zero, so
    the refined map starts as the coarse one. On the toy of tests/models/test_map_head.py at a
    small-preset run's budget (228 steps at lr 6e-4): GAIN 1 drew no object; GAIN 10 over (p, l)
    vehicle / pedestrian IoU 0.77 / 0; GAIN 30 over (p, l, p * l) 0.98 / 0.21."""

    GAIN = 30.0

    def __init__(self, width: int, bev_hw: tuple[int, int]):
        super().__init__()
        self.bev_hw = bev_hw
        c = NUM_BEV_CLASSES
        self.net = nn.Sequential(
            nn.Conv2d(2 * c + 1, width, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(width, width, 3, padding=2, dilation=2), nn.ReLU(inplace=True),
            nn.Conv2d(width, width, 3, padding=4, dilation=4), nn.ReLU(inplace=True),
            nn.Conv2d(width, c, 1))
        nn.init.zeros_(self.net[-1].weight)
        nn.init.zeros_(self.net[-1].bias)

    def forward(self, logits: torch.Tensor, lidar_bev: torch.Tensor) -> torch.Tensor:
        lidar = lidar_on_target(lidar_bev.to(logits.dtype), self.bev_hw)
        # the convs see the coarse map's probabilities, in [0, 1] as the histogram's cells: fed its
        # logits (std ~25 after a small-preset run, the Gaussian map's far field at -hundreds) they
        # drowned the LiDAR channel and the residual came out the same on cells with and without points
        p = torch.softmax(logits, 1)
        return logits + self.GAIN * self.net(torch.cat([p, lidar, p * lidar], 1))


def lidar_refine(params: MapLossParams, preset: Preset) -> LidarRefine | None:
    return LidarRefine(params.lidar_refine, preset.bev_hw) if params.lidar_refine else None


def _needs_lidar(refine: LidarRefine | None, lidar_bev: torch.Tensor | None) -> None:
    if refine is not None and lidar_bev is None:
        raise ValueError("model.map_params.lidar_refine needs the LiDAR histogram: call the map head with lidar_bev")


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
        self.prior = cell_prior(params, preset)
        self.refine = lidar_refine(params, preset)

    def forward(self, repr: SceneRepr, lidar_bev: torch.Tensor | None = None) -> torch.Tensor:
        """SceneRepr with `gaussians` (and the [B, 1, G, G] LiDAR histogram with `lidar_refine`)
        -> [B, 7, Hb, Wb] log-probabilities."""
        return self.render(repr.gaussians, lidar_bev)

    def earlier(self, repr: SceneRepr, lidar_bev: torch.Tensor | None = None) -> list[torch.Tensor]:
        """The maps of every encoder block but the last (`repr.block_gaussians[:-1]`), first to last;
        empty unless `block_decay` asks for them."""
        if self.params.block_decay is None:
            return []
        return [self.render(g, lidar_bev) for g in repr.block_gaussians[:-1]]

    def render(self, gaussians: GaussianSet, lidar_bev: torch.Tensor | None = None) -> torch.Tensor:
        p = self.params
        _needs_lidar(self.refine, lidar_bev)
        out = gaussian_superposition(gaussians, self.centres, chunk_pixels=p.chunk_pixels,
                                     opacity_in_background=p.opacity_in_background,
                                     use_checkpoint=p.checkpoint_chunks and self.training)
        out = out.reshape(out.shape[0], out.shape[1], *self.bev_hw)
        if self.refine is not None:
            out = torch.log_softmax(self.refine(out, lidar_bev), dim=1)
        return out if self.prior is None else self.prior(out)


class ConvMapHead(nn.Module):
    """Conv decoder on a dense BEV grid, read out at the target cell centres (dense backends).

    `repr.bev` is [B, Cb, Hg, Wg] over x, y in [-32, 32] m with rows along x and columns along y,
    both increasing (the LiDAR BEV's [x-bin, y-bin] order). Two 3x3 convs on the grid (plus the
    cells' coordinates with `coord_channels`); then either a 1x1 conv to logits sampled bilinearly
    at the target cells (TransFuser), or, with `position_frequencies` > 0, a per-cell MLP of the
    features sampled at each target cell and sin/cos of its position.
    """

    def __init__(self, spec: ReprSpec, preset: Preset, params: MapLossParams):
        super().__init__()
        if spec.bev_channels is None:
            raise ValueError("a conv map head needs a backend that produces `bev`")
        h, f = params.hidden, params.position_frequencies
        self.params = params
        layers = [nn.Conv2d(spec.bev_channels + (2 if params.coord_channels else 0), h, 3, padding=1),
                  nn.ReLU(inplace=True), nn.Conv2d(h, h, 3, padding=1), nn.ReLU(inplace=True)]
        self.decoder = nn.Sequential(*layers) if f else nn.Sequential(*layers, nn.Conv2d(h, NUM_BEV_CLASSES, 1))
        self.cell_mlp = (nn.Sequential(nn.Conv2d(h + 4 * f, h, 1), nn.ReLU(inplace=True),
                                       nn.Conv2d(h, NUM_BEV_CLASSES, 1)) if f else None)
        centres = target_grid_centres(preset)  # [Hb, Wb, 2] (x, y)
        lidar_range = BEV_RANGE_M  # the dense grid's half-width (same 32 m as the LiDAR square)
        # grid_sample wants (column coordinate, row coordinate) in [-1, 1]: (y, x) normalised.
        grid = torch.stack([centres[..., 1], centres[..., 0]], dim=-1) / lidar_range
        self.register_buffer("grid", grid[None], persistent=False)
        # sin/cos of (x, y) / 32 m at pi * 2^k, k < f: periods from 64 m down to 64 m / 2^(f - 1)
        phase = (centres / lidar_range)[..., None] * (torch.pi * 2.0 ** torch.arange(f, dtype=torch.float32))
        enc = torch.cat([phase.sin(), phase.cos()], -1).flatten(-2).permute(2, 0, 1)  # [4f, Hb, Wb]
        self.register_buffer("position", enc[None], persistent=False)
        self.prior = cell_prior(params, preset)
        self.refine = lidar_refine(params, preset)

    def forward(self, repr: SceneRepr, lidar_bev: torch.Tensor | None = None) -> torch.Tensor:
        """SceneRepr with `bev` (and the [B, 1, G, G] LiDAR histogram with `lidar_refine`)
        -> [B, 7, Hb, Wb] log-probabilities."""
        _needs_lidar(self.refine, lidar_bev)
        bev = repr.bev
        b = bev.shape[0]
        if self.params.coord_channels:
            rows = torch.linspace(-1, 1, bev.shape[2], device=bev.device, dtype=bev.dtype)  # x: grid rows
            cols = torch.linspace(-1, 1, bev.shape[3], device=bev.device, dtype=bev.dtype)  # y
            coords = torch.stack(torch.meshgrid(rows, cols, indexing="ij"))[None].expand(b, -1, -1, -1)
            bev = torch.cat([bev, coords], 1)
        out = self.decoder(bev)
        grid = self.grid.expand(b, -1, -1, -1).to(out.dtype)
        sampled = F.grid_sample(out, grid, mode="bilinear", align_corners=False)
        if self.cell_mlp is not None:
            position = self.position.expand(b, -1, -1, -1).to(out.dtype)
            sampled = self.cell_mlp(torch.cat([sampled, position], 1))
        if self.refine is not None:
            sampled = self.refine(sampled.float(), lidar_bev)
        return torch.log_softmax(sampled.float(), dim=1) if self.prior is None else self.prior(sampled)


def build_map_head(spec: ReprSpec, preset: Preset, params: dict, *,
                   prefix: str = "model.map_params") -> nn.Module:
    """Gaussian superposition when the backend produces Gaussians, else the conv decoder on `bev`."""
    p = parse_params(MapLossParams, params, prefix=prefix)
    if spec.num_gaussians is not None:
        return GaussianMapHead(spec, preset, p)
    if p.block_decay is not None:
        raise UserError("block_decay supervises the Gaussians of every encoder block: it needs a backend that "
                        "produces Gaussians", key=f"{prefix}.block_decay", value=p.block_decay, allowed=[None])
    return ConvMapHead(spec, preset, p)
