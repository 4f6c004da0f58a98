"""One training sample from one scene record: `build_sample(record, preset) -> (Features, Targets)`.

Everything is taken at `records.CURRENT_INDEX` (t = 0) and expressed in the current ego frame
(rear axle on the ground, x forward, y left, z up):

- camera [3, 3, H, W], lidar2img [3, 4, 4]: `camera.render_cameras` / `camera.lidar2img`;
- lidar_bev [1, G, G]: `lidar.cast_lidar` points, `lidar.lidar_histogram`;
- status [8]: command one-hot, body-frame velocity and acceleration from the expert log at t = 0;
- trajectory, bev_semantic, agents, agents_mask: `gfexp.data.targets.build_targets`, the target
  code every data source shares.

Determinism: the only randomness is the LiDAR noise and dropout, drawn from
`numpy.random.default_rng(seed)`; the same record and seed give byte-identical tensors.
"""

from __future__ import annotations

import numpy as np
import torch

from gfexp.configbase import Strict
from gfexp.data.contract import Features, Preset, Targets
from gfexp.data.raster import surface_texture
from gfexp.data.records import SceneRecord
from gfexp.data.targets import build_targets, current_boxes, ego_scene, scene_window, status_feature
from gfexp.world.camera import CameraRig, render_cameras, rig_rays
from gfexp.world.lidar import LidarConfig, cast_lidar, lidar_histogram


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
    return feats, build_targets(record, preset, scene)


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
    scene = ego_scene(record, window=scene_window(tex_grid))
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
