"""NAVSIM scenes as gfexp `SceneRecord`s: the ego, agents, lights and route of one window of
2 Hz log frames, interpolated to gfexp's 10 Hz axis.

A scene is `num_history_frames` + `num_future_frames` frames (navsim `filter_scenes`); its token is
that of frame `num_history_frames - 1` (the current frame, t = 0). gfexp's axis holds 4 history
frames (steps 0, 5, 10, 15) and 8 future frames (steps 20 .. 55), so a scene with more frames
keeps the 4 s the contract scores (NAVSIM's own PDM score also simulates 4 s: its
`TrajectorySampling(time_horizon=4, interval_length=0.1)`).

Frames (navsim `Scene._build_ego_status`, OpenScene create_openscene_metadata.py):
- ego pose (x, y, yaw) = ego2global_translation[:2], yaw of ego2global_rotation (w, x, y, z);
  the world frame is the map's UTM frame less a per-scene `origin` (whole kilometres), recorded in
  `meta["origin"]`, so coordinates stay small for float32 code;
- ego_dynamic_state = [vx, vy, ax, ay] in the ego frame; the yaw rate is can_bus[15];
  the steering angle is not logged and is taken from the yaw rate (kinematic bicycle);
- anns.gt_boxes [N, 7] = box centre (x, y, z) in the ego frame, (l, w, h), yaw relative to the ego
  yaw; gt_velocity_3d [N, 3] in the LiDAR frame; matched over frames by `track_tokens`;
- traffic_lights = [(lane_connector_id, is_red)];
- roadblock_ids = the route's lane-group / lane-group-connector fids, in order;
- driving_command = one-hot (left, forward, right, unknown), gfexp's COMMANDS order.

Interpolation to 10 Hz is linear between consecutive frames (heading unwrapped); an agent is
present at a step only when it is present in both frames around it (or at the frame itself).
Light states hold from one frame to the next (a light switching between two frames switches at
the later frame).
"""

from __future__ import annotations

import numpy as np
import shapely

from gfexp.data.contract import COMMANDS, NUM_HISTORY_FRAMES
from gfexp.data.records import (
    CURRENT_INDEX, EGO_STATE_DIM, NUM_STEPS, PACIFICA, STEPS_PER_POSE, AgentType, Ego, LightState,
    SceneRecord, wrap_angle,
)
from gfexp.data.sources.navsim.formats import CAN_BUS_YAW_RATE, quaternion_matrix, quaternion_yaw
from gfexp.errors import UserError

# anns.gt_names (nuPlan categories) -> gfexp agent type. Bicycles are vulnerable road users: they
# count as pedestrians (NC 0 when hit; NAVSIM's TransFuser draws no bicycle in its BEV).
AGENT_TYPE = {"vehicle": AgentType.VEHICLE, "pedestrian": AgentType.PEDESTRIAN, "bicycle": AgentType.PEDESTRIAN,
              "traffic_cone": AgentType.STATIC, "barrier": AgentType.STATIC, "czone_sign": AgentType.STATIC,
              "generic_object": AgentType.STATIC}
FRAMES_USED = NUM_STEPS // STEPS_PER_POSE + 1  # 12: 4 history + 8 future


def frame_pose(frame: dict) -> np.ndarray:
    """Global rear-axle pose (x, y, yaw) of a frame."""
    t = np.asarray(frame["ego2global_translation"], dtype=np.float64)
    return np.array([t[0], t[1], quaternion_yaw(frame["ego2global_rotation"])])


def scene_origin(frame: dict) -> tuple[float, float]:
    x, y = np.asarray(frame["ego2global_translation"], dtype=np.float64)[:2]
    return float(np.floor(x / 1000.0) * 1000.0), float(np.floor(y / 1000.0) * 1000.0)


def _lerp_steps(values: np.ndarray, angle_cols=()) -> np.ndarray:
    """[F, D] values at 2 Hz frames -> [NUM_STEPS, D] at 10 Hz; NaN propagates."""
    v = np.array(values, dtype=np.float64)
    for c in angle_cols:
        ok = ~np.isnan(v[:, c])
        v[ok, c] = np.unwrap(v[ok, c])
    out = np.full((NUM_STEPS, v.shape[1]), np.nan)
    for s in range(NUM_STEPS):
        f, r = divmod(s, STEPS_PER_POSE)
        if r == 0:
            out[s] = v[f]
        else:
            w = r / STEPS_PER_POSE
            out[s] = (1 - w) * v[f] + w * v[f + 1]
    for c in angle_cols:
        out[:, c] = wrap_angle(out[:, c])
    return out


def ego_log(frames: list[dict], origin) -> np.ndarray:
    rows = np.zeros((len(frames), EGO_STATE_DIM))
    for k, fr in enumerate(frames):
        pose = frame_pose(fr)
        dyn = np.asarray(fr["ego_dynamic_state"], dtype=np.float64)
        can = np.asarray(fr.get("can_bus", np.zeros(18)), dtype=np.float64)
        rows[k, [Ego.X, Ego.Y, Ego.HEADING]] = pose[0] - origin[0], pose[1] - origin[1], pose[2]
        rows[k, [Ego.VX, Ego.VY, Ego.AX, Ego.AY]] = dyn[:4]
        rows[k, Ego.YAW_RATE] = can[CAN_BUS_YAW_RATE] if len(can) > CAN_BUS_YAW_RATE else 0.0
        v = dyn[0]
        rows[k, Ego.STEER] = np.arctan(PACIFICA.wheel_base * rows[k, Ego.YAW_RATE] / v) if abs(v) > 0.5 else 0.0
    return _lerp_steps(rows, angle_cols=(Ego.HEADING,))


def agents(frames: list[dict], origin):
    """(ids, types, boxes [A, 56, 5], velocity [A, 56, 2]) from the frames' anns."""
    tracks: dict[str, int] = {}
    names: list[str] = []
    for fr in frames:
        anns = fr.get("anns") or {}
        for tok, name in zip(anns.get("track_tokens", ()), anns.get("gt_names", ())):
            if str(tok) not in tracks and str(name) in AGENT_TYPE:
                tracks[str(tok)] = len(tracks)
                names.append(str(name))
    n = len(tracks)
    boxes2 = np.full((n, len(frames), 5), np.nan)
    vel2 = np.full((n, len(frames), 2), np.nan)
    for k, fr in enumerate(frames):
        anns = fr.get("anns") or {}
        if not len(anns.get("track_tokens", ())):
            continue
        pose = frame_pose(fr)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        gt = np.asarray(anns["gt_boxes"], dtype=np.float64).reshape(-1, 7)
        v3 = np.asarray(anns["gt_velocity_3d"], dtype=np.float64).reshape(-1, 3)
        l2e = quaternion_matrix(fr.get("lidar2ego_rotation", (1.0, 0.0, 0.0, 0.0)))
        for row, tok in enumerate(anns["track_tokens"]):
            a = tracks.get(str(tok))
            if a is None:
                continue
            x, y = gt[row, 0], gt[row, 1]
            boxes2[a, k] = (pose[0] + c * x - s * y - origin[0], pose[1] + s * x + c * y - origin[1],
                            wrap_angle(pose[2] + gt[row, 6]), gt[row, 3], gt[row, 4])
            ve = l2e @ v3[row]  # LiDAR frame -> ego frame (OpenScene rotated it into the LiDAR frame)
            vel2[a, k] = (c * ve[0] - s * ve[1], s * ve[0] + c * ve[1])
    boxes = np.stack([_lerp_steps(b, angle_cols=(2,)) for b in boxes2]) if n else np.zeros((0, NUM_STEPS, 5))
    vel = np.stack([_lerp_steps(v) for v in vel2]) if n else np.zeros((0, NUM_STEPS, 2))
    ids = np.array([_track_id(t, i) for t, i in tracks.items()], dtype=np.int64)
    types = np.array([AGENT_TYPE[nm] for nm in names], dtype=np.int64)
    return ids, types, boxes, vel


def _track_id(token: str, index: int) -> int:
    try:
        return int(token[-15:], 16)  # nuPlan track tokens are hex; 60 bits fit an int64
    except ValueError:
        return index


def light_states(frames: list[dict], nmap) -> np.ndarray:
    """[L, 56] int8 in map.lights order: RED while any connector the light governs is red."""
    lights = nmap.record.lights
    out = np.full((len(lights), NUM_STEPS), LightState.GREEN, dtype=np.int8)
    for k, fr in enumerate(frames):
        red = {int(c) for c, is_red in fr["traffic_lights"] if bool(is_red)}
        lo, hi = k * STEPS_PER_POSE, min((k + 1) * STEPS_PER_POSE, NUM_STEPS)
        for row, light in enumerate(lights):
            if red & set(light.lane_ids):
                out[row, lo:hi] = LightState.RED
    return out


def route(current: dict, nmap, log: np.ndarray, *, max_lanes: int = 40) -> tuple[int, ...]:
    """The lanes the route follows from the lane under the ego: lanes of the route's roadblocks
    (`roadblock_ids`), from the one containing the ego (heading within 90 degrees; else the
    nearest), each step the successor inside the roadblocks nearest the logged future path."""
    blocks = {int(b) for b in current["roadblock_ids"] if str(b).strip().lstrip("-").isdigit()}
    lanes = nmap.record.lanes
    cand = [lid for lid, rb in nmap.roadblock.items() if rb in blocks]
    if not cand:
        return ()
    ego = log[CURRENT_INDEX]
    point = shapely.Point(ego[Ego.X], ego[Ego.Y])
    future = log[CURRENT_INDEX:, [Ego.X, Ego.Y]]
    future = future[~np.isnan(future).any(1)]

    def heading_ok(lid):
        cl = lanes[lid].centerline
        i = int(np.argmin(np.linalg.norm(cl - ego[[Ego.X, Ego.Y]], axis=1)))
        j = min(i + 1, len(cl) - 1)
        i = j - 1 if j > 0 else 0
        d = cl[j] - cl[i]
        return abs(wrap_angle(np.arctan2(d[1], d[0]) - ego[Ego.HEADING])) < np.pi / 2

    def dist(lid):
        return shapely.distance(shapely.LineString(lanes[lid].centerline), point)

    aligned = [lid for lid in cand if heading_ok(lid)] or cand
    start = min(aligned, key=lambda lid: (not lanes[lid].polygon().contains(point), dist(lid)))
    chain = [start]
    while len(chain) < max_lanes:
        nxt = [s for s in lanes[chain[-1]].successors if s in blocks_lanes(nmap, blocks) and s not in chain]
        if not nxt:
            break
        chain.append(min(nxt, key=lambda s: _path_distance(lanes[s].centerline, future)))
    return tuple(chain)


def blocks_lanes(nmap, blocks: set[int]) -> set[int]:
    return {lid for lid, rb in nmap.roadblock.items() if rb in blocks}


def _path_distance(line: np.ndarray, path: np.ndarray) -> float:
    if len(path) == 0:
        return 0.0
    d = np.linalg.norm(line[:, None, :] - path[None, :, :], axis=-1)
    return float(d.min(axis=0).mean())


def command_index(frame: dict) -> int:
    cmd = np.asarray(frame["driving_command"]).reshape(-1)
    if cmd.shape != (len(COMMANDS),):
        raise UserError("driving_command must be a 4-way one-hot (left, forward, right, unknown)",
                        key="driving_command", value=cmd.tolist())
    return int(np.argmax(cmd)) if cmd.any() else COMMANDS.index("unknown")


def build_record(frames: list[dict], nmap, *, num_history: int, prev_token: str | None = None) -> SceneRecord:
    """The SceneRecord of a scene window (frames[num_history - 1] is the current frame)."""
    first = num_history - NUM_HISTORY_FRAMES
    if first < 0:
        raise UserError("a scene needs at least 4 history frames", key="num_history_frames", value=num_history)
    used = frames[first:first + FRAMES_USED]
    if len(used) < FRAMES_USED:
        raise UserError("a scene needs at least 8 future frames (4 s)", key="num_future_frames",
                        value=len(frames) - num_history)
    current = used[NUM_HISTORY_FRAMES - 1]
    origin = nmap.origin
    log = ego_log(used, origin)
    ids, types, boxes, vel = agents(used, origin)
    return SceneRecord(
        token=str(current["token"]), scenario="navsim", seed=0, map=nmap.record,
        agent_ids=ids, agent_types=types, agent_boxes=boxes, agent_velocity=vel,
        light_states=light_states(used, nmap), ego_log=log, route=route(current, nmap, log),
        command=command_index(current), prev_token=prev_token,
        meta={"log_name": str(current["log_name"]), "map_location": str(current["map_location"]),
              "origin": list(origin), "frame_tokens": [str(f["token"]) for f in used]},
    )
