"""Fusion backends, registered in `gfexp.registry.FUSION`: flatten (TransFuser), bev, gaussian."""

from gfexp.models.fusion import bev, flatten, gaussian  # noqa: F401  (register the three backends)
from gfexp.models.fusion.base import FusionBackend, build_fusion

__all__ = ["FusionBackend", "build_fusion"]
