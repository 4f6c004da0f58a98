"""A seeded writer of NAVSIM-format fixtures from gfexp's own world: log pickles, JPEGs, PCDs, a
nuPlan gpkg map per log, a scene filter and TransFuser cache files, laid out as NAVSIM expects
(`docs/navsim.md`). Real data cannot ship with gfexp; these files let the `navsim` source be tested
end to end: world -> NAVSIM files -> `navsim` source gives back the world's features and scores.

One episode is one log of 15 frames at 2 Hz (`generate_episode(kind, seed, samples=4)`: four
records 0.5 s apart cover 1.5 s of history and 5.5 s of future around the first); its frames 3
and 4 are the current frames of two navtest scenes (4 history + 10 future frames, frame_interval
1) whose tokens are the first two records' tokens. Sensors are written for those two frames only
(what TransFuser and gfexp load: the current frame). The LiDAR sits at the rear axle
(lidar2ego = identity), so the LiDAR and ego frames coincide and the round trip is exact.

Camera JPEGs are 1920 x 1080: the world's preset-sized render, resized to 1890 x 1080 (aspect 1.75,
the presets') and padded with 15 edge columns each side; the intrinsics are the rig's scaled the
same way, so the `navsim` source's crop and resize give back the render (within JPEG and
resampling error).

Maps follow nuPlan's layers (`maps.py`), stored in EPSG:4326 with a UTM `projectedCoordSystem`,
so reading them exercises the reprojection. nuPlan joins lanes only through lane connectors, so a
world whose lanes join directly (the `merge` kind) is refused.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely

from gfexp.data.contract import COMMANDS, VIEWS, Preset
from gfexp.data.records import CURRENT_INDEX, AgentType, Ego, LightState, MapRecord, SceneRecord, world_to_ego
from gfexp.data.sources.navsim import formats
from gfexp.data.sources.navsim.maps import MAPS_VERSION, TRAFFIC_LIGHT_STOP, write_gpkg
from gfexp.errors import UserError

UTM_ORIGIN = (587000.0, 4140000.0)  # world (0, 0) in UTM zone 11N
PROJECTED_CRS = "EPSG:32611"
STORED_CRS = "EPSG:4326"
IMAGE_HW = (1080, 1920)
PAD_COLS = 15  # (1920 - 1890) / 2
SAMPLES = 4  # records per episode
FRAMES = 15  # 2 Hz frames per log
SCENE_FRAMES = (3, 4)  # current frames of the two scenes
TYPE_NAME = {AgentType.VEHICLE: "vehicle", AgentType.PEDESTRIAN: "pedestrian", AgentType.STATIC: "generic_object"}
MAP_VERSION = "gfexp-1"
DEFAULT_KINDS = ("traffic_light", "emergency_pedestrian", "turn_unprotected", "free_driving")


@dataclass
class Fixture:
    root: Path
    logs: Path  # navsim_logs (holds <split>/<log>.pkl)
    sensor_blobs: Path
    maps: Path
    scene_filter: Path
    cache: Path
    split: str
    records: dict  # token -> the world's SceneRecord
    samples: dict  # token -> the world's (Features, Targets) at the preset
    seeds: dict  # token -> episode seed


def _token(*parts) -> str:
    return hashlib.sha256("/".join(map(str, parts)).encode()).hexdigest()[:16]


def write_fixture(root: str | Path, *, scenes: int = 2, seed: int = 0, preset: str = "tiny", split: str = "test",
                  kinds=DEFAULT_KINDS, cache: bool = True) -> Fixture:
    """Write `scenes` episodes (2 tokens each) of the world under `root`; returns what was written
    and the world's own records and samples, to compare against."""
    from gfexp.data.sources.synthetic import scene_seed
    from gfexp.world.sample import build_sample
    from gfexp.world.scenarios import generate_episode

    root = Path(root)
    p = Preset.get(preset)
    fx = Fixture(root, root / "navsim_logs", root / "sensor_blobs", root / "maps",
                 root / "scene_filter" / "gfexp_fixture.yaml", root / "cache", split, {}, {}, {})
    versions, log_names, tokens = {}, [], []
    for i in range(scenes):
        kind = kinds[i % len(kinds)]
        ep_seed = scene_seed(seed, "navsim-fixture", i)
        records = generate_episode(kind, ep_seed, samples=SAMPLES)
        log = f"2021.01.01.00.00.00_gfexp-{seed:02d}_{i:05d}_{kind}"
        location = f"gfexp-fixture-{seed}-{i}"
        ids = _write_map(fx.maps / location / MAP_VERSION / "map.gpkg", records[0].map)
        versions[location] = {"version": MAP_VERSION}
        frames = _frames(records, log, location, ids, tuple(p.camera_hw))
        for f in SCENE_FRAMES:
            rec = records[f - SCENE_FRAMES[0]]
            feats, targs = build_sample(rec, p, seed=ep_seed)
            _write_sensors(fx, frames[f], rec, feats, p, ep_seed)
            fx.records[rec.token], fx.samples[rec.token], fx.seeds[rec.token] = rec, (feats, targs), ep_seed
            if cache:
                _write_cache(fx, frames[f], rec)
            tokens.append(rec.token)
        formats.dump_log(frames, _mkdir(fx.logs / split) / f"{log}.pkl")
        log_names.append(log)
    (_mkdir(fx.maps) / f"{MAPS_VERSION}.json").write_text(json.dumps(versions, indent=1))
    _mkdir(fx.scene_filter.parent)
    formats.dump_scene_filter({"num_history_frames": 4, "num_future_frames": 10, "frame_interval": 1,
                               "has_route": True, "max_scenes": None, "log_names": log_names,
                               "tokens": tokens}, fx.scene_filter)
    return fx


def _mkdir(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    return path


# ---- frames ------------------------------------------------------------------------------------


def _frames(records: list[SceneRecord], log: str, location: str, ids: dict, hw) -> list[dict]:
    out = []
    for f in range(FRAMES):
        k = int(np.clip(f - SCENE_FRAMES[0], 0, SAMPLES - 1))
        idx = CURRENT_INDEX + 5 * (f - SCENE_FRAMES[0] - k)
        rec = records[k]
        token = rec.token if (f in SCENE_FRAMES and f - SCENE_FRAMES[0] == k) else _token(log, f)
        out.append(_frame(rec, idx, f, token, log, location, ids, hw))
    for f, fr in enumerate(out):
        fr["sample_prev"] = out[f - 1]["token"] if f else None
        fr["sample_next"] = out[f + 1]["token"] if f + 1 < len(out) else None
    return out


def _frame(rec: SceneRecord, idx: int, f: int, token: str, log: str, location: str, ids: dict, hw) -> dict:
    from gfexp.data.targets import BOX_HEIGHT_M

    s = rec.ego_log[idx]
    x, y, yaw = s[Ego.X] + UTM_ORIGIN[0], s[Ego.Y] + UTM_ORIGIN[1], s[Ego.HEADING]
    q = formats.yaw_quaternion(yaw)
    can = np.zeros(18)
    can[:3], can[3:7] = (x, y, 0.0), q
    can[7:9], can[10:12], can[formats.CAN_BUS_YAW_RATE] = s[[Ego.AX, Ego.AY]], s[[Ego.VX, Ego.VY]], s[Ego.YAW_RATE]
    e2g = np.eye(4)
    e2g[:3, :3], e2g[:3, 3] = formats.quaternion_matrix(q), can[:3]
    pose = s[[Ego.X, Ego.Y, Ego.HEADING]]
    boxes = rec.agent_boxes[:, idx]
    ok = ~np.isnan(boxes).any(1)
    b, types, aid, v = boxes[ok], rec.agent_types[ok], rec.agent_ids[ok], rec.agent_velocity[ok, idx]
    xy = world_to_ego(b[:, :2], pose)
    h = np.array([BOX_HEIGHT_M[AgentType(int(t))] for t in types])
    gt = np.c_[xy, h / 2, b[:, 3], b[:, 4], h, np.arctan2(np.sin(b[:, 2] - yaw), np.cos(b[:, 2] - yaw))]
    c, sn = np.cos(yaw), np.sin(yaw)
    vel = np.c_[c * v[:, 0] + sn * v[:, 1], -sn * v[:, 0] + c * v[:, 1], np.zeros(len(v))]
    lights = []
    for row, light in enumerate(rec.map.lights):
        red = bool(rec.light_states[row, idx] == LightState.RED)
        lights += [(ids["lane"][lid], red) for lid in light.lane_ids]
    blocks = []
    for lid in rec.route:
        g = ids["block"].get(lid)
        if g is not None and (not blocks or blocks[-1] != str(g)):
            blocks.append(str(g))
    cmd = np.zeros(len(COMMANDS), dtype=np.int64)
    cmd[rec.command] = 1
    cams = {}
    for ch in formats.CAM_CHANNELS:
        cams[ch] = {"data_path": f"{log}/{ch}/{token}.jpg", **_calibration(ch, hw)}
    return {
        "token": token, "frame_idx": f, "timestamp": 1_609_459_200_000_000 + f * 500_000, "log_name": log,
        "log_token": _token(log), "scene_name": f"{log}-scene", "scene_token": _token(log, "scene"),
        "map_location": location, "roadblock_ids": blocks, "vehicle_name": "gfexp", "can_bus": can,
        "lidar_path": f"{log}/MergedPointCloud/{token}.pcd",
        "lidar2ego_translation": np.zeros(3), "lidar2ego_rotation": [1.0, 0.0, 0.0, 0.0],
        "ego2global_translation": can[:3], "ego2global_rotation": can[3:7],
        "ego_dynamic_state": [float(s[Ego.VX]), float(s[Ego.VY]), float(s[Ego.AX]), float(s[Ego.AY])],
        "traffic_lights": lights, "driving_command": cmd, "cams": cams,
        "ego2global": e2g, "lidar2ego": np.eye(4), "lidar2global": e2g.copy(),
        "anns": {"gt_boxes": gt.reshape(-1, 7), "gt_names": np.array([TYPE_NAME[AgentType(int(t))] for t in types]),
                 "gt_velocity_3d": vel.reshape(-1, 3),
                 "instance_tokens": [_token(token, int(a)) for a in aid],
                 "track_tokens": [f"{int(a):016x}" for a in aid]},
    }


def _calibration(channel: str, hw: tuple[int, int]) -> dict:
    """The world rig's view as OpenScene calibration at 1920 x 1080 (other channels: f0's)."""
    from gfexp.world.camera import CameraRig, cam_to_ego_rotation, intrinsics

    views = {v.name: v for v in CameraRig().views}
    view = views.get(channel[-2:].lower(), views["f0"])
    k = intrinsics(view, hw)
    s = (IMAGE_HW[1] - 2 * PAD_COLS) / hw[1]
    k_full = np.diag([s, IMAGE_HW[0] / hw[0], 1.0]) @ k
    k_full[0, 2] += PAD_COLS
    return {"sensor2lidar_rotation": cam_to_ego_rotation(view), "sensor2lidar_translation":
            np.array([view.x_m, view.y_m, view.z_m]), "cam_intrinsic": k_full, "distortion": np.zeros(5)}


# ---- sensors and cache ---------------------------------------------------------------------------


def _full_image(view: np.ndarray) -> np.ndarray:
    """float [3, H, W] -> uint8 [1080, 1920, 3]: resized to 1890 x 1080, edge-padded to 1920."""
    from PIL import Image

    img = Image.fromarray(np.round(view.transpose(1, 2, 0) * 255).astype(np.uint8))
    big = np.asarray(img.resize((IMAGE_HW[1] - 2 * PAD_COLS, IMAGE_HW[0]), Image.BILINEAR))
    return np.pad(big, ((0, 0), (PAD_COLS, PAD_COLS), (0, 0)), mode="edge")


def _write_sensors(fx: Fixture, frame: dict, rec: SceneRecord, feats, p: Preset, seed: int) -> None:
    from gfexp.world.sample import lidar_points

    base = fx.sensor_blobs / fx.split
    for k, v in enumerate(VIEWS):
        path = base / frame["cams"][formats.VIEW_CHANNEL[v]]["data_path"]
        _mkdir(path.parent)
        formats.write_jpeg(path, _full_image(feats.camera[k].numpy()))
    pts = lidar_points(rec, p, seed=seed)
    path = base / frame["lidar_path"]
    _mkdir(path.parent)
    formats.write_pcd(path, np.c_[pts, np.zeros((len(pts), 3))])


def _write_cache(fx: Fixture, frame: dict, rec: SceneRecord) -> None:
    """TransFuser's feature and target files for the frame, as navsim's caching writes them."""
    import torch

    from gfexp.data.sources.navsim.features import lidar_histogram, targets, transfuser_camera

    paper = Preset.get("paper")
    base = fx.sensor_blobs / fx.split
    imgs = {v: formats.read_jpeg(base / frame["cams"][formats.VIEW_CHANNEL[v]]["data_path"]) for v in VIEWS}
    pts = formats.read_pcd((base / frame["lidar_path"]).read_bytes())
    dyn = np.asarray(frame["ego_dynamic_state"], dtype=np.float32)
    status = np.r_[np.asarray(frame["driving_command"], dtype=np.float32), dyn]
    t = targets(rec, paper)
    formats.dump_cache_file(formats.cache_path(fx.cache, frame["log_name"], frame["token"], formats.FEATURE_BUILDER), {
        "camera_feature": torch.from_numpy(transfuser_camera(imgs["l0"], imgs["f0"], imgs["r0"])),
        "lidar_feature": torch.from_numpy(lidar_histogram(pts, paper.lidar_grid)),
        "status_feature": torch.from_numpy(status)})
    formats.dump_cache_file(formats.cache_path(fx.cache, frame["log_name"], frame["token"], formats.TARGET_BUILDER), {
        "trajectory": t.trajectory.double(), "agent_states": t.agents, "agent_labels": t.agents_mask,
        "bev_semantic_map": t.bev_semantic.float()})


# ---- maps --------------------------------------------------------------------------------------


def _write_map(path: Path, m: MapRecord) -> dict:
    """Write `m` in nuPlan's layers; returns {"lane": gfexp lane id -> fid, "block": lane id ->
    roadblock fid}. Lane fids are the gfexp ids + 1 (fid 0 is avoided), lane groups 100001 + k,
    lane group connectors 200001 + k, stop polygons 300001 + light id."""
    lanes = m.lanes
    fid = {lid: lid + 1 for lid in lanes}
    for lane in lanes.values():
        if not lane.in_intersection and any(not lanes[s].in_intersection for s in lane.successors if s in lanes):
            raise UserError("nuPlan maps join lanes only through lane connectors; this world joins two lanes "
                            "directly (e.g. the merge kind)", key="kinds")
    roads = [lid for lid, ln in lanes.items() if not ln.in_intersection]
    conns = [lid for lid, ln in lanes.items() if ln.in_intersection]
    group, index = {}, {}
    for lid in roads:
        if lid in group:
            continue
        left = lid
        while lanes[left].left is not None and lanes[left].left in lanes and lanes[left].left not in group:
            left = lanes[left].left
            if left == lid:
                break
        g, k, cur = 100001 + len({*group.values()}), 0, left
        while cur is not None and cur in lanes and cur not in group:
            group[cur], index[cur] = g, k
            k, cur = k + 1, lanes[cur].right
    block = {lid: group[lid] for lid in roads}
    block.update({lid: 200001 + k for k, lid in enumerate(conns)})
    stop_of = {}
    for light in m.lights:
        for lid in light.lane_ids:
            stop_of.setdefault(lid, []).append(300001 + light.id)
    layers = {}
    layers["lanes_polygons"] = {"geoms": [lanes[lid].polygon() for lid in roads], "fid": [fid[lid] for lid in roads],
                                "lane_fid": [fid[lid] for lid in roads], "lane_group_fid": [group[lid] for lid in roads],
                                "lane_index": [index[lid] for lid in roads],
                                "speed_limit_mps": [lanes[lid].speed_limit for lid in roads]}
    allids = roads + conns
    layers["baseline_paths"] = {
        "geoms": [shapely.LineString(lanes[lid].centerline) for lid in allids],
        "fid": [400001 + k for k in range(len(allids))],
        "lane_fid": [float(fid[lid]) if lid in group else np.nan for lid in allids],
        "lane_connector_fid": [np.nan if lid in group else float(fid[lid]) for lid in allids]}

    def one(ids_, lid, key):
        if len(ids_) != 1:
            raise UserError(f"a lane connector needs exactly one {key} lane", key=f"lanes.{lid}.{key}",
                            value=list(ids_))
        return fid[ids_[0]]

    if conns:
        layers["lane_connectors"] = {
            "geoms": [shapely.LineString(lanes[lid].centerline) for lid in conns], "fid": [fid[lid] for lid in conns],
            "exit_lane_fid": [one(lanes[lid].predecessors, lid, "predecessor") for lid in conns],
            "entry_lane_fid": [one(lanes[lid].successors, lid, "successor") for lid in conns],
            "speed_limit_mps": [lanes[lid].speed_limit for lid in conns],
            "lane_group_connector_fid": [block[lid] for lid in conns],
            "traffic_light_stop_line_fids": [",".join(map(str, stop_of.get(lid, []))) for lid in conns]}
        layers["gen_lane_connectors_scaled_width_polygons"] = {
            "geoms": [lanes[lid].polygon() for lid in conns], "fid": [500001 + k for k in range(len(conns))],
            "lane_connector_fid": [fid[lid] for lid in conns]}
        layers["lane_group_connectors"] = {"geoms": [lanes[lid].polygon() for lid in conns],
                                           "fid": [block[lid] for lid in conns]}
    else:
        layers["lane_connectors"] = {"geoms": [], "fid": np.zeros(0, np.int64)}
    gids = sorted(set(group.values()))
    layers["lane_groups_polygons"] = {
        "geoms": [shapely.union_all([lanes[lid].polygon() for lid in roads if group[lid] == g]) for g in gids],
        "fid": gids}
    for name, geoms in (("intersections", m.intersections), ("crosswalks", m.crosswalks), ("walkways", m.walkways)):
        if geoms:
            layers[name] = {"geoms": list(geoms), "fid": list(range(1, len(geoms) + 1))}
    covered = shapely.union_all([ln.polygon() for ln in lanes.values()] + list(m.intersections))
    rest = shapely.get_parts(shapely.difference(m.drivable, covered))
    rest = [g for g in rest if g.area > 1e-3]
    if rest:
        layers["carpark_areas"] = {"geoms": rest, "fid": list(range(1, len(rest) + 1))}
    if m.lights:
        layers["stop_polygons"] = {
            "geoms": [shapely.LineString(lt.stop_line).buffer(0.25, cap_style="flat") for lt in m.lights],
            "fid": [300001 + lt.id for lt in m.lights], "stop_polygon_type_fid": [TRAFFIC_LIGHT_STOP] * len(m.lights)}
    shifted = {}
    for name, spec in layers.items():
        geoms = shapely.transform(np.asarray(spec["geoms"], dtype=object), lambda xy: xy + np.asarray(UTM_ORIGIN))
        shifted[name] = {**spec, "geoms": list(geoms)}
    write_gpkg(path, shifted, crs=STORED_CRS, projected=PROJECTED_CRS)
    return {"lane": fid, "block": block}


# ---- synthetic scenes (navhard's second stage) ----------------------------------------------------


class _NuplanStandIn:
    """Pickled under a nuPlan class name, as the real scenes' extended_* fields are."""

    def __init__(self, value):
        self.value = value


def write_synthetic_scenes(fx: Fixture, folder: str | Path) -> dict[str, str]:
    """One synthetic scene per fixture scene, as navsim `Scene.save_to_disk` writes them, whose
    current frame is the original's (same sensors, relative to `fx.sensor_blobs / split`):
    returns {synthetic initial_token: original token}. Their `extended_*` fields hold an object of
    a nuPlan class name, which readers must not need."""
    import pickle
    import sys
    import types

    folder = _mkdir(Path(folder))
    out = {}
    name = "nuplan.common.maps.maps_datatypes"
    added = [p for p in ("nuplan", "nuplan.common", "nuplan.common.maps", name) if p not in sys.modules]
    for p in added:
        sys.modules[p] = types.ModuleType(p)
    _NuplanStandIn.__module__, _NuplanStandIn.__qualname__ = name, "TrafficLightStatuses"
    sys.modules[name].TrafficLightStatuses = _NuplanStandIn
    try:
        for log in sorted((fx.logs / fx.split).glob("*.pkl")):
            frames = formats.load_log(log)
            for cur in SCENE_FRAMES:
                window = frames[cur - 3:cur + 1]
                original = str(frames[cur]["token"])
                syn = _token(original, "synthetic")
                scene = {"scene_metadata": {"log_name": frames[cur]["log_name"], "scene_token": syn,
                                            "map_name": frames[cur]["map_location"], "initial_token": syn,
                                            "num_history_frames": 4, "num_future_frames": 0,
                                            "corresponding_original_scene": original},
                         "frames": [_synthetic_frame(f, i == len(window) - 1) for i, f in enumerate(window)],
                         "extended_traffic_light_data": [_NuplanStandIn(1)], "extended_detections_tracks": []}
                (folder / f"{syn}.pkl").write_bytes(pickle.dumps(scene, protocol=pickle.HIGHEST_PROTOCOL))
                out[syn] = original
    finally:
        for p in added:
            sys.modules.pop(p, None)
        _NuplanStandIn.__module__, _NuplanStandIn.__qualname__ = __name__, "_NuplanStandIn"
    return out


def _synthetic_frame(frame: dict, with_sensors: bool) -> dict:
    cams = {}
    for ch in formats.CAM_CHANNELS:
        c = frame["cams"][ch]
        cams[ch.lower()] = ({"data_path": Path(c["data_path"]), **{k: c[k] for k in formats.CAM_KEYS[1:]}}
                            if with_sensors and ch in formats.VIEW_CHANNEL.values() else {})
    dyn = np.asarray(frame["ego_dynamic_state"], dtype=np.float32)
    return {"token": frame["token"], "timestamp": frame["timestamp"], "roadblock_ids": frame["roadblock_ids"],
            "traffic_lights": frame["traffic_lights"],
            "annotations": {"boxes": frame["anns"]["gt_boxes"], "names": list(frame["anns"]["gt_names"]),
                            "velocity_3d": frame["anns"]["gt_velocity_3d"],
                            "instance_tokens": frame["anns"]["instance_tokens"],
                            "track_tokens": frame["anns"]["track_tokens"]},
            "ego_status": {"ego_pose": np.zeros(3), "ego_velocity": dyn[:2], "ego_acceleration": dyn[2:],
                           "driving_command": np.asarray(frame["driving_command"]), "in_global_frame": False},
            "lidar_path": Path(frame["lidar_path"]) if with_sensors else None, "camera_dict": cams}
