"""One training sample from one scene record: `build_sample(record, preset) -> (Features, Targets)`.

Everything is taken at `records.CURRENT_INDEX` (t = 0) and expressed in the current ego frame
(rear axle on the ground, x forward, y left, z up):

- camera [3, 3, H, W], lidar2img [3, 4, 4]: `camera.render_cameras` / `camera.lidar2img`;
- lidar_bev [1, G, G]: `lidar.cast_lidar` points, `lidar.lidar_histogram`;
- status [8]: command one-hot, body-frame velocity and acceleration from the expert log at t = 0;
- trajectory [8, 3]: expert log at CURRENT_INDEX + 5 k, k = 1..8 (2 Hz over 4 s);
- bev_semantic [Hb, Wb]: `raster.semantic_bev` (rows x 0..32 m, columns y -32..+32 m);
- agents [30, 5], agents_mask [30]: vehicles with |x|, |y| <= 32 m, nearest first, zero-padded.

Determinism: the only randomness is the LiDAR noise and dropout, drawn from
`numpy.random.default_rng(seed)`; the same record and seed give byte-identical tensors.
"""

from __future__ import annotations

import numpy as np
import shapely
import torch

from gfexp.configbase import Strict
from gfexp.data.contract import (LIDAR_RANGE_M, NUM_FUTURE_POSES, Features, Preset, Targets, bev_grid,
                                 status_vector)
from gfexp.world.camera import CameraRig, render_cameras, rig_rays
from gfexp.world.lidar import LidarConfig, cast_lidar, lidar_histogram
from gfexp.world.raster import CLASS, EgoScene, semantic_bev, surface_texture
from gfexp.data.records import (
    CURRENT_INDEX, STEPS_PER_POSE, AgentType, Ego, SceneRecord, ego_to_world, poses_world_to_ego,
    world_to_ego,
)

# Prism heights per agent type (m); boxes stand on the ground.
BOX_HEIGHT_M = {AgentType.VEHICLE: 1.6, AgentType.PEDESTRIAN: 1.8, AgentType.STATIC: 1.0}
# Semantic BEV class of each agent type.
BOX_CLASS = {AgentType.STATIC: CLASS["static_object"], AgentType.VEHICLE: CLASS["vehicle"],
             AgentType.PEDESTRIAN: CLASS["pedestrian"]}


class SensorConfig(Strict):
    """Sensor models of the synthetic world. Errors name keys relative to this block
    (`lidar.dropout`, `cameras.views.0.hfov_deg`)."""

    lidar: LidarConfig = LidarConfig()
    cameras: CameraRig = CameraRig()


_DEFAULT_SENSORS = SensorConfig()


def build_sample(record: SceneRecord, preset: Preset | str, *, sensors: SensorConfig | None = None,
                 seed: int = 0) -> tuple[Features, Targets]:
    """Features and targets of `record` at t = 0, at the sizes of `preset`.

    Args:
        record: the scene (world frame).
        preset: image / grid sizes (`Preset.get("tiny")`, `Preset.get("paper")`, or the name).
        sensors: sensor models; None takes the defaults.
        seed: seeds the LiDAR noise and dropout.
    """
    preset = Preset.get(preset) if isinstance(preset, str) else preset
    feats, scene = _features(record, preset, sensors or _DEFAULT_SENSORS, seed)
    agents, mask = agent_targets(scene.boxes, scene.box_types, preset.num_agents)
    targs = Targets(
        trajectory=torch.from_numpy(trajectory_target(record)),
        bev_semantic=torch.from_numpy(semantic_bev(scene, bev_grid(preset), BOX_CLASS)),
        agents=torch.from_numpy(agents),
        agents_mask=torch.from_numpy(mask),
        token=record.token,
    )
    return feats, targs


def build_features(record: SceneRecord, preset: Preset | str, *, sensors: SensorConfig | None = None,
                   seed: int = 0) -> Features:
    """The Features of `build_sample` alone (same tensors), without the targets: what a planner
    sees in closed loop, where the record has no future to make targets of."""
    preset = Preset.get(preset) if isinstance(preset, str) else preset
    return _features(record, preset, sensors or _DEFAULT_SENSORS, seed)[0]


def _features(record: SceneRecord, preset: Preset, sensors: SensorConfig, seed: int):
    """(Features, the ego-frame scene they were rendered from)."""
    rig = sensors.cameras
    tex_grid = rig.texture_grid(preset.bev_cell_m / 2)
    scene = ego_scene(record, window=_window(tex_grid))
    texture = surface_texture(scene, tex_grid)
    hw = tuple(preset.camera_hw)
    rgb, _ = render_cameras(texture, tex_grid, scene.boxes, scene.box_types, rig, hw)
    points = cast_lidar(scene.boxes, sensors.lidar.resolved(preset), np.random.default_rng(seed))
    feats = Features(
        camera=torch.from_numpy(rgb),
        lidar2img=torch.from_numpy(rig_rays(rig, hw, tex_grid).l2i.astype(np.float32)),  # cached lidar2img
        lidar_bev=torch.from_numpy(lidar_histogram(points, preset.lidar_grid)),
        status=torch.from_numpy(status_feature(record)),
        token=record.token,
    )
    return feats, scene


def lidar_points(record: SceneRecord, preset: Preset | str, *, sensors: SensorConfig | None = None,
                 seed: int = 0) -> np.ndarray:
    """The ego-frame LiDAR points [M, 3] behind `build_sample(record, preset, sensors, seed)`'s
    `lidar_bev` (same rays, same noise and dropout draws), e.g. for a 3D viewer."""
    preset = Preset.get(preset) if isinstance(preset, str) else preset
    sensors = sensors or _DEFAULT_SENSORS
    boxes, _ = current_boxes(record)
    return cast_lidar(boxes, sensors.lidar.resolved(preset), np.random.default_rng(seed))


# ---- the scene around the ego -----------------------------------------------------------------


def _window(grid) -> tuple[float, float, float, float]:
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
