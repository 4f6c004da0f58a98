"""The `model:` block: Planner = image backbone + LiDAR backbone + fusion backend + heads."""

from __future__ import annotations

from gfexp.configbase import Component, Strict


class PlannerConfig(Strict):
    image_backbone: Component = Component(name="tiny_cnn")
    lidar_backbone: Component = Component(name="tiny_cnn")
    fusion: Component = Component(name="gaussian")
    head: Component = Component(name="cascade")
    agent_head: bool = False
    map_head: bool = True
