"""The `model:` block: Planner = image backbone + LiDAR backbone + fusion backend + heads.

The paper's ablation switches are dotted keys of this block (see `gfexp.models.planner`):
fusion type `model.fusion.name`, planning head `model.head.name` (`mlp` or `cascade`), cascade
stages `model.head.params.stages`, agent head `model.agent_head`; the Gaussian backend's own keys
(number of Gaussians, encoder blocks, explicit/implicit branches) live in `model.fusion.params`.
"""

from __future__ import annotations

from typing import Any

from gfexp.configbase import Component, Strict


class PlannerConfig(Strict):
    image_backbone: Component = Component(name="tiny_cnn")
    lidar_backbone: Component = Component(name="tiny_cnn")
    fusion: Component = Component(name="gaussian")
    head: Component = Component(name="cascade")
    agent_head: bool = False  # paper Table 4: the final model has none
    map_head: bool = True  # map supervision in training (skipped at inference)
    agent_params: dict[str, Any] = {}  # gfexp.models.heads.agents.AgentHeadParams
    map_params: dict[str, Any] = {}  # gfexp.models.heads.bev_map.MapLossParams
