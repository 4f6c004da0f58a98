"""Model operators: deformable attention in pure torch (fused kernels may come later behind a flag)."""

from gfexp.models.ops.deform_attn import (
    DeformableAggregation,
    MSDeformAttn,
    MultiViewDeformAttn,
    bev_points_to_grid,
    flatten_levels,
    lift_pillars,
    ms_deform_attn,
    project_points,
)

__all__ = ["DeformableAggregation", "MSDeformAttn", "MultiViewDeformAttn", "bev_points_to_grid",
           "flatten_levels", "lift_pillars", "ms_deform_attn", "project_points"]
