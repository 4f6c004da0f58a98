"""NAVSIM's synthetic scenes (navhard's second stage): the inputs a planner sees, read without
navsim or nuplan.

A synthetic scene is a pickle `<synthetic_scenes>/<scene_token>.pkl` of the dict navsim
`Scene.save_to_disk` writes (navsim/common/dataclasses.py): `scene_metadata` (log_name,
scene_token, map_name, initial_token, num_history_frames, num_future_frames,
corresponding_original_scene, ...), `frames` [{token, timestamp, roadblock_ids, traffic_lights,
annotations, ego_status {ego_pose, ego_velocity, ego_acceleration, driving_command,
in_global_frame}, lidar_path, camera_dict {cam_f0: {data_path, sensor2lidar_rotation,
sensor2lidar_translation, cam_intrinsic, distortion}, ...}}], `extended_traffic_light_data`,
`extended_detections_tracks`. The last two hold nuPlan objects, so `InertUnpickler` turns every
global outside numpy / builtins / pathlib into an inert placeholder that records its arguments and
state and runs nothing. navsim keys a synthetic scene by `scene_metadata.initial_token`
(`filter_synthetic_scenes` in navsim/common/dataloader.py).
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import numpy as np

from gfexp.data.sources.navsim.formats import _ALLOWED_GLOBALS
from gfexp.errors import UserError

_PATHS = {("pathlib", "PosixPath"), ("pathlib", "PurePosixPath"), ("pathlib", "Path"),
          ("pathlib", "WindowsPath"), ("pathlib", "PureWindowsPath")}


class Inert:
    """Stands for an object of a class gfexp does not load (`module`, `name`): nothing is run."""

    module = name = "?"

    def __new__(cls, *args, **kwargs):
        obj = object.__new__(cls)
        obj.args, obj.state = args, None
        return obj

    def __init__(self, *args, **kwargs):
        pass

    def __setstate__(self, state):
        self.state = state

    def __repr__(self) -> str:
        return f"<inert {self.module}.{self.name}>"


class InertUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) in _ALLOWED_GLOBALS or (module, name) in _PATHS:
            return super().find_class(module, name)
        return type(f"Inert_{name}", (Inert,), {"module": module, "name": name})


def load_synthetic_scene(path: str | Path) -> dict:
    path = Path(path)
    try:
        data = InertUnpickler(io.BytesIO(path.read_bytes())).load()
    except OSError as exc:
        raise UserError(f"cannot read the synthetic scene ({exc.strerror})", file=str(path)) from None
    except Exception as exc:
        raise UserError(f"not a NAVSIM synthetic scene ({type(exc).__name__}: {exc})", file=str(path)) from None
    if not isinstance(data, dict) or not {"scene_metadata", "frames"} <= set(data):
        raise UserError("a NAVSIM synthetic scene is a dict with scene_metadata and frames", file=str(path))
    return data


def select(folder: str | Path, spec) -> list[tuple[str, Path]]:
    """(initial_token, path) of the synthetic scenes to plan: those the scene filter's
    `synthetic_scene_tokens` lists, else all, within its `log_names` when set. (navsim, without
    explicit tokens, also keeps only scenes whose corresponding_original_scene ends a first-stage
    scene; gfexp keeps every scene of the folder then.)"""
    out = []
    wanted = set(spec.synthetic_scene_tokens) if spec.synthetic_scene_tokens is not None else None
    logs = set(spec.log_names) if spec.log_names is not None else None
    for path in sorted(Path(folder).glob("*.pkl")):
        meta = load_synthetic_scene(path)["scene_metadata"]
        token = str(meta["initial_token"])
        if (wanted is None or token in wanted) and (logs is None or str(meta["log_name"]) in logs):
            out.append((token, path))
    return out


def scene_inputs(scene: dict, sensor_root: str | Path):
    """(frame dict as the features code reads it, images {view: uint8}, points [6, N]) of the
    scene's current frame; a missing sensor file is a UserError naming it."""
    from gfexp.data.sources.navsim.formats import VIEW_CHANNEL, read_jpeg, read_pcd

    meta = scene["scene_metadata"]
    current = scene["frames"][int(meta["num_history_frames"]) - 1]
    status = current["ego_status"]
    root = Path(sensor_root)
    frame = {"token": str(meta["initial_token"]), "cams": {},
             "driving_command": np.asarray(status["driving_command"]),
             "ego_dynamic_state": np.r_[np.asarray(status["ego_velocity"]), np.asarray(status["ego_acceleration"])]}
    images = {}
    for view, channel in VIEW_CHANNEL.items():
        cam = current["camera_dict"].get(f"cam_{view}") or {}
        if not cam.get("data_path"):
            raise UserError("the synthetic scene has no image for a view gfexp needs", key=f"cam_{view}",
                            value=frame["token"])
        path = root / str(cam["data_path"])
        if not path.is_file():
            raise UserError("synthetic scene image missing", file=str(path))
        images[view] = read_jpeg(path)
        frame["cams"][channel] = cam
    if not current.get("lidar_path"):
        raise UserError("the synthetic scene has no LiDAR", key="lidar_path", value=frame["token"])
    lidar = root / str(current["lidar_path"])
    if not lidar.is_file():
        raise UserError("synthetic scene point cloud missing", file=str(lidar))
    return frame, images, read_pcd(lidar.read_bytes(), source=str(lidar))
