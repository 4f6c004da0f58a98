"""Fusion backends, registered in `gfexp.registry.FUSION`: flatten (TransFuser), bev, gaussian."""

from gfexp.models.fusion import gaussian  # noqa: F401  (registers "gaussian")
from gfexp.models.fusion.base import FusionBackend, build_fusion

__all__ = ["FusionBackend", "build_fusion"]
