"""Scene records: everything the scorer and the closed-loop evaluator need beyond the tensors.

A `SceneRecord` is addressed by the sample's `token`. All geometry is in the *world* frame (metres,
radians, x east / y north, heading counter-clockwise from +x); `SceneRecord.ego_pose` gives the
current ego (rear-axle) pose so anything can be moved into the ego frame with `world_to_ego`.

Time axis: `NUM_STEPS` states at 10 Hz. Index `CURRENT_INDEX` is t = 0 (the current frame); the
1.5 s before it hold the history (the 4 history frames at 2 Hz are indices 0, 5, 10, 15), the 4 s
after it the horizon.

Records round-trip through disk unchanged (`save` / `load`): arrays go into one `.npz`, shapely
geometry as WKB bytes, scalars and connectivity as JSON.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from enum import IntEnum
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from gfexp.data.contract import (
    NUM_FUTURE_POSES,
    NUM_HISTORY_FRAMES,
    POSE_INTERVAL_S,
    SIM_DT_S,
)
from gfexp.io import write_npz

STEPS_PER_POSE = round(POSE_INTERVAL_S / SIM_DT_S)  # 5
HISTORY_STEPS = (NUM_HISTORY_FRAMES - 1) * STEPS_PER_POSE  # 15 steps = 1.5 s before t = 0
HORIZON_STEPS = NUM_FUTURE_POSES * STEPS_PER_POSE  # 40 steps = 4 s
CURRENT_INDEX = HISTORY_STEPS
NUM_STEPS = HISTORY_STEPS + 1 + HORIZON_STEPS  # 56


class AgentType(IntEnum):
    VEHICLE = 0  # moving or parked car (BEV class 5, NC 0 when hit)
    PEDESTRIAN = 1  # (BEV class 6, NC 0)
    STATIC = 2  # cone, barrier, generic object (BEV class 4, NC 0.5)


class LightState(IntEnum):
    GREEN = 0
    YELLOW = 1
    RED = 2


class Ego(IntEnum):
    """Columns of an ego state row (rear-axle reference point, world frame)."""

    X = 0
    Y = 1
    HEADING = 2
    VX = 3  # body-frame longitudinal velocity, m/s
    VY = 4  # body-frame lateral velocity, m/s
    AX = 5  # body-frame longitudinal acceleration, m/s^2
    AY = 6  # body-frame lateral acceleration, m/s^2
    YAW_RATE = 7  # rad/s
    STEER = 8  # front-wheel steering angle, rad


EGO_STATE_DIM = len(Ego)


@dataclass(frozen=True)
class VehicleParams:
    """Ego vehicle geometry: nuPlan's Chrysler Pacifica, as NAVSIM uses."""

    length: float = 5.176
    width: float = 2.297
    wheel_base: float = 3.089
    rear_axle_to_center: float = 1.461  # centre of the box is this far ahead of the rear axle
    max_steer: float = np.pi / 3


PACIFICA = VehicleParams()


@dataclass
class Lane:
    """One lane (or an intersection connector), centreline in the direction of travel."""

    id: int
    centerline: np.ndarray  # [K, 2] float64, world frame
    width: float  # m
    speed_limit: float  # m/s
    successors: tuple[int, ...] = ()
    predecessors: tuple[int, ...] = ()
    left: int | None = None  # neighbouring lane with the same direction, to the left
    right: int | None = None
    in_intersection: bool = False  # a connector through an intersection
    light_id: int | None = None  # traffic light governing entry into this lane
    road_id: int = -1

    def polygon(self) -> BaseGeometry:
        """The lane's area: its centreline buffered by half its width, flat ends."""
        return shapely.LineString(self.centerline).buffer(self.width / 2, cap_style="flat")


@dataclass
class TrafficLight:
    id: int
    stop_line: np.ndarray  # [2, 2] world frame, across the lanes it governs
    lane_ids: tuple[int, ...]  # connector lanes it governs (their entry is blocked when red)


@dataclass
class MapRecord:
    lanes: dict[int, Lane]
    drivable: BaseGeometry  # union of road and intersection surface (Polygon / MultiPolygon)
    walkways: list[BaseGeometry] = field(default_factory=list)
    crosswalks: list[BaseGeometry] = field(default_factory=list)
    intersections: list[BaseGeometry] = field(default_factory=list)
    lights: list[TrafficLight] = field(default_factory=list)


@dataclass
class SceneRecord:
    """One sample's scene: map, every agent over time, lights, the expert's log and route."""

    token: str
    scenario: str  # scenario kind name
    seed: int
    map: MapRecord
    agent_ids: np.ndarray  # [A] int64, stable across the tokens of one episode
    agent_types: np.ndarray  # [A] int64 (AgentType)
    agent_boxes: np.ndarray  # [A, NUM_STEPS, 5] float64 (x, y, heading, length, width) box centre; NaN when absent
    agent_velocity: np.ndarray  # [A, NUM_STEPS, 2] float64 world-frame velocity; NaN when absent
    light_states: np.ndarray  # [L, NUM_STEPS] int8 (LightState), rows in map.lights order
    ego_log: np.ndarray  # [NUM_STEPS, EGO_STATE_DIM] float64: the expert's states (Ego columns)
    route: tuple[int, ...]  # lane ids the expert follows, in order
    command: int  # driving command index (contract.COMMANDS)
    prev_token: str | None = None  # token of the same episode 0.5 s earlier (two-frame EC)
    meta: dict = field(default_factory=dict)  # scenario-specific facts (e.g. {"emergency": True})

    @property
    def ego_pose(self) -> np.ndarray:
        """Current (t = 0) ego rear-axle pose (x, y, heading) in the world frame."""
        return self.ego_log[CURRENT_INDEX, :3].copy()

    # ---- disk round trip ---------------------------------------------------------------------

    def save(self, path: str | Path) -> None:
        """Write the record to `path` (an .npz file), atomically."""
        arrays, header = _to_arrays(self)
        header_bytes = np.frombuffer(json.dumps(header, sort_keys=True).encode(), np.uint8)
        write_npz(path, {"__header__": header_bytes, **arrays})

    @classmethod
    def load(cls, path: str | Path) -> "SceneRecord":
        with np.load(path, allow_pickle=False) as z:
            header = json.loads(z["__header__"].tobytes().decode())
            arrays = {k: z[k] for k in z.files if k != "__header__"}
        return _from_arrays(arrays, header)


_ARRAY_FIELDS = ("agent_ids", "agent_types", "agent_boxes", "agent_velocity", "light_states", "ego_log")
_GEOM_LISTS = ("walkways", "crosswalks", "intersections")


def _wkb(geoms: list[BaseGeometry]) -> tuple[np.ndarray, np.ndarray]:
    """Pack geometries as one uint8 blob with int64 offsets (no pickles on disk)."""
    blobs = [shapely.to_wkb(g) for g in geoms]
    return np.frombuffer(b"".join(blobs), np.uint8), np.cumsum([0] + [len(b) for b in blobs])


def _unwkb(blob: np.ndarray, offsets: np.ndarray) -> list[BaseGeometry]:
    raw = blob.tobytes()
    return [shapely.from_wkb(raw[a:b]) for a, b in zip(offsets[:-1], offsets[1:])]


def _to_arrays(rec: SceneRecord) -> tuple[dict[str, np.ndarray], dict]:
    arrays = {name: getattr(rec, name) for name in _ARRAY_FIELDS}
    m = rec.map
    lanes = []
    for lane in m.lanes.values():
        d = asdict(lane)
        arrays[f"lane_{lane.id}"] = d.pop("centerline")
        lanes.append(d)
    geoms = [m.drivable]
    counts = {}
    for name in _GEOM_LISTS:
        counts[name] = len(getattr(m, name))
        geoms += getattr(m, name)
    arrays["geom_blob"], arrays["geom_offsets"] = _wkb(geoms)
    lights = []
    for light in m.lights:
        arrays[f"stop_line_{light.id}"] = light.stop_line
        lights.append({"id": light.id, "lane_ids": list(light.lane_ids)})
    header = {
        "token": rec.token, "scenario": rec.scenario, "seed": rec.seed, "route": list(rec.route),
        "command": rec.command, "prev_token": rec.prev_token, "meta": rec.meta,
        "lanes": lanes, "lights": lights, "geom_counts": counts,
    }
    return arrays, header


def _from_arrays(arrays: dict[str, np.ndarray], h: dict) -> SceneRecord:
    lanes = {}
    for d in h["lanes"]:
        d = dict(d, successors=tuple(d["successors"]), predecessors=tuple(d["predecessors"]))
        lanes[d["id"]] = Lane(centerline=arrays[f"lane_{d['id']}"], **d)
    geoms = _unwkb(arrays["geom_blob"], arrays["geom_offsets"])
    lists, i = {}, 1
    for name in _GEOM_LISTS:
        n = h["geom_counts"][name]
        lists[name] = geoms[i: i + n]
        i += n
    lights = [TrafficLight(id=d["id"], stop_line=arrays[f"stop_line_{d['id']}"], lane_ids=tuple(d["lane_ids"]))
              for d in h["lights"]]
    m = MapRecord(lanes=lanes, drivable=geoms[0], lights=lights, **lists)
    return SceneRecord(
        token=h["token"], scenario=h["scenario"], seed=h["seed"], map=m,
        route=tuple(h["route"]), command=h["command"], prev_token=h["prev_token"], meta=h["meta"],
        **{name: arrays[name] for name in _ARRAY_FIELDS},
    )


# ---- frames ----------------------------------------------------------------------------------


def world_to_ego(xy: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Move points [..., 2] from the world frame into the frame of `pose` (x, y, heading)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = np.asarray(xy, dtype=np.float64) - pose[:2]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def ego_to_world(xy: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Inverse of `world_to_ego`."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    p = np.asarray(xy, dtype=np.float64)
    return np.stack([c * p[..., 0] - s * p[..., 1] + pose[0], s * p[..., 0] + c * p[..., 1] + pose[1]], axis=-1)


def wrap_angle(a):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def poses_world_to_ego(poses: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Poses [..., 3] (x, y, heading) from the world frame into the frame of `pose`."""
    out = np.empty_like(np.asarray(poses, dtype=np.float64))
    out[..., :2] = world_to_ego(poses[..., :2], pose)
    out[..., 2] = wrap_angle(poses[..., 2] - pose[2])
    return out


def poses_ego_to_world(poses: np.ndarray, pose: np.ndarray) -> np.ndarray:
    out = np.empty_like(np.asarray(poses, dtype=np.float64))
    out[..., :2] = ego_to_world(poses[..., :2], pose)
    out[..., 2] = wrap_angle(poses[..., 2] + pose[2])
    return out


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """Corners [..., 4, 2] (front-left, front-right, rear-right, rear-left) of boxes [..., 5]."""
    x, y, h, l, w = (boxes[..., i] for i in range(5))
    c, s = np.cos(h), np.sin(h)
    dl = np.array([0.5, 0.5, -0.5, -0.5])
    dw = np.array([0.5, -0.5, -0.5, 0.5])
    cx = x[..., None] + c[..., None] * dl * l[..., None] - s[..., None] * dw * w[..., None]
    cy = y[..., None] + s[..., None] * dl * l[..., None] + c[..., None] * dw * w[..., None]
    return np.stack([cx, cy], axis=-1)


def ego_box(states: np.ndarray, vehicle: VehicleParams = PACIFICA) -> np.ndarray:
    """Boxes [..., 5] of the ego for rear-axle states [..., >=3]."""
    h = states[..., 2]
    cx = states[..., 0] + vehicle.rear_axle_to_center * np.cos(h)
    cy = states[..., 1] + vehicle.rear_axle_to_center * np.sin(h)
    return np.stack([cx, cy, h, np.full_like(h, vehicle.length), np.full_like(h, vehicle.width)], axis=-1)
