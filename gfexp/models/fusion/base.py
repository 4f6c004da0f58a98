"""The fusion backend interface, and the small layers the three backends share.

A backend turns the sensor features into the shared `SceneRepr` (gfexp.models.repr). The Planner
owns the two backbones (so their parameter groups and checkpoints stay its business) and hands
them to the backend at every call, because `flatten` (TransFuser) must run them stage by stage:

    backend = FUSION.get(name).from_config(params, image=image_bb.spec(), lidar=lidar_bb.spec(),
                                           preset=Preset.get("tiny"))
    heads = build_heads(backend.spec())                      # shapes are handed over, not assumed
    scene = backend(feats, image_bb, lidar_bb)               # -> SceneRepr, same call for all

Call order inside `forward`: backbones (all stages, or interleaved with fusion blocks), fusion,
then the `SceneRepr`. `feats` is anything with the batched `Features` attributes used here:
camera [B, V, 3, H, W], lidar2img [B, V, 4, 4], lidar_bev [B, 1, G, G], status [B, 8].
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import torch
from torch import nn

from gfexp.configbase import Strict
from gfexp.data.contract import LIDAR_RANGE_M, Preset
from gfexp.errors import UserError
from gfexp.models.backbones import Backbone, BackboneSpec, validate_params
from gfexp.models.repr import ReprSpec, SceneRepr
from gfexp.registry import FUSION


class FusionBackend(nn.Module, ABC):
    """Base of every fusion backend: knobs in the constructor, one `forward` signature for all."""

    Params: ClassVar[type[Strict]]  # the pydantic model of the backend's knobs (its config block)

    def __init__(self, *, image: BackboneSpec, lidar: BackboneSpec, preset: Preset):
        super().__init__()
        self.image_spec, self.lidar_spec, self.preset = image, lidar, preset

    @abstractmethod
    def spec(self) -> ReprSpec:
        """The shapes of the `SceneRepr` this backend returns (heads are built from it)."""

    @abstractmethod
    def forward(self, feats: Any, image_backbone: Backbone, lidar_backbone: Backbone) -> SceneRepr:
        """Run the backbones and the fusion on a batch of `Features`; see the module docstring."""

    @classmethod
    def check(cls, params: Strict, *, image: BackboneSpec, lidar: BackboneSpec, preset: Preset,
              key: str) -> None:
        """Hook: raise a UserError naming the key for a setting that validates alone but is impossible
        together with the others or with the backbones/preset. No-op by default."""

    @classmethod
    def from_config(cls, params: dict | None, *, image: BackboneSpec, lidar: BackboneSpec, preset: Preset,
                    key: str = "model.fusion.params") -> "FusionBackend":
        """Validate `params` (errors name `key.<field>` and the rule), then build."""
        model = validate_params(cls.Params, params or {}, key)
        cls.check(model, image=image, lidar=lidar, preset=preset, key=key)
        return cls(image=image, lidar=lidar, preset=preset, **model.model_dump())

    # ---- helpers for the backends ------------------------------------------------------------

    @staticmethod
    def run_backbones(feats: Any, image_backbone: Backbone, lidar_backbone: Backbone
                      ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """All stages of both backbones: ([B, V, C_i, h_i, w_i] per stage, [B, C_i, g_i, g_i] per stage).

        The views share the image backbone, so they go through it as one batch of B * V images.
        """
        b, v = feats.camera.shape[:2]
        img = image_backbone(feats.camera.flatten(0, 1))
        img = [f.view(b, v, *f.shape[1:]) for f in img]
        return img, lidar_backbone(feats.lidar_bev)


def build_fusion(name: str, params: dict | None, *, image: BackboneSpec, lidar: BackboneSpec,
                 preset: Preset, key: str = "model.fusion") -> FusionBackend:
    """Look up `name` in the FUSION registry (unknown names list the valid ones) and build it."""
    cls = FUSION.get(name, key=f"{key}.name")
    return cls.from_config(params, image=image, lidar=lidar, preset=preset, key=f"{key}.params")


def require(ok: bool, message: str, *, key: str, value: Any = None, allowed: Any = None) -> None:
    """Raise a UserError naming `key` unless `ok` (for the `check` hooks)."""
    if not ok:
        raise UserError(message, key=key, value=value, allowed=allowed)


def check_levels(params, *, image, lidar, key: str) -> None:
    """`point_levels` / `image_levels` must be distinct stage indices of the LiDAR / image backbone."""
    for name, levels, spec in (("point_levels", params.point_levels, lidar),
                               ("image_levels", params.image_levels, image)):
        n = len(spec.out_channels)
        require(len(levels) > 0 and all(0 <= i < n for i in levels) and len(set(levels)) == len(levels),
                "levels must be distinct backbone stage indices", key=f"{key}.{name}", value=list(levels),
                allowed=list(range(n)))


# ---- shared layers ---------------------------------------------------------------------------


def sine_embed(pos: torch.Tensor, num_feats: int, temperature: float = 10000.0) -> torch.Tensor:
    """DAB-DETR sinusoidal embedding of positions normalised to [0, 1].

    pos [..., 2] -> [..., 2 * num_feats]: per coordinate, sin/cos of 2*pi*p / T^(2i/num_feats).
    """
    dim_t = torch.arange(num_feats, dtype=pos.dtype, device=pos.device)
    dim_t = temperature ** (2 * (dim_t // 2) / num_feats)
    angles = pos[..., None] * (2 * math.pi) / dim_t  # [..., 2, F]
    emb = torch.stack([angles[..., 0::2].sin(), angles[..., 1::2].cos()], -1).flatten(-2)
    return emb.flatten(-2)


class PosEmbed(nn.Module):
    """Positional embedding of BEV positions (paper Eq. 4, DAB-DETR): sine of the normalised (x, y),
    then a 2-layer MLP to `dim`."""

    def __init__(self, dim: int, range_m: float = LIDAR_RANGE_M):
        super().__init__()
        self.range_m = range_m
        self.mlp = nn.Sequential(nn.Linear(dim, dim), nn.ReLU(inplace=True), nn.Linear(dim, dim))

    def forward(self, xy: torch.Tensor) -> torch.Tensor:
        """xy [..., 2] metres -> [..., dim]."""
        norm = (xy + self.range_m) / (2 * self.range_m)
        return self.mlp(sine_embed(norm, self.mlp[0].in_features // 2))


class FFN(nn.Module):
    """x + MLP(x), then LayerNorm (post-norm, as GaussianFormer's add-norm op list)."""

    def __init__(self, dim: int, ratio: int = 4, dropout: float = 0.0):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, ratio * dim), nn.ReLU(inplace=True), nn.Dropout(dropout),
                                 nn.Linear(ratio * dim, dim), nn.Dropout(dropout))
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(x + self.net(x))


class AttnLayer(nn.Module):
    """Multi-head attention with residual and LayerNorm; positions are added to queries and keys only."""

    def __init__(self, dim: int, num_heads: int, dropout: float = 0.0, kdim: int | None = None):
        super().__init__()
        self.attn = nn.MultiheadAttention(dim, num_heads, dropout=dropout, batch_first=True,
                                          kdim=kdim, vdim=kdim)
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor, pos: torch.Tensor | None = None, memory: torch.Tensor | None = None,
                memory_pos: torch.Tensor | None = None) -> torch.Tensor:
        """x [B, N, D]; memory [B, S, Dk] (self-attention when None) -> [B, N, D]."""
        q = x if pos is None else x + pos
        if memory is None:
            k, v = q, x
        else:
            k, v = (memory if memory_pos is None else memory + memory_pos), memory
        out, _ = self.attn(q, k, v, need_weights=False)
        return self.norm(x + out)


class Neck(nn.Module):
    """Per level a 1x1 conv + GroupNorm to `dim` channels, so attention sees one width at all levels."""

    def __init__(self, channels: tuple[int, ...], dim: int, levels: tuple[int, ...]):
        super().__init__()
        self.levels = tuple(levels)
        groups = math.gcd(32, dim)
        self.proj = nn.ModuleList(
            [nn.Sequential(nn.Conv2d(channels[i], dim, 1), nn.GroupNorm(groups, dim)) for i in self.levels])

    def forward(self, maps: list[torch.Tensor]) -> list[torch.Tensor]:
        """maps: backbone outputs [N, C_i, h_i, w_i] -> the chosen levels as [N, dim, h_i, w_i]."""
        return [p(maps[i]) for p, i in zip(self.proj, self.levels)]


def bev_cell_centres(h: int, w: int, range_m: float = LIDAR_RANGE_M, *, device=None) -> torch.Tensor:
    """Ego (x, y) of the cell centres of an [h, w] LiDAR-layout grid (rows x, columns y) -> [h * w, 2]."""
    xs = -range_m + (torch.arange(h, device=device, dtype=torch.float32) + 0.5) * (2 * range_m / h)
    ys = -range_m + (torch.arange(w, device=device, dtype=torch.float32) + 0.5) * (2 * range_m / w)
    return torch.stack(torch.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)


def image_pos_embed(h: int, w: int, num_views: int, dim: int, *, device=None) -> torch.Tensor:
    """Fixed sine embedding of (view, column, row) for flattened multi-view image tokens -> [V * h * w, dim].

    The implicit branch's "vanilla" cross-attention needs some notion of where a key came from; a
    fixed embedding adds no parameters (the view enters through the column offset v * w)."""
    rows = (torch.arange(h, device=device, dtype=torch.float32) + 0.5) / h
    cols = (torch.arange(num_views * w, device=device, dtype=torch.float32) + 0.5) / (num_views * w)
    grid = torch.stack(torch.meshgrid(cols, rows, indexing="xy"), -1)  # [h, V*w, 2] (col, row)
    grid = grid.view(h, num_views, w, 2).permute(1, 0, 2, 3).reshape(-1, 2)
    return sine_embed(grid, dim // 2)


def feature_size(n: int, stride: int) -> int:
    """Side of a backbone output for an input side n: every stride-2 step (padded 3x3 / 7x7 convs,
    the padded max-pool) maps n to ceil(n / 2)."""
    while stride > 1:
        n, stride = -(-n // 2), stride // 2
    return n


def per_sample(t: torch.Tensor, b: int) -> torch.Tensor:
    """A learned tensor [...] repeated for a batch -> [b, ...].

    A copy, not `expand`: a view of a parameter taken under `torch.no_grad()` still reports
    requires_grad=True without a grad_fn, which breaks torch's module tracker (FlopCounterMode).
    """
    return t.unsqueeze(0).repeat(b, *([1] * t.dim()))
