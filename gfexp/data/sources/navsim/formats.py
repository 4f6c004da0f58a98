"""NAVSIM / OpenScene / nuPlan file formats: log pickles, PCD, JPEG, scene-filter YAML, the
TransFuser feature cache. Every key, dtype and shape is pinned to the file that defines it
(docs/navsim.md lists them with their sources); nothing here imports navsim or nuplan.

- Log pickle `navsim_logs/<split>/<log>.pkl`: a list of per-frame dicts at 2 Hz, written by
  OpenScene `DriveEngine/process_data/create_openscene_metadata.py` (keys `FRAME_KEYS`), read by
  navsim `navsim/common/dataloader.py` (`filter_scenes`). Read with `RestrictedUnpickler`: numpy
  arrays, numpy scalars and builtins only; anything else is refused before it is constructed.
- LiDAR `sensor_blobs/<split>/<log>/MergedPointCloud/<token>.pcd`: binary PCD, read by nuplan-devkit
  `database/utils/pointclouds/pointcloud.py` (`PointCloud.parse`, binary data only) into
  `to_pcd_bin2`: float32 [6, N] rows x, y, z, intensity, ring, lidar_info.
- Camera `sensor_blobs/<split>/<log>/CAM_*/<token>.jpg`: read by navsim `Cameras.from_camera_dict`
  as `np.array(Image.open(path))`, uint8 [H, W, 3] (1920 x 1080 in OpenScene: not verified by code, docs/navsim.md).
- Scene filter YAML (navsim `planning/script/config/common/train_test_split/scene_filter/*.yaml`),
  fields of navsim `SceneFilter` (`navsim/common/dataclasses.py`).
- Feature/target cache `<cache>/<log>/<token>/<builder>.gz`: gzip (compresslevel 1) pickle of
  dict[str, torch.Tensor] (navsim `planning/training/dataset.py`). Torch pickles can run code, so
  it is read only when the user says the files are trusted.
"""

from __future__ import annotations

import gzip
import io
import pickle
from pathlib import Path

import numpy as np
from pydantic import ConfigDict, Field, ValidationError

from gfexp.configbase import Strict
from gfexp.errors import UserError

# ---- log pickles ---------------------------------------------------------------------------------

# Keys of one frame dict (OpenScene create_openscene_metadata.py `info = {...}` and what follows it).
FRAME_KEYS = ("token", "frame_idx", "timestamp", "log_name", "log_token", "scene_name", "scene_token",
              "map_location", "roadblock_ids", "vehicle_name", "can_bus", "lidar_path",
              "lidar2ego_translation", "lidar2ego_rotation", "ego2global_translation",
              "ego2global_rotation", "ego_dynamic_state", "traffic_lights", "driving_command", "cams",
              "sample_prev", "sample_next", "ego2global", "lidar2ego", "lidar2global")
# What gfexp reads (a frame missing one of these is a UserError naming the key).
REQUIRED_KEYS = ("token", "timestamp", "log_name", "map_location", "roadblock_ids", "lidar_path",
                 "ego2global_translation", "ego2global_rotation", "ego_dynamic_state", "traffic_lights",
                 "driving_command", "cams")
# anns (absent in test builds): gt_boxes [N, 7] ego frame (x, y, z, l, w, h, yaw relative to the
# ego yaw); gt_names [N] str; gt_velocity_3d [N, 3] lidar frame; instance_tokens, track_tokens [N].
ANN_KEYS = ("gt_boxes", "gt_names", "gt_velocity_3d", "instance_tokens", "track_tokens")
# can_bus [18] (OpenScene helpers/canbus.py): x y z, qw qx qy qz, ax ay az, vx vy vz, wx wy wz, 0 0.
CAN_BUS_YAW_RATE = 15
# cams: channel -> {data_path, sensor2lidar_rotation [3, 3], sensor2lidar_translation [3],
# cam_intrinsic [3, 3], distortion [5]} (OpenScene helpers/nuplan_cameras_utils.py).
CAM_CHANNELS = ("CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2", "CAM_B0")
CAM_KEYS = ("data_path", "sensor2lidar_rotation", "sensor2lidar_translation", "cam_intrinsic", "distortion")
VIEW_CHANNEL = {"l0": "CAM_L0", "f0": "CAM_F0", "r0": "CAM_R0"}  # contract view -> channel

_ALLOWED_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer"),
    ("builtins", "set"), ("builtins", "frozenset"), ("builtins", "complex"), ("builtins", "slice"),
    ("builtins", "bytearray"), ("builtins", "range"),
    ("collections", "OrderedDict"),
}


class RefusedPickle(UserError):
    """A pickle asked for a global outside the allowed numpy/builtins set."""


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickles numpy arrays, numpy scalars and builtins only: any other global (os.system, a
    class from some module, torch storages) is refused before it is looked up."""

    def __init__(self, file, *, source: str = "?"):
        super().__init__(file)
        self._source = source

    def find_class(self, module: str, name: str):
        if (module, name) in _ALLOWED_GLOBALS:
            return super().find_class(module, name)
        raise RefusedPickle(f"refused to unpickle {module}.{name}: a NAVSIM log pickle holds only numpy "
                            "arrays and builtins", file=self._source)


def restricted_loads(data: bytes, *, source: str = "?"):
    return RestrictedUnpickler(io.BytesIO(data), source=source).load()


def load_log(path: str | Path) -> list[dict]:
    """A log pickle's frames, checked: a list of dicts with `REQUIRED_KEYS`."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise UserError(f"cannot read the log pickle ({exc.strerror})", file=str(path)) from None
    try:
        frames = restricted_loads(data, source=str(path))
    except RefusedPickle:
        raise
    except Exception as exc:  # truncated or not a pickle
        raise UserError(f"not a NAVSIM log pickle ({type(exc).__name__}: {exc})", file=str(path)) from None
    if not isinstance(frames, list) or not all(isinstance(f, dict) for f in frames):
        raise UserError("a NAVSIM log pickle holds a list of per-frame dicts", file=str(path),
                        value=type(frames).__name__)
    for i, frame in enumerate(frames):
        missing = [k for k in REQUIRED_KEYS if k not in frame]
        if missing:
            raise UserError(f"frame {i} lacks a key the conversion needs", file=str(path), key=missing[0],
                            allowed=REQUIRED_KEYS)
    return frames


def dump_log(frames: list[dict], path: str | Path) -> None:
    """Write frames as OpenScene does: a plain pickle of the list (protocol 4 for old readers)."""
    from gfexp.io import write_atomic

    write_atomic(Path(path), pickle.dumps(frames, protocol=4))


# ---- quaternions (w, x, y, z, as ego2global_rotation / lidar2ego_rotation) ----------------------


def quaternion_yaw(q) -> float:
    """Yaw of a unit quaternion (w, x, y, z): pyquaternion's `yaw_pitch_roll[0]`, as navsim
    `Scene._build_ego_status` takes it."""
    w, x, y, z = (float(v) for v in q)
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def yaw_quaternion(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def quaternion_matrix(q) -> np.ndarray:
    w, x, y, z = (float(v) for v in q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


# ---- PCD ---------------------------------------------------------------------------------------

PCD_FIELDS = ("x", "y", "z", "intensity", "ring", "lidar_info")  # nuplan to_pcd_bin2 rows
_PCD_TYPES = {("F", 4): np.float32, ("F", 8): np.float64, ("I", 1): np.int8, ("I", 2): np.int16,
              ("I", 4): np.int32, ("I", 8): np.int64, ("U", 1): np.uint8, ("U", 2): np.uint16,
              ("U", 4): np.uint32, ("U", 8): np.uint64}


def write_pcd(path: str | Path, points: np.ndarray) -> None:
    """Binary PCD v0.7 with the six float32 fields of nuPlan's merged point cloud; points [N, 6]."""
    from gfexp.io import write_atomic

    pts = np.ascontiguousarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != len(PCD_FIELDS):
        raise UserError("points must be [N, 6]", key="points", value=pts.shape)
    n = len(pts)
    header = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
              f"FIELDS {' '.join(PCD_FIELDS)}\nSIZE {' '.join(['4'] * 6)}\nTYPE {' '.join(['F'] * 6)}\n"
              f"COUNT {' '.join(['1'] * 6)}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n"
              "DATA binary\n")
    write_atomic(Path(path), header.encode("ascii") + pts.tobytes())


def read_pcd(data: bytes, *, source: str = "?") -> np.ndarray:
    """A binary PCD as float32 [6, N] (x, y, z, intensity, ring, lidar_info), as nuplan's
    `LidarPointCloud.load_pcd` returns it. ASCII / compressed PCDs are refused, as nuplan does."""
    stream = io.BytesIO(data)
    header = {}
    while True:
        line = stream.readline()
        if not line:
            raise UserError("not a PCD file (no DATA line)", file=source)
        text = line.decode("ascii", "replace").strip()
        if not text or text.startswith("#"):
            continue
        key, *vals = text.split()
        header[key.lower()] = vals
        if key.lower() == "data":
            break
    if header["data"][0] != "binary":
        raise UserError("only binary PCD data is supported (as nuplan-devkit)", file=source,
                        value=header["data"][0], allowed=["binary"])
    try:
        fields, sizes, types = header["fields"], list(map(int, header["size"])), header["type"]
        n = int(header["points"][0])
        dtype = np.dtype([(f, _PCD_TYPES[(t, s)]) for f, t, s in zip(fields, types, sizes)])
    except (KeyError, ValueError) as exc:
        raise UserError(f"damaged PCD header ({exc})", file=source) from None
    body = stream.read(dtype.itemsize * n)
    if len(body) < dtype.itemsize * n:
        raise UserError(f"truncated PCD: {n} points announced, {len(body) // dtype.itemsize} present", file=source)
    rows = np.frombuffer(body, dtype)
    missing = [f for f in PCD_FIELDS if f not in fields]
    if missing:
        raise UserError("PCD lacks a field of nuPlan's merged point cloud", file=source, key=missing[0],
                        allowed=PCD_FIELDS)
    return np.stack([rows[f].astype(np.float32) for f in PCD_FIELDS])


# ---- JPEG --------------------------------------------------------------------------------------


def read_jpeg(path: str | Path) -> np.ndarray:
    """uint8 [H, W, 3], as navsim `np.array(Image.open(path))`."""
    from PIL import Image

    with Image.open(path) as img:
        return np.array(img.convert("RGB"))


def write_jpeg(path: str | Path, rgb: np.ndarray, quality: int = 95) -> None:
    from PIL import Image

    from gfexp.io import write_atomic

    buf = io.BytesIO()
    Image.fromarray(np.asarray(rgb, dtype=np.uint8)).save(buf, format="JPEG", quality=quality)
    write_atomic(Path(path), buf.getvalue())


# ---- scene filter ------------------------------------------------------------------------------


class SceneFilterSpec(Strict):
    """navsim `SceneFilter` (navsim/common/dataclasses.py): the fields that choose scenes. The
    two-stage (synthetic scene) fields are accepted and ignored: gfexp reads original scenes only."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)
    target: str | None = Field(None, alias="_target_")
    convert: str | None = Field(None, alias="_convert_")
    num_history_frames: int = Field(4, ge=1)
    num_future_frames: int = Field(10, ge=8)  # the contract needs 8 future frames (4 s)
    frame_interval: int | None = Field(None, ge=1)  # None: num_frames (navsim __post_init__)
    has_route: bool = True
    max_scenes: int | None = Field(None, ge=1)
    log_names: list[str] | None = None
    tokens: list[str] | None = None
    include_synthetic_scenes: bool = False
    all_mapping: object = None
    synthetic_scene_tokens: list[str] | None = None
    reactive_synthetic_initial_tokens: list[str] | None = None
    non_reactive_synthetic_initial_tokens: list[str] | None = None

    @property
    def num_frames(self) -> int:
        return self.num_history_frames + self.num_future_frames

    @property
    def interval(self) -> int:
        return self.frame_interval or self.num_frames


def load_scene_filter(path: str | Path) -> SceneFilterSpec:
    import yaml

    from gfexp.config import user_error_from

    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise UserError(f"cannot read the scene filter ({exc.strerror})", file=str(path)) from None
    except yaml.YAMLError as exc:
        raise UserError(f"not YAML ({exc})", file=str(path)) from None
    if not isinstance(raw, dict):
        raise UserError("a scene filter is a mapping of SceneFilter fields", file=str(path))
    try:
        return SceneFilterSpec.model_validate(raw)
    except ValidationError as exc:
        raise user_error_from(exc, SceneFilterSpec, file=str(path)) from None


def dump_scene_filter(spec: dict, path: str | Path) -> None:
    import yaml

    from gfexp.io import write_atomic

    body = {"_target_": "navsim.common.dataclasses.SceneFilter", "_convert_": "all", **spec}
    write_atomic(Path(path), yaml.safe_dump(body, sort_keys=False).encode())


def split_scenes(frames: list[dict], spec: SceneFilterSpec) -> list[tuple[int, str]]:
    """(start frame, token) of the scenes navsim `filter_scenes` cuts from one log: windows of
    `num_frames` every `frame_interval` frames, too-short windows dropped, windows without a route
    at the current frame dropped when `has_route`, the token that of frame num_history_frames - 1,
    kept when `tokens` is unset or lists it. (`max_scenes` is applied by the caller, over logs.)"""
    wanted = set(spec.tokens) if spec.tokens is not None else None
    out = []
    for start in range(0, len(frames), spec.interval):
        window = frames[start:start + spec.num_frames]
        if len(window) < spec.num_frames:
            continue
        current = window[spec.num_history_frames - 1]
        if spec.has_route and len(current["roadblock_ids"]) == 0:
            continue
        if wanted is not None and current["token"] not in wanted:
            continue
        out.append((start, str(current["token"])))
    return out


# ---- the TransFuser feature / target cache -------------------------------------------------------

# navsim/agents/transfuser/transfuser_features.py: builder unique names and their keys.
FEATURE_BUILDER = "transfuser_feature"
TARGET_BUILDER = "transfuser_target"
FEATURE_KEYS = {"camera_feature": (3, 256, 1024), "lidar_feature": (1, 256, 256), "status_feature": (8,)}
TARGET_KEYS = {"trajectory": (8, 3), "agent_states": (30, 5), "agent_labels": (30,),
               "bev_semantic_map": (128, 256)}


def cache_path(cache: str | Path, log: str, token: str, builder: str) -> Path:
    return Path(cache) / log / token / f"{builder}.gz"


def load_cache_file(path: str | Path, *, trusted: bool) -> dict:
    """One cache file's dict of tensors. Only with `trusted`: a torch pickle can run any code."""
    if not trusted:
        raise UserError("NAVSIM cache files are torch pickles, which can run code when loaded; set "
                        "data.navsim.trusted_cache only for files you made or trust", file=str(path),
                        key="data.navsim.trusted_cache")
    try:
        with gzip.open(path, "rb") as f:
            data = pickle.load(f)  # trusted by the user's explicit choice
    except OSError as exc:
        raise UserError(f"cannot read the cache file ({exc})", file=str(path)) from None
    if not isinstance(data, dict):
        raise UserError("a NAVSIM cache file holds a dict of tensors", file=str(path))
    return data


def dump_cache_file(path: str | Path, data: dict) -> None:
    """Write as navsim `dump_feature_target_to_pickle`: gzip, compresslevel 1, pickle of the dict."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with gzip.open(path, "wb", compresslevel=1) as f:
        pickle.dump(data, f)
