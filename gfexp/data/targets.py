"""Targets from a scene record, whatever source it came from: the expert trajectory, the semantic
BEV map, the agent boxes, and the status feature (`build_targets(record, preset)`).

The synthetic world (`gfexp.world.sample`) and the NAVSIM source (`gfexp.data.sources.navsim`)
both call this, so every source has one definition of each target. Everything is taken at
`records.CURRENT_INDEX` (t = 0), in the current ego frame (rear axle, x forward, y left):

- trajectory [8, 3]: expert log at CURRENT_INDEX + 5 k, k = 1..8 (2 Hz over 4 s);
- bev_semantic [Hb, Wb]: `raster.semantic_bev` (rows x 0..32 m, columns y -32..+32 m);
- agents [30, 5], agents_mask [30]: vehicles with |x|, |y| <= 32 m, nearest first, zero-padded;
- status [8]: command one-hot, body-frame velocity and acceleration from the expert log at t = 0.
"""

from __future__ import annotations

import numpy as np
import shapely
import torch

from gfexp.data.contract import LIDAR_RANGE_M, NUM_FUTURE_POSES, Preset, Targets, bev_grid, status_vector
from gfexp.data.raster import CLASS, EgoScene, semantic_bev
from gfexp.data.records import (
    CURRENT_INDEX, STEPS_PER_POSE, AgentType, Ego, SceneRecord, ego_to_world, poses_world_to_ego,
    world_to_ego,
)

# Prism heights per agent type (m); boxes stand on the ground.
BOX_HEIGHT_M = {AgentType.VEHICLE: 1.6, AgentType.PEDESTRIAN: 1.8, AgentType.STATIC: 1.0}
# Semantic BEV class of each agent type.
BOX_CLASS = {AgentType.STATIC: CLASS["static_object"], AgentType.VEHICLE: CLASS["vehicle"],
             AgentType.PEDESTRIAN: CLASS["pedestrian"]}


def build_targets(record: SceneRecord, preset: Preset | str, scene: EgoScene | None = None) -> Targets:
    """The Targets of `record` at t = 0 at the sizes of `preset`; `scene` is its ego-frame scene
    when the caller has it already (`ego_scene(record, scene_window(bev_grid(preset)))` otherwise)."""
    preset = Preset.get(preset) if isinstance(preset, str) else preset
    scene = scene or ego_scene(record, scene_window(bev_grid(preset)))
    agents, mask = agent_targets(scene.boxes, scene.box_types, preset.num_agents)
    return Targets(
        trajectory=torch.from_numpy(trajectory_target(record)),
        bev_semantic=torch.from_numpy(semantic_bev(scene, bev_grid(preset), BOX_CLASS)),
        agents=torch.from_numpy(agents),
        agents_mask=torch.from_numpy(mask),
        token=record.token,
    )


# ---- the scene around the ego -----------------------------------------------------------------


def scene_window(grid) -> tuple[float, float, float, float]:
    """Ego-frame rectangle (xmin, ymin, xmax, ymax) covering the texture and the BEV targets."""
    xmax = grid.x0 + grid.shape[0] * grid.cell
    ymax = grid.y0 + grid.shape[1] * grid.cell
    r = LIDAR_RANGE_M
    return min(grid.x0, -r), min(grid.y0, -r), max(xmax, r), max(ymax, r)


def ego_scene(record: SceneRecord, window: tuple[float, float, float, float]) -> EgoScene:
    """The record's map near the ego and its boxes at t = 0, in the ego frame.

    Polygons are clipped (in the world frame) to the axis-aligned bounds of `window`, an ego-frame
    rectangle (xmin, ymin, xmax, ymax), then moved into the ego frame; the rasterisers clip the rest.
    """
    pose = record.ego_pose
    xmin, ymin, xmax, ymax = window
    corners = ego_to_world(np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]]), pose)
    (wx0, wy0), (wx1, wy1) = corners.min(0), corners.max(0)
    m = record.map

    def near(geoms):
        geoms = np.asarray(list(geoms), dtype=object)
        if geoms.size == 0:
            return []
        clipped = shapely.clip_by_rect(geoms, wx0, wy0, wx1, wy1)
        clipped = clipped[~shapely.is_empty(clipped)]
        return list(shapely.transform(clipped, lambda xy: world_to_ego(xy, pose)))

    centerlines, boundaries = lane_lines(list(m.lanes.values()), pose, (wx0, wy0, wx1, wy1))
    boxes, types = current_boxes(record)
    return EgoScene(drivable=near([m.drivable]), walkways=near(m.walkways), crosswalks=near(m.crosswalks),
                    centerlines=centerlines, boundaries=boundaries, boxes=boxes, box_types=types)


def lane_lines(lanes: list, pose: np.ndarray, bounds: tuple[float, float, float, float]
               ) -> tuple[np.ndarray, np.ndarray]:
    """Ego-frame segments [S, 2, 2] of the centrelines of lanes with a point within `bounds`
    (world frame, widened by the lane width), and of the left and right edges of those outside
    intersections (lane markings). One vectorised pass over all lanes' concatenated points.
    """
    if not lanes:
        return np.zeros((0, 2, 2)), np.zeros((0, 2, 2))
    sizes = np.array([len(ln.centerline) for ln in lanes])
    starts = np.cumsum(sizes) - sizes
    pts = np.concatenate([ln.centerline for ln in lanes])
    pad = np.repeat([ln.width for ln in lanes], sizes)
    x0, y0, x1, y1 = bounds
    inside = (pts[:, 0] >= x0 - pad) & (pts[:, 0] <= x1 + pad) & (pts[:, 1] >= y0 - pad) & (pts[:, 1] <= y1 + pad)
    keep = np.add.reduceat(inside, starts) > 0
    marked = keep & ~np.array([ln.in_intersection for ln in lanes])
    lane = np.repeat(np.arange(len(lanes)), sizes)
    same = lane[1:] == lane[:-1]  # point k -> k + 1 is a segment of one lane
    ego = world_to_ego(pts, pose)
    left = ego + (pad / 2)[:, None] * vertex_normals(ego, starts)
    right = 2 * ego - left

    def segs(p: np.ndarray, which: np.ndarray) -> np.ndarray:
        use = same & which[lane[:-1]]
        return np.stack([p[:-1][use], p[1:][use]], axis=1)

    return segs(ego, keep), np.concatenate([segs(left, marked), segs(right, marked)])


def vertex_normals(points: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Unit left normals [K, 2] at the vertices of polylines concatenated in `points` [K, 2], the
    polylines starting at indices `starts`: the mean direction of the segments at each vertex."""
    seg = np.diff(points, axis=0)
    seg /= np.maximum(np.linalg.norm(seg, axis=1, keepdims=True), 1e-12)
    seg[starts[1:] - 1] = 0.0  # the jump from one polyline to the next is no segment
    tangent = np.zeros_like(points)
    tangent[:-1] += seg
    tangent[1:] += seg
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    return np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)


def offset_polyline(line: np.ndarray, dist: float) -> np.ndarray:
    """The polyline [K, 2] shifted by `dist` to its left (negative: right), along vertex normals."""
    return line + dist * vertex_normals(line, np.array([0]))


def current_boxes(record: SceneRecord) -> tuple[np.ndarray, np.ndarray]:
    """Agents present at t = 0 as ego-frame prisms [N, 6] and their types [N]."""
    b = record.agent_boxes[:, CURRENT_INDEX]
    ok = ~np.isnan(b).any(axis=1)
    b, types = b[ok], np.asarray(record.agent_types)[ok].astype(np.int64)
    out = np.empty((len(b), 6))
    out[:, :3] = poses_world_to_ego(b[:, :3], record.ego_pose)
    out[:, 3:5] = b[:, 3:5]
    out[:, 5] = [BOX_HEIGHT_M[AgentType(int(t))] for t in types]
    return out, types


# ---- targets and the status feature -----------------------------------------------------------


def agent_targets(boxes: np.ndarray, types: np.ndarray, slots: int) -> tuple[np.ndarray, np.ndarray]:
    """Nearest vehicles with |x|, |y| <= 32 m: (x, y, heading, length, width) [slots, 5] float32,
    zero-padded, and the valid mask [slots] bool. Ties in distance keep record order."""
    veh = boxes[(types == AgentType.VEHICLE) & (np.abs(boxes[:, 0]) <= LIDAR_RANGE_M)
                & (np.abs(boxes[:, 1]) <= LIDAR_RANGE_M)]
    veh = veh[np.argsort(np.hypot(veh[:, 0], veh[:, 1]), kind="stable")][:slots]
    agents = np.zeros((slots, 5), dtype=np.float32)
    agents[: len(veh)] = veh[:, :5]
    mask = np.zeros(slots, dtype=bool)
    mask[: len(veh)] = True
    return agents, mask


def trajectory_target(record: SceneRecord) -> np.ndarray:
    """Expert poses [8, 3] float32 at 0.5 s steps over 4 s, current ego frame."""
    idx = CURRENT_INDEX + STEPS_PER_POSE * np.arange(1, NUM_FUTURE_POSES + 1)
    return poses_world_to_ego(record.ego_log[idx, :3], record.ego_pose).astype(np.float32)


def status_feature(record: SceneRecord) -> np.ndarray:
    """[8] float32: command one-hot, body-frame (vx, vy), (ax, ay) at t = 0."""
    s = record.ego_log[CURRENT_INDEX]
    return status_vector(record.command, s[[Ego.VX, Ego.VY]], s[[Ego.AX, Ego.AY]])
