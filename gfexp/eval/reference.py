"""PDM-Closed style reference planner: 15 proposals that normalise EP (docs/reference.md §3.1).

Each proposal follows the route path shifted laterally by an offset in {-1, 0, +1} m, at a
speed given by IDM towards a target of {0.2 .. 1.0} x the lane's speed limit. The IDM leader at
each step is the nearest logged agent ahead whose box reaches into the proposal's corridor
(non-reactive: agents follow their log), or the stop line of a red light on the path. Proposals
are returned as 8 poses in the current ego frame, so they are simulated with the same LQR tracker
as the planner's output; the scorer picks the best-scoring one as the reference (what
PDM-Closed's own scoring does), and EP divides by the better of it and the planner.

Simplifications against NAVSIM's PDM-Closed: the path is the route's lane chain, not a
Dijkstra search over the map; IDM runs on the path's arc length with a semi-implicit Euler step;
the leader is found with a corridor test on projected boxes, not occupancy-map polygons.
"""

from __future__ import annotations

import numpy as np
from gfexp.eval.config import ReferenceConfig
from gfexp.eval.geometry import Polyline, SceneGeometry
from gfexp.data.records import (CURRENT_INDEX, PACIFICA, STEPS_PER_POSE, Ego, LightState,
                                 poses_world_to_ego, wrap_angle)


class PathFrame:
    """Poses, projections and speed limits along the route path (a geometry.Polyline)."""

    def __init__(self, path: Polyline, speed: np.ndarray):
        self.path, self.speed = path, speed

    def pose(self, s: np.ndarray, offset: np.ndarray) -> np.ndarray:
        """Poses [..., 3] at arc length s [...] shifted left by `offset` [...] m (extrapolated past the end)."""
        p = self.path
        i = np.clip(np.searchsorted(p.s, s, side="right") - 1, 0, len(p.seg_len) - 1)
        t = p.tangent[i]
        base = p.xy[i] + (s - p.s[i])[..., None] * t
        normal = np.stack([-t[..., 1], t[..., 0]], -1)
        return np.concatenate([base + offset[..., None] * normal, np.arctan2(t[..., 1], t[..., 0])[..., None]], -1)

    def project(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc length, signed lateral offset (left +) and path heading of points [..., 2]."""
        shape = np.shape(xy)[:-1]
        s, lat, _ = self.path.project(xy)
        return s.reshape(shape), lat.reshape(shape), self.path.heading_at(s).reshape(shape)

    def desired_speed(self, cfg: ReferenceConfig) -> np.ndarray:
        """[K] speed at each path vertex: the speed limit, capped by the curvature ahead.

        The cap sqrt(a_lat / |kappa|) takes the tightest curvature within `curve_lookahead_m`
        (curvature smoothed over `curve_smoothing_m`, so lane-change joins do not read as kinks).
        """
        key = (id(self.path), id(self.speed), cfg.curve_lat_accel, cfg.curve_smoothing_m,
               cfg.curve_lookahead_m, cfg.fallback_speed)
        hit = _SPEED_CACHE.get(key)
        if hit is not None and hit[0] is self.path and hit[1] is self.speed:
            return hit[2]
        out = self._desired_speed(cfg)
        out.setflags(write=False)
        if len(_SPEED_CACHE) >= _SPEED_CACHE_SIZE:
            _SPEED_CACHE.pop(next(iter(_SPEED_CACHE)))
        _SPEED_CACHE[key] = (self.path, self.speed, out)
        return out

    def _desired_speed(self, cfg: ReferenceConfig) -> np.ndarray:
        p = self.path
        limit = np.where(np.isfinite(self.speed) & (self.speed > 0), self.speed, cfg.fallback_speed)
        if cfg.curve_lat_accel is None or len(p.seg_len) < 2:
            return limit
        h = np.unwrap(np.arctan2(p.tangent[:, 1], p.tangent[:, 0]))
        kappa = np.abs(np.gradient(h, p.s[:-1])) if len(h) > 1 else np.zeros_like(h)
        step = max(float(np.mean(p.seg_len)), 1e-3)
        w = max(int(round(cfg.curve_smoothing_m / step)), 1)
        kappa = np.convolve(kappa, np.ones(w) / w, mode="same")
        cap = np.sqrt(cfg.curve_lat_accel / np.maximum(kappa, 1e-6))
        cap = np.r_[cap, cap[-1]]  # per vertex
        ahead = max(int(round(cfg.curve_lookahead_m / step)), 1)
        padded = np.r_[cap, np.full(ahead, cap[-1])]
        cap_ahead = np.lib.stride_tricks.sliding_window_view(padded, ahead + 1)[: len(cap)].min(-1)
        return np.minimum(limit, cap_ahead)


_SPEED_CACHE: dict[tuple, tuple] = {}  # path and speed objects (held) + curve settings -> [K] speeds
_SPEED_CACHE_SIZE = 256


def _obstacles(geo: SceneGeometry, frame: PathFrame, offsets: np.ndarray, cfg: ReferenceConfig,
               steps: int):
    """Per proposal and step: rear edge position (arc length) and speed of blockers along the path.

    Returns:
        rear [Q, T, A + Z] arc length of each blocker's rear edge (inf when not blocking);
        vel [Q, T, A + Z] its speed along the path.
    """
    boxes = geo.all_agent_boxes[:, :steps + 1]  # [A, T, 5]
    ego = geo.record.ego_pose[:2]
    near = np.hypot(boxes[..., 0] - ego[0], boxes[..., 1] - ego[1]) <= cfg.map_radius
    boxes = boxes[near.any(-1)]  # NaN compares False: absent steps never count as near
    valid = ~np.isnan(boxes).any(-1)
    A, T = boxes.shape[:2]
    s, lat, h = frame.project(np.nan_to_num(boxes[..., :2]))
    dh = wrap_angle(np.nan_to_num(boxes[..., 2]) - h)
    half_lat = 0.5 * (np.abs(boxes[..., 3] * np.sin(dh)) + np.abs(boxes[..., 4] * np.cos(dh)))
    half_lon = 0.5 * (np.abs(boxes[..., 3] * np.cos(dh)) + np.abs(boxes[..., 4] * np.sin(dh)))
    reach = PACIFICA.width / 2 + cfg.corridor_margin + np.nan_to_num(half_lat)
    blocking = (np.abs(lat[None] - offsets[:, None, None]) < reach[None]) & valid[None]  # [Q, A, T]
    rear = np.where(blocking, (s - np.nan_to_num(half_lon))[None], np.inf)
    vx, vy = np.nan_to_num(geo.all_agent_velocity[near.any(-1), :steps + 1]).transpose(2, 0, 1)
    vel = vx * np.cos(h) + vy * np.sin(h)
    stop_s = _red_stop_lines(geo, frame, steps)  # [T, Z]
    rear = np.concatenate([rear.transpose(0, 2, 1),
                           np.broadcast_to(stop_s, (len(offsets),) + stop_s.shape)], axis=2)
    vel = np.concatenate([vel.T, np.zeros_like(stop_s)], axis=1)
    # only blockers that ever block a proposal matter; one never-blocking column stays so that
    # every step has a (possibly infinite) leader
    used = np.isfinite(rear).any(axis=(0, 1))
    rear = np.concatenate([rear[..., used], np.full(rear.shape[:2] + (1,), np.inf)], axis=2)
    vel = np.concatenate([vel[:, used], np.zeros((vel.shape[0], 1))], axis=1)
    return rear, np.broadcast_to(vel, rear.shape)


def _red_stop_lines(geo: SceneGeometry, frame: PathFrame, steps: int) -> np.ndarray:
    """[T, Z] arc length of the entry of each light-governed lane on the path while red, else inf.

    A lane is on the path when both its entry and its point 5 m in lie within half a lane width
    of the path: connectors that share our entry but turn elsewhere keep their own light.
    """
    rec = geo.record
    rows, entry = _stop_lines_on_path(rec.map, frame.path)
    if rows is None:
        return np.full((steps + 1, 0), np.inf)
    states = rec.light_states[rows, CURRENT_INDEX:CURRENT_INDEX + steps + 1]
    return np.where(states.T == LightState.RED, entry[None], np.inf)


_STOP_CACHE: dict[tuple[int, int], tuple] = {}  # (id(map), id(path)) -> (map, path, lights, lane refs, result)
_STOP_CACHE_SIZE = 256


def _stop_lines_on_path(map_record, path: Polyline):
    """(light rows [Z'], entry arc lengths [Z']) of the governed lanes on the path; (None, None) if
    no light governs a lane of the map. Cached per (map, path) object pair; the entry holds both
    objects and is used only while the map's lights and governed lanes are the same objects."""
    key = (id(map_record), id(path))
    hit = _STOP_CACHE.get(key)
    if hit is not None:
        m, p, lights, refs, result = hit
        if (m is map_record and p is path and len(lights) == len(map_record.lights)
                and all(a is b and ids is b.lane_ids for (a, ids), b in zip(lights, map_record.lights))
                and all(map_record.lanes.get(lid) is lane and getattr(lane, "centerline", None) is cl
                        for lid, lane, cl in refs)):
            return result
    rows, lanes = [], []
    for row, light in enumerate(map_record.lights):
        for lid in light.lane_ids:
            if lid in map_record.lanes:
                rows.append(row)
                lanes.append(map_record.lanes[lid])
    if not lanes:
        result = (None, None)
    else:
        probes = np.stack([_point_along(lane.centerline, d) for lane in lanes for d in (0.0, 5.0)])
        s, lat, _ = PathFrame(path, np.zeros(len(path.s))).project(probes)
        half = np.repeat([lane.width / 2 for lane in lanes], 2)
        on_path = (np.abs(lat) <= half).reshape(-1, 2).all(-1)
        result = (np.asarray(rows)[on_path], s[::2][on_path])
    if len(_STOP_CACHE) >= _STOP_CACHE_SIZE:
        _STOP_CACHE.pop(next(iter(_STOP_CACHE)))
    refs = [(lid, map_record.lanes.get(lid), getattr(map_record.lanes.get(lid), "centerline", None))
            for light in map_record.lights for lid in light.lane_ids]
    _STOP_CACHE[key] = (map_record, path, [(light, light.lane_ids) for light in map_record.lights], refs, result)
    return result


def _point_along(line: np.ndarray, dist: float) -> np.ndarray:
    """The point `dist` metres along a polyline [K, 2] (its end if shorter)."""
    seg = np.hypot(*np.diff(line, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    d = min(dist, s[-1])
    return np.array([np.interp(d, s, line[:, 0]), np.interp(d, s, line[:, 1])])


def idm_rollout(s0: np.ndarray, v0: np.ndarray, target, rear: np.ndarray, vel: np.ndarray,
                cfg: ReferenceConfig, dt: float) -> np.ndarray:
    """Arc length [Q, T] of each proposal's rear axle under IDM (Treiber et al.).

    Args:
        s0, v0: [Q] start arc length and speed.
        target: callable, arc lengths [Q] -> desired speeds [Q].
        rear: [Q, T, B] blocker rear edges along the path (inf: no blocker); vel [Q, T, B] their speeds.
    """
    Q, T = rear.shape[:2]
    front = PACIFICA.rear_axle_to_center + PACIFICA.length / 2
    s, v = s0.astype(float).copy(), np.maximum(v0, 0.0).astype(float)
    out = np.empty((Q, T))
    out[:, 0] = s
    q = np.arange(Q)
    sqrt_ab = 2 * np.sqrt(cfg.idm_accel_max * cfg.idm_decel_max)
    for t in range(T - 1):
        ahead = rear[:, t] > s[:, None] + PACIFICA.rear_axle_to_center  # blockers beside are ignored
        gap_all = np.where(ahead, rear[:, t] - (s[:, None] + front), np.inf)
        lead = gap_all.argmin(-1)
        gap = gap_all[q, lead]
        has_lead = np.isfinite(gap)
        dv = np.where(has_lead, v - vel[q, t, lead], 0.0)
        s_star = np.maximum(cfg.idm_min_gap + v * cfg.idm_headway + v * dv / sqrt_ab, 0.0)
        interaction = np.where(has_lead, (s_star / np.maximum(gap, 0.1)) ** 2, 0.0)
        free = 1 - (v / np.maximum(target(s), 0.1)) ** cfg.idm_exponent
        acc = np.clip(cfg.idm_accel_max * (free - interaction), -cfg.idm_decel_max, cfg.idm_accel_max)
        v = np.maximum(v + acc * dt, 0.0)
        s = s + v * dt
        out[:, t + 1] = s
    return out


def _speed_lookup(frames: list[PathFrame], grids: list[np.ndarray], fractions: np.ndarray):
    """target(s [Q]) -> fraction x desired speed at s on each proposal's own path (Q = 15 per scene)."""
    per = len(fractions) // max(len(frames), 1)
    flat = np.concatenate(grids)
    start = np.repeat(np.cumsum([0] + [len(g) for g in grids[:-1]]), per)
    n = np.repeat([len(g) for g in grids], per)
    spacing = np.repeat([max(f.path.length / max(len(g) - 1, 1), 1e-6) for f, g in zip(frames, grids)], per)

    def target(s: np.ndarray) -> np.ndarray:
        i = np.clip(np.round(s / spacing).astype(int), 0, n - 1)
        return fractions * flat[start + i]

    return target


def _pad_cat(arrays: list[np.ndarray], fill: float) -> np.ndarray:
    """Concatenate [Q_i, T, B_i] arrays along Q, padding B with `fill`."""
    b = max(a.shape[2] for a in arrays)
    return np.concatenate([np.pad(a, ((0, 0), (0, 0), (0, b - a.shape[2])), constant_values=fill)
                           for a in arrays])


def reference_proposals(geos: list[SceneGeometry], cfg: ReferenceConfig, *, dt: float = 0.1,
                        horizon_steps: int = 40) -> list[np.ndarray]:
    """The PDM-Closed proposals of each scene as 8-pose plans [Q, 8, 3] in its current ego frame.

    Q = len(speed_fractions) x len(lateral_offsets) (15), speed-major order. One IDM rollout
    serves all scenes.
    """
    fr, off = np.meshgrid(np.asarray(cfg.speed_fractions), np.asarray(cfg.lateral_offsets), indexing="ij")
    fr, off = fr.ravel(), off.ravel()
    Q = len(fr)
    frames, s0, v0, rears, vels, grids = [], [], [], [], [], []
    for geo in geos:
        frame = PathFrame(geo.path, geo.path_speed)
        ego = geo.record.ego_log[CURRENT_INDEX]
        frames.append(frame)
        s0.append(np.full(Q, float(frame.project(ego[None, :2])[0][0])))
        v0.append(np.full(Q, np.hypot(ego[Ego.VX], ego[Ego.VY])))
        grids.append(frame.desired_speed(cfg))
        rear, vel = _obstacles(geo, frame, off, cfg, horizon_steps)
        rears.append(rear)
        vels.append(vel)
    if not geos:
        return []
    target = _speed_lookup(frames, grids, np.tile(fr, len(geos)))
    s = idm_rollout(np.concatenate(s0), np.concatenate(v0), target,
                    _pad_cat(rears, np.inf), _pad_cat(vels, 0.0), cfg, dt)
    idx = np.arange(STEPS_PER_POSE, horizon_steps + 1, STEPS_PER_POSE)
    offsets = np.broadcast_to(off[:, None], (Q, len(idx)))
    return [poses_world_to_ego(frame.pose(s[i * Q:(i + 1) * Q, idx], offsets), geo.record.ego_pose)
            for i, (frame, geo) in enumerate(zip(frames, geos))]
