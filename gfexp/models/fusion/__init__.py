"""Fusion backends, registered in `gfexp.registry.FUSION`: flatten (TransFuser), bev, gaussian.

`TINY_PARAMS` are small settings of each backend for the CPU `tiny` preset (tests, smoke sweeps);
`paper_fusion_params()` counts backbones and backends at the paper preset, for `gfexp bench params`.
"""

from __future__ import annotations

from gfexp.models.fusion import bev, flatten, gaussian  # noqa: F401  (register the three backends)
from gfexp.models.fusion.base import FusionBackend, build_fusion

__all__ = ["FusionBackend", "build_fusion", "TINY_PARAMS", "paper_fusion_params"]

# Forward + backward of a batch of 2 with tiny_cnn backbones takes well under a second on one CPU core.
TINY_PARAMS: dict[str, dict] = {
    "flatten": dict(img_anchors=(2, 8), lidar_anchors=(4, 4), dim=32, bev_channels=16),
    "bev": dict(dim=32, bev_size=16, num_layers=1, num_convs=1, token_stride=2, num_heads=4),
    "gaussian": dict(num_gaussians=64, dim=32, num_blocks=2, num_heads=4),
}

# The paper's fusion variants (Tables 4 and 6) as (backend, params).
PAPER_VARIANTS: dict[str, tuple[str, dict]] = {
    "flatten": ("flatten", {}),
    "bev": ("bev", {}),
    "gaussian": ("gaussian", {}),
    "gaussian_explicit": ("gaussian", {"implicit": False}),
    "gaussian_implicit": ("gaussian", {"explicit": False}),
}


def paper_fusion_params(backbone: str = "resnet34") -> dict[str, int]:
    """Parameter counts at the paper preset: `backbones` (image + LiDAR) and each fusion variant alone.

    Heads are not included (they are built from the backend's spec by the planner).
    """
    from gfexp.data.contract import Preset
    from gfexp.models.backbones import build_backbone

    def count(module) -> int:
        return sum(p.numel() for p in module.parameters())

    preset = Preset.get("paper")
    image = build_backbone(backbone, {}, in_chans=3, key="model.image_backbone")
    lidar = build_backbone(backbone, {}, in_chans=1, key="model.lidar_backbone")
    out = {"backbones": count(image) + count(lidar)}
    for name, (backend, params) in PAPER_VARIANTS.items():
        out[name] = count(build_fusion(backend, params, image=image.spec(), lidar=lidar.spec(), preset=preset))
    return out
