"""A scene record's map and agents at t = 0 in the ego frame: what every drawing of a scene shows.

Shared by the rerun recording (`gfexp/viz/rerun.py`) and the report's matplotlib BEV panels
(`gfexp/report/figures.py`), so both draw the same geometry. numpy and shapely only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gfexp.data.records import CURRENT_INDEX, AgentType, SceneRecord, box_corners, ego_box, world_to_ego

MAP_LAYERS = ("walkways", "crosswalks", "intersections")


@dataclass
class EgoScene:
    """Ego-frame geometry (metres, x forward, y left) of one scene at t = 0."""

    lanes: list[np.ndarray]  # centrelines [n, 2]
    drivable: list[np.ndarray]  # exterior rings [n, 2] of the drivable area
    holes: list[np.ndarray]  # interior rings [n, 2] of the drivable area (not drivable)
    layers: dict[str, list[np.ndarray]]  # MAP_LAYERS -> exterior rings [n, 2]
    boxes: np.ndarray  # [A, 4, 2] agent box corners
    kinds: list[AgentType] = field(default_factory=list)  # one per box
    ego: np.ndarray = field(default_factory=lambda: np.zeros((4, 2)))  # the ego's box corners


def ego_scene(record: SceneRecord) -> EgoScene:
    pose = record.ego_pose
    to_ego = lambda ring: world_to_ego(np.asarray(ring.coords), pose)  # noqa: E731
    polygons = _polygons(record.map.drivable)
    boxes = record.agent_boxes[:, CURRENT_INDEX]
    present = ~np.isnan(boxes[:, 0])
    boxes = boxes[present].copy()
    boxes[:, :2] = world_to_ego(boxes[:, :2], pose)
    boxes[:, 2] -= pose[2]
    # the ego's box at its own rear-axle origin, heading 0 (the box is ahead of the rear axle)
    ego = box_corners(ego_box(np.zeros(3)))
    return EgoScene(
        lanes=[world_to_ego(lane.centerline, pose) for lane in record.map.lanes.values()],
        drivable=[to_ego(p.exterior) for p in polygons],
        holes=[to_ego(r) for p in polygons for r in p.interiors],
        layers={name: [to_ego(g.exterior) for g in getattr(record.map, name) if hasattr(g, "exterior")]
                for name in MAP_LAYERS},
        boxes=box_corners(boxes).reshape(-1, 4, 2),
        kinds=[AgentType(k) for k in record.agent_types[present]],
        ego=ego,
    )


def _polygons(geom) -> list:
    """The polygons of a Polygon or MultiPolygon (empty for anything else)."""
    if geom is None or geom.is_empty:
        return []
    parts = getattr(geom, "geoms", [geom])
    return [p for p in parts if hasattr(p, "exterior")]
