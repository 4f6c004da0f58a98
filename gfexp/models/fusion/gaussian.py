"""`gaussian`: the GaussianFusion encoder (Liu et al. 2025, Sec. 3.1-3.2).

P learnable 2D Gaussians, spread uniformly over the scene at initialisation (Sec. 3.1), are
refined by `num_blocks` encoder blocks (gaussian_blocks.py). Each carries physical attributes
(mean m, scale s, rotation r as (sin, cos), semantic logits c over the 6 foreground classes,
opacity a, App. A) and two hidden features: f_exp (explicit branch: local, geometric; it alone
updates the physical attributes) and f_imp (implicit branch: global, for planning only).

SceneRepr: tokens = [f_exp; f_imp] of the last block (or the enabled branch only), positions =
the means, gaussians = the last block's GaussianSet (App. C supervises only the last block);
extras hold the Gaussians after every block, `gaussians/<attr>` [B, num_blocks + 1, P, ...]
(index 0 is the initialisation), for visualisation.

Every choice the paper leaves open (docs/reference.md §1) is a field of `GaussianFusion.Params` whose
`source` says where its default comes from; the released code's choices that differ are opt-in
values of the same fields (the `official` profile, docs/official.md).
"""

from __future__ import annotations

from typing import Any, Literal

import torch
from pydantic import Field
from torch import nn

from gfexp.configbase import Strict, cite
from gfexp.data.contract import LIDAR_RANGE_M, NUM_BEV_CLASSES, STATUS_DIM, VIEWS, Preset
from gfexp.models.backbones import Backbone, BackboneSpec
from gfexp.models.fusion.base import FusionBackend, check_levels, Neck, PosEmbed, bev_cell_centres, image_pos_embed, per_sample, \
    require, sine_embed
from gfexp.models.fusion.gaussian_blocks import ExplicitBranch, ImplicitBranch, Refine, SensorContext, \
    decode_gaussians
from gfexp.models.ops.deform_attn import flatten_levels
from gfexp.models.repr import GaussianSet, ReprSpec, SceneRepr
from gfexp.registry import FUSION

Range = tuple[float, float]
R_CFG = "gaussianfusion_config.py@1bdbbda"  # the released code's ResNet34 config (docs/reference.md §8)


class GaussianParams(Strict):
    """Knobs of the Gaussian encoder. Each field's `source` says where its default comes from
    (`gfexp plugins --params gaussian`); `released` is the authors' code's value where it differs,
    which the `official` profile sets (docs/official.md)."""

    num_gaussians: int = Field(512, ge=1, le=100_000, json_schema_extra=cite(
        "paper: §4.2, P = 512 (App. C sweeps 256/512/768); released code: 448 front + 64 back "
        "(random_samples_front/back, gaussianfusion_config.py@1bdbbda)"))
    dim: int = Field(128, ge=8, json_schema_extra=cite(
        f"paper: §4.2, Gaussian feature width 128; released code uses 256 with ResNet34 ({R_CFG} embed_dims) "
        "and 512 with V2-99 (gaussianfusion_config.py@53df1b3)", released=256))
    implicit_dim: int | None = Field(None, ge=8, json_schema_extra=cite(
        f"gfexp guess: None = dim, each branch as wide as the paper's one width (§4.2 is silent on a split); "
        f"released code: both branches at embed_dims ({R_CFG})"))
    num_blocks: int = Field(4, ge=1, le=16, json_schema_extra=cite(
        f"paper: §4.2 and App. C (3/4/5 swept, 4 best); released code: refiner_num 4 ({R_CFG})"))
    explicit: bool = Field(True, json_schema_extra=cite("paper: Table 4 switch, explicit Gaussian fusion (on in the "
                                                        "full model)"))
    implicit: bool = Field(True, json_schema_extra=cite(
        "paper: Table 4 switch, implicit fusion (on in the full model)"))
    num_heads: int = Field(8, ge=1, json_schema_extra=cite(
        f"released: 8 heads in every attention ({R_CFG} tf_num_head); the paper gives none"))
    num_groups: int = Field(4, ge=1, json_schema_extra=cite(
        "gfexp guess: 4 weight groups of the Sparse4D-style aggregation (docs/reference.md §1.3); released code samples with "
        "BEVFormer's MSDeformableAttention3D, 8 heads with their own weights "
        "(encoder/spatial_cross_attention.py@a6a3c89)", released=8))
    ffn_ratio: int = Field(4, ge=1, json_schema_extra=cite(
        f"released: FFN 1024 = 4 x 256 ({R_CFG} tf_d_ffn); the paper omits its FFNs (§3.2)"))
    dropout: float = Field(0.0, ge=0.0, lt=1.0, json_schema_extra=cite(f"released: tf_dropout 0 ({R_CFG})"))
    point_levels: tuple[int, ...] = Field((0, 1, 2, 3), json_schema_extra=cite(
        f"gfexp guess: all 4 LiDAR backbone stages (§3.2 says multi-scale, n_s unstated); released code: 3 FPN "
        f"levels of stages 2-4 ({R_CFG} out_indices (1, 2, 3), level_num 3)", released=(1, 2, 3)))
    image_levels: tuple[int, ...] = Field((0, 1, 2, 3), json_schema_extra=cite(
        "gfexp guess: all 4 image backbone stages; released code: timm resnet34's last 3 stages + FPN "
        "(encoder/sensor_backbone.py@53df1b3)", released=(1, 2, 3)))
    num_fixed_points: int = Field(5, ge=1, le=5, json_schema_extra=cite(
        "GaussianFormer: centre + points along the principal axes (2-D analogue of config/_base_/model.py); "
        "released code: the same 5 (encoder/encoder.py@a6a3c89 compute_gaussian_corners)"))
    fixed_offset: float = Field(0.45, gt=0.0, json_schema_extra=cite(
        "GaussianFormer: +-0.45 s (config/_base_/model.py); released code: +-s/2 "
        "(encoder/encoder.py@a6a3c89 compute_gaussian_corners)", released=0.5))
    num_learnable_points: int = Field(6, ge=0, le=64, json_schema_extra=cite(
        f"GaussianFormer: 6 (config/_base_/model.py; paper §3.2 has learnable points); released code: "
        f"num_learnable_pts 0 ({R_CFG})", released=0))
    learnable_scale: float = Field(1.0, gt=0.0, json_schema_extra=cite(
        "GaussianFormer: learnable_fixed_scale 1, points inside +-0.5 s (deformable_module.py)"))
    num_pillar_points: int = Field(4, ge=1, le=32, json_schema_extra=cite(
        f"gfexp guess: n_p = 4 (paper §3.2 names n_p only); released code: num_points_in_pillar 4 ({R_CFG})"))
    z_min: float = Field(-2.0, json_schema_extra=cite(
        f"gfexp guess: -2 m (paper §3.2: z_min unstated); released code: point_cloud_range z from -2 ({R_CFG})"))
    z_max: float = Field(4.0, json_schema_extra=cite(
        f"gfexp guess: 4 m (paper §3.2: z_max unstated); released code: fixed pillars up to 6 m "
        f"({R_CFG} point_cloud_range)", released=6.0))
    learned_pillar_top: bool = Field(True, json_schema_extra=cite(
        "paper: §3.2, the pillar top z_g in [z_min, z_max] is learnable (sigmoid of a linear map of f_exp: gfexp's "
        "form); released code: fixed linspace(z_min, z_max) (encoder/encoder.py@a6a3c89)", released=False))
    init_x_range: Range = Field((-LIDAR_RANGE_M, LIDAR_RANGE_M), json_schema_extra=cite(
        "gfexp guess: means uniform over the LiDAR square (paper §3.1: 'randomly generate'); released code: the same "
        "x range, split by back_gaussians (encoder/gaussian_init.py@a6a3c89)"))
    init_y_range: Range = Field((-LIDAR_RANGE_M, LIDAR_RANGE_M), json_schema_extra=cite(
        "gfexp guess: as init_x_range; released code: y in [-32, 32] m in front, the middle half behind "
        "(encoder/gaussian_init.py@a6a3c89)"))
    back_gaussians: int = Field(0, ge=0, json_schema_extra=cite(
        "gfexp: 0, every mean uniform over both ranges (paper §3.1); > 0 draws the last N means behind the ego "
        "(x in [x_low, 0], y in the middle half of init_y_range), the rest in front (x in [0, x_high]): released "
        "code's 448 + 64 (encoder/gaussian_init.py@a6a3c89)", released=64))
    learned_means: bool = Field(True, json_schema_extra=cite(
        "GaussianFormer: anchor_grad=True, the initial means are parameters (paper §3.1 is silent); released code: "
        "fixed random means (anchor_grad=False, gaussianfusion_config.py@1bdbbda)", released=False))
    init_scales: Literal["random", "middle"] = Field("random", json_schema_extra=cite(
        "GaussianFormer: scales uniform in [0, 1] before the scale_range map (model/lifter/gaussian_lifter.py); "
        "released code: all at the middle of scale_range (encoder/gaussian_init.py@a6a3c89)", released="middle"))
    predict_opacity: bool = Field(True, json_schema_extra=cite(
        "paper: App. A, the existence prior a_i is 'predicted by the network'; released code: no opacity, a_i = 1 "
        f"({R_CFG} include_opa False)", released=False))
    scale_range: Range = Field((0.1, 3.2), json_schema_extra=cite(
        "gfexp guess: metres, GaussianFormer-2's upper bound 3.2 with a 0.1 floor; GaussianFormer-2 and released code "
        f"use [0.01, 3.2] ({R_CFG} scale_range)", released=(0.01, 3.2)))
    mean_step: float | None = Field(4.0, gt=0.0, json_schema_extra=cite(
        f"GaussianFormer: unit_xyz 4 m bounds |dm| per block (refine_module_v2.py; None = unbounded as Eq. 5 reads); "
        f"released code: unit_xy 4 ({R_CFG})"))
    implicit_keys: Literal["lidar", "explicit"] = Field("lidar", json_schema_extra=cite(
        "paper: Eq. 2, the implicit branch cross-attends to the last LiDAR scale; released code: to the explicit "
        "Gaussians' features instead, no LiDAR (encoder/gs_imp_refiner.py@1bdbbda cross_attn_gs)",
        released="explicit"))
    # The implicit branch's attention is global (Eq. 2): tokens that start near 0 all take the same
    # first attention output through the residual and norm, and stay one copy of a single query.
    implicit_init_std: float = Field(0.02, gt=0.0, json_schema_extra=cite(
        "gfexp: 0.02, as every learned embedding here (GPT-2's init); released code: nn.Embedding's N(0, 1) "
        "(encoder/gaussian_init.py@a6a3c89)"))
    # The implicit features start as f_imp + Linear(status): without the ego's state their queries are
    # the same for every scene, and what they gather carries the planning cue the mlp head reads
    # (f_imp alone plans as well as [f_exp; f_imp], f_exp alone does not; issue 8).
    implicit_status: bool = Field(False, json_schema_extra=cite(
        "gfexp: off, the paper's f_imp is learned (§3.1); on is gfexp's issue-8 option, near the released "
        "implicit Gaussians' features from the ego status (docs/official.md, 'Not expressible yet')"))


@FUSION.register("gaussian")
class GaussianFusion(FusionBackend):
    Params = GaussianParams

    def __init__(self, *, image: BackboneSpec, lidar: BackboneSpec, preset: Preset, **knobs: Any):
        super().__init__(image=image, lidar=lidar, preset=preset)
        p = GaussianParams(**knobs)
        self.p = p
        self.dim, self.idim = p.dim, p.implicit_dim or p.dim
        self.num_classes = NUM_BEV_CLASSES - 1  # foreground classes 1..6
        self.mean_range = (p.init_x_range, p.init_y_range)
        self._init_anchors()
        if p.explicit:
            self._build_explicit()
        if p.implicit:
            self._build_implicit()

    # ---- construction --------------------------------------------------------------------------

    def _init_anchors(self) -> None:
        """Sec. 3.1 / GaussianFormer lifter: learnable anchors, uniform means and scales, identity
        rotation, opacity 0.5, random semantics; stored before their activations."""
        p, n = self.p, self.p.num_gaussians
        means = initial_means(n, p.back_gaussians, *self.mean_range)
        # Fixed means (released code) are a buffer under the same name, so a state dict keeps its keys.
        if p.learned_means:
            self.anchor_means = nn.Parameter(means)
        else:
            self.register_buffer("anchor_means", means)
        u = torch.rand(n, 2).clamp(0.05, 0.95) if p.init_scales == "random" else torch.full((n, 2), 0.5)
        self.anchor_scales = nn.Parameter(torch.logit(u))
        self.anchor_rotations = nn.Parameter(torch.tensor([0.0, 1.0]).repeat(n, 1))
        # Semantics and opacity are replaced by the first refinement (Eq. 5) when the explicit
        # branch runs, so they are learnable only without it (then they define the map alone);
        # an unused parameter would also break DDP's gradient bookkeeping.
        logits, opacity = torch.randn(n, self.num_classes), torch.zeros(n)
        if p.explicit:
            self.register_buffer("anchor_logits", logits)
            self.register_buffer("anchor_opacity", opacity)
        else:
            self.anchor_logits = nn.Parameter(logits)
            if p.predict_opacity:
                self.anchor_opacity = nn.Parameter(opacity)
            else:  # a_i = 1 (released code): an unused parameter would break DDP
                self.register_buffer("anchor_opacity", opacity)
        self.f_exp = nn.Parameter(torch.randn(n, self.dim) * 0.02) if p.explicit else None
        self.f_imp = nn.Parameter(torch.randn(n, self.idim) * p.implicit_init_std) if p.implicit else None

    def _build_explicit(self) -> None:
        p = self.p
        self.point_neck = Neck(self.lidar_spec.out_channels, p.dim, p.point_levels)
        self.image_neck = Neck(self.image_spec.out_channels, p.dim, p.image_levels)
        self.pos_exp = PosEmbed(p.dim)
        keypoints = dict(num_fixed=p.num_fixed_points, fixed_offset=p.fixed_offset,
                         num_learnable=p.num_learnable_points, learnable_scale=p.learnable_scale)
        self.explicit = nn.ModuleList([
            ExplicitBranch(p.dim, num_heads=p.num_heads, num_groups=p.num_groups, point_levels=len(p.point_levels),
                           image_levels=len(p.image_levels), num_views=len(VIEWS), keypoints=keypoints,
                           num_pillar=p.num_pillar_points, z_min=p.z_min, z_max=p.z_max,
                           learned_top=p.learned_pillar_top, ffn_ratio=p.ffn_ratio, dropout=p.dropout)
            for _ in range(p.num_blocks)])
        self.refine = nn.ModuleList([
            Refine(p.dim, num_classes=self.num_classes, scale_range=p.scale_range, mean_step=p.mean_step,
                   mean_range=self.mean_range, predict_opacity=p.predict_opacity) for _ in range(p.num_blocks)])

    def _build_implicit(self) -> None:
        p = self.p
        # The implicit branch reads the raw last scale; one projection per sensor to its width. With
        # implicit_keys "explicit" it reads the explicit Gaussians instead of the LiDAR (released code).
        if p.implicit_keys == "lidar":
            self.point_memory = nn.Linear(self.lidar_spec.out_channels[-1], self.idim)
        elif self.idim != p.dim:
            self.explicit_memory = nn.Linear(p.dim, self.idim)
        self.image_memory = nn.Linear(self.image_spec.out_channels[-1], self.idim)
        self.pos_imp = PosEmbed(self.idim)
        self.imp_status = nn.Linear(STATUS_DIM, self.idim) if p.implicit_status else None
        self.implicit = nn.ModuleList([ImplicitBranch(self.idim, num_heads=p.num_heads, ffn_ratio=p.ffn_ratio,
                                                      dropout=p.dropout) for _ in range(p.num_blocks)])

    @classmethod
    def check(cls, params: GaussianParams, *, image: BackboneSpec, lidar: BackboneSpec, preset: Preset,
              key: str) -> None:
        require(params.explicit or params.implicit, "at least one of the explicit and implicit branches must be on",
                key=f"{key}.explicit", value=params.explicit, allowed=[True])
        idim = params.implicit_dim or params.dim
        for name, width in (("dim", params.dim), ("implicit_dim", idim)):
            require(width % params.num_heads == 0 and width % 2 == 0, f"{name} must be even and divisible by "
                    f"num_heads ({params.num_heads})", key=f"{key}.{name}", value=width)
        require(params.dim % params.num_groups == 0, f"dim must be divisible by num_groups ({params.num_groups})",
                key=f"{key}.num_groups", value=params.num_groups)
        check_levels(params, image=image, lidar=lidar, key=key)
        require(params.z_min < params.z_max, "z_min must be below z_max", key=f"{key}.z_max", value=params.z_max)
        lo, hi = params.scale_range
        require(0 < lo < hi, "scale_range must be 0 < low < high", key=f"{key}.scale_range", value=[lo, hi])
        for name, (a, b) in (("init_x_range", params.init_x_range), ("init_y_range", params.init_y_range)):
            require(a < b, "range must be (low, high) with low < high", key=f"{key}.{name}", value=[a, b])
        cls._check_released_options(params, key=key)

    @staticmethod
    def _check_released_options(params: GaussianParams, *, key: str) -> None:
        """The opt-in choices of the released code need what they read."""
        back, (x0, x1) = params.back_gaussians, params.init_x_range
        require(back < params.num_gaussians, f"back_gaussians must be below num_gaussians ({params.num_gaussians})",
                key=f"{key}.back_gaussians", value=back)
        require(not back or x0 < 0 < x1, "back_gaussians needs init_x_range to span x = 0 (behind and in front)",
                key=f"{key}.init_x_range", value=[x0, x1])
        # Without the implicit branch nothing reads implicit_keys: a base that sets it still serves
        # the ablation rows that switch the branch off (Table 4).
        require(params.implicit_keys == "lidar" or params.explicit or not params.implicit,
                "implicit_keys 'explicit' needs the explicit branch on", key=f"{key}.implicit_keys",
                value=params.implicit_keys, allowed=["lidar"])

    def spec(self) -> ReprSpec:
        width = (self.dim if self.p.explicit else 0) + (self.idim if self.p.implicit else 0)
        return ReprSpec(dim=width, num_tokens=self.p.num_gaussians, num_gaussians=self.p.num_gaussians,
                        gaussian_classes=self.num_classes)

    # ---- forward -------------------------------------------------------------------------------

    def forward(self, feats: Any, image_backbone: Backbone, lidar_backbone: Backbone) -> SceneRepr:
        img, lidar = self.run_backbones(feats, image_backbone, lidar_backbone)
        b = lidar[0].shape[0]
        ctx = self._context(feats, img, lidar)
        g = self._initial(b)
        f_exp = per_sample(self.f_exp, b) if self.p.explicit else None
        f_imp = self._initial_implicit(feats.status, b) if self.p.implicit else None
        history = [g]
        for i in range(self.p.num_blocks):
            if self.p.explicit:
                f_exp = self.explicit[i](g, f_exp, self.pos_exp(g.means), ctx)
            if self.p.implicit:
                f_imp = self.implicit[i](f_imp, self.pos_imp(g.means), ctx, self._explicit_keys(f_exp))
            if self.p.explicit:  # only f_exp updates the physical attributes (Eq. 5)
                g = self.refine[i](g, f_exp)
            history.append(g)
        tokens = torch.cat([f for f in (f_exp, f_imp) if f is not None], -1)
        return SceneRepr(tokens=tokens, positions=g.means, status=feats.status, gaussians=g,
                         extras=_stack_history(history), block_gaussians=history[1:])

    def _initial_implicit(self, status: torch.Tensor, b: int) -> torch.Tensor:
        """[B, P, Di]: the learned f_imp, plus the projected ego status with implicit_status."""
        f_imp = per_sample(self.f_imp, b)
        return f_imp if self.imp_status is None else f_imp + self.imp_status(status.to(f_imp.dtype))[:, None]

    def _explicit_keys(self, f_exp: torch.Tensor | None) -> torch.Tensor | None:
        """What the implicit branch attends to instead of the LiDAR (implicit_keys "explicit"), else None."""
        if self.p.implicit_keys == "lidar":
            return None
        proj = getattr(self, "explicit_memory", None)
        return f_exp if proj is None else proj(f_exp)

    def _initial(self, b: int) -> GaussianSet:
        opacity = self.anchor_opacity if self.p.predict_opacity else None
        g = decode_gaussians(self.anchor_means, self.anchor_scales, self.anchor_rotations, self.anchor_logits,
                             opacity, self.p.scale_range)
        return GaussianSet(*(per_sample(t, b) for t in (g.means, g.scales, g.rotations, g.logits, g.opacity)))

    def _context(self, feats: Any, img: list[torch.Tensor], lidar: list[torch.Tensor]) -> SensorContext:
        """Flatten the sensor features once for all blocks."""
        ctx = SensorContext(lidar2img=feats.lidar2img, image_hw=tuple(feats.camera.shape[-2:]), range_m=LIDAR_RANGE_M)
        b, v = img[0].shape[:2]
        if self.p.explicit:
            maps = self.point_neck(lidar)
            ctx.lidar_value, ctx.lidar_shapes, ctx.lidar_starts = flatten_levels(maps, self.p.num_groups)
            maps = self.image_neck([f.flatten(0, 1) for f in img])
            ctx.image_value, ctx.image_shapes, ctx.image_starts = flatten_levels(maps, self.p.num_groups)
        if self.p.implicit and self.p.implicit_keys == "lidar":
            last = lidar[-1]  # [B, C, g, g]
            ctx.lidar_memory = self.point_memory(last.flatten(2).transpose(1, 2))
            norm = (bev_cell_centres(*last.shape[-2:], device=last.device) + LIDAR_RANGE_M) / (2 * LIDAR_RANGE_M)
            ctx.lidar_memory_pos = sine_embed(norm, self.idim // 2)[None]
        if self.p.implicit:
            last = img[-1]  # [B, V, C, h, w]
            ctx.image_memory = self.image_memory(last.permute(0, 1, 3, 4, 2).reshape(b, -1, last.shape[2]))
            ctx.image_memory_pos = image_pos_embed(*last.shape[-2:], v, self.idim, device=last.device)[None]
        return ctx


def initial_means(n: int, back: int, x_range: Range, y_range: Range) -> torch.Tensor:
    """[n, 2] means uniform over x_range x y_range; with back > 0 the last `back` lie behind the ego
    (x in [x_low, 0], y in the middle half of y_range) and the others in front (x in [0, x_high]),
    as the released code's 448 + 64 layout (encoder/gaussian_init.py@a6a3c89)."""
    (x0, x1), (y0, y1) = x_range, y_range
    u = torch.rand(n, 2)
    if not back:
        return torch.stack([x0 + (x1 - x0) * u[:, 0], y0 + (y1 - y0) * u[:, 1]], -1)
    front, rear = u[: n - back], u[n - back:]
    quarter = (y1 - y0) / 4
    return torch.cat([torch.stack([x1 * front[:, 0], y0 + (y1 - y0) * front[:, 1]], -1),
                      torch.stack([x0 * rear[:, 0], y0 + quarter + 2 * quarter * rear[:, 1]], -1)])


def _stack_history(history: list[GaussianSet]) -> dict[str, torch.Tensor]:
    """Per-block GaussianSets -> extras `gaussians/<attr>` [B, blocks + 1, P, ...] (detached: viz only)."""
    names = ("means", "scales", "rotations", "logits", "opacity")
    return {f"gaussians/{n}": torch.stack([getattr(g, n).detach() for g in history], 1) for n in names}

