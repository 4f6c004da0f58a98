"""`lidar_only`: a fusion backend that uses the LiDAR BEV features alone (the no-camera ablation).

One LiDAR backbone stage is projected to width D by a 1x1 convolution; that grid is the dense BEV
the map head decodes, and its cells (average-pooled by `token_stride`) are the scene tokens, at
their cell centres. The image backbone is not run, so its parameters stay untouched.
"""

from __future__ import annotations

import math
from typing import Any

import torch.nn.functional as F
from pydantic import Field
from torch import nn

from gfexp.configbase import Strict
from gfexp.data.contract import Preset
from gfexp.models.backbones import Backbone, BackboneSpec
from gfexp.models.fusion.base import FusionBackend, bev_cell_centres, require
from gfexp.models.repr import ReprSpec, SceneRepr


class LidarOnlyParams(Strict):
    dim: int = Field(64, ge=8)  # D
    level: int = Field(-2, ge=-4, le=3)  # which LiDAR backbone stage (-1: the coarsest)
    token_stride: int = Field(1, ge=1)  # tokens = the grid pooled by this


class LidarOnlyFusion(FusionBackend):
    Params = LidarOnlyParams

    def __init__(self, *, image: BackboneSpec, lidar: BackboneSpec, preset: Preset, **knobs: Any):
        super().__init__(image=image, lidar=lidar, preset=preset)
        p = self.p = LidarOnlyParams(**knobs)
        self.proj = nn.Conv2d(lidar.out_channels[p.level], p.dim, kernel_size=1)
        self.side = math.ceil(preset.lidar_grid / lidar.out_strides[p.level])  # grid cells per side
        self.token_side = self.side // p.token_stride

    @classmethod
    def check(cls, params: LidarOnlyParams, *, image: BackboneSpec, lidar: BackboneSpec,
              preset: Preset, key: str) -> None:
        require(-len(lidar.out_channels) <= params.level < len(lidar.out_channels),
                "not a LiDAR backbone stage", key=f"{key}.level", value=params.level)

    def spec(self) -> ReprSpec:
        return ReprSpec(dim=self.p.dim, num_tokens=self.token_side ** 2, bev_channels=self.p.dim,
                        bev_hw=(self.side, self.side))

    def forward(self, feats: Any, image_backbone: Backbone, lidar_backbone: Backbone) -> SceneRepr:
        grid = self.proj(lidar_backbone(feats.lidar_bev)[self.p.level])  # [B, D, S, S]
        pooled = F.avg_pool2d(grid, self.p.token_stride) if self.p.token_stride > 1 else grid
        b = grid.shape[0]
        positions = bev_cell_centres(self.token_side, self.token_side, device=grid.device)
        return SceneRepr(tokens=pooled.flatten(2).transpose(1, 2), positions=positions.expand(b, -1, -1),
                         status=feats.status, bev=grid)
