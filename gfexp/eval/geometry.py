"""Per-scene map geometry for the PDM scorer, built once per scene and queried in bulk.

A `SceneGeometry` holds what every sub-metric asks of the map: the drivable polygon and the lane
polygons (prepared, each with a bounding box so that a point-in-polygon test only sees nearby
points), lane centrelines and the route path as `Polyline`s (KD-tree projection in numpy), the
red-light zones, and the agents' boxes over the 41 simulated steps. `ego_areas` answers, for ego
states [P, T, 9], where each box is: off the drivable area, over two conflicting lanes, inside an
intersection, against traffic, and how far its centre is from the nearest on-route centreline.

Lane shapes and route paths are cached by content: the tokens of an episode share their map, so
the second token reuses the first one's polygons.

Route path: the route's lanes chained in order. A lane change (the next route lane is a lateral
neighbour of the previous one) replaces the previous lane by the neighbour, so the path stays
monotone; arc length along parallel lanes is nearly equal, which is all progress needs.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.spatial import cKDTree
from shapely.ops import substring

from gfexp.eval.config import ScorerConfig
from gfexp.data.records import (CURRENT_INDEX, PACIFICA, Ego, LightState, SceneRecord, box_corners,
                                 ego_box)


class Polyline:
    """A centreline resampled to <= `spacing` m, with exact point projection in numpy.

    The nearest vertex is found with a KD-tree; the projection is then the better of the two
    segments at that vertex, which is exact for the dense, smooth polylines lanes are.
    """

    def __init__(self, xy: np.ndarray, spacing: float = 1.0):
        xy = np.asarray(xy, float)[:, :2]
        seg = np.hypot(*np.diff(xy, axis=0).T)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        n = max(int(np.ceil(s[-1] / spacing)) + 1, 2)
        si = np.linspace(0.0, s[-1], n)
        self.xy = np.stack([np.interp(si, s, xy[:, 0]), np.interp(si, s, xy[:, 1])], -1)
        self.s = si
        d = np.diff(self.xy, axis=0)
        self.seg_len = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
        self.tangent = d / self.seg_len[:, None]
        self.tree = cKDTree(self.xy)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def project(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc length, signed lateral offset (left +) and distance to the polyline of xy [M, 2]."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        _, j = self.tree.query(xy)
        last = len(self.seg_len) - 1
        px, py = xy[:, 0], xy[:, 1]
        # the two segments at the nearest vertex, each gathered in one take from the segment table
        a = self._table[np.maximum(j - 1, 0)]  # [M, 6]: x, y, tx, ty, length, s
        b = self._table[np.minimum(j, last)]
        out = []
        for c in (a, b):
            dx, dy, tx, ty = px - c[:, 0], py - c[:, 1], c[:, 2], c[:, 3]
            along = np.clip(dx * tx + dy * ty, 0.0, c[:, 4])
            out.append((c[:, 5] + along, tx * dy - ty * dx, np.hypot(dx - along * tx, dy - along * ty)))
        (sa, la, da), (sb, lb, db) = out
        second = db < da  # argmin over the pair takes the first on ties
        return np.where(second, sb, sa), np.where(second, lb, la), np.where(second, db, da)

    @property
    def _table(self) -> np.ndarray:
        t = self.__dict__.get("_segment_table")
        if t is None:
            t = np.concatenate([self.xy[:-1], self.tangent, self.seg_len[:, None], self.s[:-1, None]], axis=1)
            self.__dict__["_segment_table"] = t
        return t

    def heading_at(self, s: np.ndarray) -> np.ndarray:
        i = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.seg_len) - 1)
        h = self.__dict__.get("_segment_heading")
        if h is None:  # per-segment heading, computed once (same arctan2 of the same tangents)
            h = self.__dict__["_segment_heading"] = np.arctan2(self.tangent[:, 1], self.tangent[:, 0])
        return h[i]


@dataclass
class EgoAreas:
    """Where the ego is at each simulated step. All arrays [P, T]."""

    non_drivable: np.ndarray  # bool: some corner outside the drivable area
    multiple_lanes: np.ndarray  # bool: corners over two lanes that are neither equal nor chained
    in_intersection: np.ndarray  # bool: centre inside an intersection
    oncoming: np.ndarray  # bool: centre in a lane, but in no on-route (same-direction) lane
    lane_deviation: np.ndarray  # float: centre to nearest on-route centreline, m (inf off-route)


@dataclass
class SceneGeometry:
    record: SceneRecord
    lane_ids: list[int]
    lane_polys: list  # [L] prepared lane polygons
    lane_bounds: np.ndarray  # [L, 4] (xmin, ymin, xmax, ymax) for a cheap pre-filter
    lane_lines: list[Polyline]  # [L] centrelines
    lane_in_intersection: np.ndarray  # [L] bool
    on_route: np.ndarray  # [L] bool: route lanes and their same-direction neighbours
    conflict: np.ndarray  # [L, L] float 0/1: lanes whose joint occupancy is "multiple lanes"
    path: Polyline  # route path for progress and for the reference planner
    path_speed: np.ndarray  # [K] speed limit at each path vertex (m/s)
    red_zones: list  # polygons of the first metres of light-governed connectors
    red_zone_light: np.ndarray  # [Z] row of record.light_states for each zone
    agent_boxes: np.ndarray  # [A, T, 5] boxes over the simulated steps (NaN when absent)
    agent_velocity: np.ndarray  # [A, T, 2]
    agent_valid: np.ndarray  # [A, T] bool
    agent_types: np.ndarray  # [A] AgentType (agents beyond reach are dropped: A <= the record's)
    all_agent_boxes: np.ndarray  # [A0, T, 5] every agent: the reference's IDM sees far leaders too
    all_agent_velocity: np.ndarray  # [A0, T, 2]
    agent_ignored: np.ndarray  # [A] bool: already overlapping the logged ego at t = 0

    @property
    def num_lanes(self) -> int:
        return len(self.lane_ids)


def build_geometry(record: SceneRecord, cfg: ScorerConfig, reach: float = np.inf) -> SceneGeometry:
    """Precompute the map and agent geometry of one scene.

    Args:
        reach: metres around the current ego position that any simulated box can reach; lanes and
            agents entirely beyond it are left out (they cannot be touched), which keeps big maps
            and dense traffic cheap.
    """
    lanes = record.map.lanes
    ego_xy = record.ego_pose[:2]
    lanes_map = _map_lanes(record.map)
    ids = [lid for lid, ok in zip(lanes_map.ids, _within_all(lanes_map.boxes, ego_xy, reach)) if ok]
    index = {lid: i for i, lid in enumerate(ids)}
    polys, lines = zip(*[lanes_map.shape(i) for i in ids]) if ids else ((), ())
    for g in [record.map.drivable] + list(record.map.intersections):
        shapely.prepare(g)
    in_int = np.array([lanes[i].in_intersection for i in ids], bool)
    on_route = np.zeros(len(ids), bool)
    for lid in _roadblock(record):
        if lid in index:
            on_route[index[lid]] = True
    route = [lanes[i] for i in record.route if i in lanes]
    path, path_speed = (_cached(b"route" + b"".join(_lane_key(lane) for lane in route),
                                lambda: _route_polyline(record)) if route else _route_polyline(record))
    zones, zone_light = _red_zones(record, cfg)
    steps = slice(CURRENT_INDEX, CURRENT_INDEX + cfg.horizon_steps + 1)
    keep = _agents_within(record.agent_boxes[:, steps], ego_xy, reach)
    boxes = record.agent_boxes[keep, steps]
    valid = ~np.isnan(boxes).any(-1)
    return SceneGeometry(
        record=record, lane_ids=ids, lane_polys=list(polys),
        lane_bounds=shapely.bounds(list(polys)).reshape(-1, 4), lane_lines=list(lines),
        lane_in_intersection=in_int, on_route=on_route, conflict=_conflict_matrix(record, ids, index, in_int),
        path=path, path_speed=path_speed, red_zones=zones, red_zone_light=zone_light,
        agent_boxes=boxes, agent_velocity=record.agent_velocity[keep, steps], agent_valid=valid,
        agent_types=record.agent_types[keep], all_agent_boxes=record.agent_boxes[:, steps],
        all_agent_velocity=record.agent_velocity[:, steps],
        agent_ignored=_initially_overlapping(record, boxes[:, 0], valid[:, 0]),
    )


_LANE_CACHE: dict[bytes, tuple] = {}  # the tokens of an episode share their map: build lanes once
_LANE_CACHE_SIZE = 4096


def _lane_key(lane, *extra) -> bytes:
    h = hashlib.blake2b(np.ascontiguousarray(lane.centerline, np.float64).tobytes(), digest_size=16)
    h.update(repr((lane.id, lane.width) + extra).encode())
    return h.digest()


def _cached(key: bytes, build):
    if key not in _LANE_CACHE:
        if len(_LANE_CACHE) >= _LANE_CACHE_SIZE:
            _LANE_CACHE.pop(next(iter(_LANE_CACHE)))
        _LANE_CACHE[key] = build()
    return _LANE_CACHE[key]


def _route_polyline(record: SceneRecord) -> tuple[Polyline, np.ndarray]:
    """The route path and its speed limit at each resampled vertex."""
    xy, (s, speed) = route_path(record)
    path = Polyline(xy)
    return path, np.interp(path.s, s, speed)


def _lane_shapes(lane) -> tuple:
    """(prepared polygon, Polyline) of a lane, cached by its content."""
    def build():
        poly = lane.polygon()
        shapely.prepare(poly)
        return poly, Polyline(lane.centerline)

    return _cached(_lane_key(lane), build)


class _MapLanes:
    """Per-map lane table: sorted ids, centreline bounding boxes [L, 4] and lane shapes.

    Held by `_MAP_CACHE` under the map object's id together with the map and its lanes dict
    themselves (so the id cannot be reused while the entry lives); an entry is used only while
    the map still holds the very same lanes dict, lane objects and centreline arrays.
    """

    def __init__(self, map_record):
        self.map, self.lanes = map_record, map_record.lanes
        self.ids = sorted(self.lanes)
        self.members = [(self.lanes[i], self.lanes[i].centerline) for i in self.ids]
        self.boxes = np.zeros((len(self.ids), 4))
        if self.ids:  # every centreline's bounding box in two reduceat calls
            lines = [np.asarray(cl, float).reshape(-1, 2) for _, cl in self.members]
            flat = np.concatenate(lines)
            start = np.cumsum([0] + [len(cl) for cl in lines[:-1]])
            self.boxes = np.concatenate([np.minimum.reduceat(flat, start, axis=0),
                                         np.maximum.reduceat(flat, start, axis=0)], axis=1)
        self.shapes: dict[int, tuple] = {}

    def valid_for(self, map_record) -> bool:
        lanes = map_record.lanes
        return (self.map is map_record and self.lanes is lanes and len(lanes) == len(self.ids)
                and all(lanes.get(i) is lane and lane.centerline is cl
                        for i, (lane, cl) in zip(self.ids, self.members)))

    def shape(self, lid: int) -> tuple:
        if lid not in self.shapes:
            self.shapes[lid] = _lane_shapes(self.lanes[lid])
        return self.shapes[lid]


_MAP_CACHE: dict[int, _MapLanes] = {}
_MAP_CACHE_SIZE = 64


def _map_lanes(map_record) -> _MapLanes:
    entry = _MAP_CACHE.get(id(map_record))
    if entry is None or not entry.valid_for(map_record):
        if len(_MAP_CACHE) >= _MAP_CACHE_SIZE:
            _MAP_CACHE.pop(next(iter(_MAP_CACHE)))
        entry = _MAP_CACHE[id(map_record)] = _MapLanes(map_record)
    return entry


def _within_all(boxes: np.ndarray, centre: np.ndarray, reach: float) -> np.ndarray:
    """`_within` for every lane box [L, 4] at once: [L] bool."""
    lo, hi = boxes[:, :2] - centre, boxes[:, 2:] - centre
    gap = np.maximum(np.maximum(lo, -hi), 0.0)
    return np.hypot(gap[:, 0], gap[:, 1]) <= reach + 5.0


def _agents_within(boxes: np.ndarray, centre: np.ndarray, reach: float) -> np.ndarray:
    """[A] bool: agents whose box centre comes within `reach` (+ their size) of `centre` at some step."""
    if not np.isfinite(reach) or len(boxes) == 0:
        return np.ones(len(boxes), bool)
    d = np.hypot(boxes[..., 0] - centre[0], boxes[..., 1] - centre[1]) - np.hypot(boxes[..., 3], boxes[..., 4])
    return np.nanmin(np.where(np.isnan(d), np.inf, d), axis=1) <= reach


def _within(line: np.ndarray, centre: np.ndarray, reach: float) -> bool:
    """Whether the bounding box of `line` comes within `reach` (+ a lane width) of `centre`."""
    lo, hi = line.min(0) - centre, line.max(0) - centre
    gap = np.maximum(np.maximum(lo, -hi), 0.0)  # per-axis distance from centre to the box
    return bool(np.hypot(*gap) <= reach + 5.0)


def _roadblock(record: SceneRecord) -> set[int]:
    """Route lanes plus, transitively, their same-direction neighbours (NAVSIM's roadblocks)."""
    lanes, seen = record.map.lanes, set()
    todo = [lid for lid in record.route if lid in lanes]
    while todo:
        lid = todo.pop()
        if lid in seen:
            continue
        seen.add(lid)
        lane = lanes[lid]
        todo += [n for n in (lane.left, lane.right) if n is not None and n in lanes]
    return seen


def _conflict_matrix(record, ids, index, in_int) -> np.ndarray:
    """[L, L]: 1 where occupying both lanes at once means straddling lanes.

    Lanes chained by successor/predecessor are one lane seen twice (a box across their joint);
    intersection connectors overlap by construction and are left to the intersection flag.
    """
    n = len(ids)
    c = np.ones((n, n))
    np.fill_diagonal(c, 0.0)
    for lid in ids:
        lane = record.map.lanes[lid]
        for other in lane.successors + lane.predecessors:
            if other in index:
                c[index[lid], index[other]] = c[index[other], index[lid]] = 0.0
    c[in_int, :] = 0.0
    c[:, in_int] = 0.0
    return c


def route_path(record: SceneRecord) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """The route's vertices [K, 2] and its speed limit as (arc length [K], speed [K])."""
    lanes = record.map.lanes
    chain: list[int] = []
    for lid in record.route:
        if lid not in lanes or (chain and chain[-1] == lid):
            continue
        prev = lanes[chain[-1]] if chain else None
        if prev is not None and lid in (prev.left, prev.right):
            chain[-1] = lid  # lane change: follow the neighbour instead
        else:
            chain.append(lid)
    if not chain:  # no usable route: the lane under the ego
        chain = [_nearest_lane(record)]
    pts, speed = [], []
    for lid in chain:
        cl = np.asarray(lanes[lid].centerline, float)
        if pts and np.linalg.norm(pts[-1][-1] - cl[0]) < 1e-6:
            cl = cl[1:]
        pts.append(cl)
        speed.append(np.full(len(cl), lanes[lid].speed_limit))
    xy = np.concatenate(pts)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    return xy, (s, np.concatenate(speed))


def _nearest_lane(record: SceneRecord) -> int:
    p = shapely.Point(record.ego_pose[:2])
    return min(record.map.lanes, key=lambda i: shapely.LineString(record.map.lanes[i].centerline).distance(p))


def _red_zones(record: SceneRecord, cfg: ScorerConfig) -> tuple[list, np.ndarray]:
    zones, rows = [], []
    for row, light in enumerate(record.map.lights):
        for lid in light.lane_ids:
            lane = record.map.lanes.get(lid)
            if lane is None:
                continue
            zones.append(_cached(_lane_key(lane, "red", cfg.red_light_zone_m), lambda: _zone(lane, cfg)))
            rows.append(row)
    return zones, np.array(rows, int)


def _zone(lane, cfg: ScorerConfig):
    line = shapely.LineString(lane.centerline)
    head = substring(line, 0.0, min(cfg.red_light_zone_m, line.length))
    return head.buffer(lane.width / 2, cap_style="flat")


def _initially_overlapping(record: SceneRecord, boxes0: np.ndarray, valid0: np.ndarray) -> np.ndarray:
    """Agents already overlapping the logged ego at t = 0 (NAVSIM ignores these tracks)."""
    from gfexp.eval.collision import boxes_overlap

    ego = np.broadcast_to(ego_box(record.ego_log[CURRENT_INDEX]), boxes0.shape)
    out = np.zeros(len(boxes0), bool)
    # boxes whose bounding circles are apart cannot overlap
    d = np.hypot(ego[:, 0] - boxes0[:, 0], ego[:, 1] - boxes0[:, 1])
    ask = valid0 & (d <= 0.5 * np.hypot(ego[:, 3], ego[:, 4]) + 0.5 * np.hypot(boxes0[:, 3], boxes0[:, 4]))
    if ask.any():
        out[ask] = boxes_overlap(ego[ask], boxes0[ask])
    return out


# ---- queries ---------------------------------------------------------------------------------


def ego_boxes(states: np.ndarray) -> np.ndarray:
    """Ego boxes [..., 5] (centre, heading, Pacifica size) of rear-axle states [..., 9]."""
    return ego_box(states, PACIFICA)


def ego_areas(geo: SceneGeometry, states: np.ndarray, cfg: ScorerConfig, *,
              deviation_rows: int | None = None, boxes: np.ndarray | None = None) -> EgoAreas:
    """Classify every ego box of `states` [P, T, 9] against the map.

    Args:
        deviation_rows: compute `lane_deviation` for the first rows only (the rest get inf): LK is
            scored for the planner and the human, never for the reference proposals.
    """
    boxes = ego_boxes(states) if boxes is None else boxes  # `boxes`: ego_boxes(states), if the caller has it
    P, T = boxes.shape[:2]
    corners = box_corners(boxes).reshape(-1, 4, 2)  # [PT, 4, 2]
    centre = boxes[..., :2].reshape(-1, 2)
    pts = np.concatenate([corners, centre[:, None]], axis=1)  # [PT, 5, 2], centre last
    touched = _in_lanes(geo, pts.reshape(-1, 2)).reshape(P * T, 5, -1)  # [PT, 5, L]
    # lanes are drivable (NAVSIM counts lanes' roadblocks as drivable); ask the drivable
    # polygon only about corners in no lane, which saves most point-in-polygon tests
    on_drivable = touched[:, :4].any(-1).reshape(-1)  # [PT * 4]
    ask = np.nonzero(~on_drivable)[0]
    if len(ask):
        flat = corners.reshape(-1, 2)[ask]
        on_drivable[ask] = shapely.intersects_xy(geo.record.map.drivable, flat[:, 0], flat[:, 1])
    lanes_any = touched.any(1).astype(float)
    multiple = ((lanes_any @ geo.conflict) * lanes_any).sum(-1) > 0
    centre_in = touched[:, 4]
    centre_lane = centre_in & ~geo.lane_in_intersection
    in_int = (centre_in & geo.lane_in_intersection).any(-1)
    for poly in geo.record.map.intersections:
        in_int |= shapely.intersects_xy(poly, centre[:, 0], centre[:, 1])
    oncoming = centre_lane.any(-1) & ~(centre_lane & geo.on_route).any(-1)
    return EgoAreas(
        non_drivable=~on_drivable.reshape(P, T, 4).all(-1),
        multiple_lanes=multiple.reshape(P, T),
        in_intersection=in_int.reshape(P, T),
        oncoming=oncoming.reshape(P, T),
        lane_deviation=_lane_deviation(geo, centre, centre_in, (deviation_rows or P) * T).reshape(P, T),
    )


def _in_lanes(geo: SceneGeometry, xy: np.ndarray) -> np.ndarray:
    """[M, L] bool: point inside (or on) each lane polygon; bounding boxes pre-filter.

    Only lanes whose box meets the points' overall box are visited (typically two or three of
    the scene's lanes); each gets one `intersects_xy` call on the points inside its box (the
    polygons are prepared).
    """
    out = np.zeros((len(xy), geo.num_lanes), bool)
    if not len(xy) or not geo.num_lanes:
        return out
    b = geo.lane_bounds
    xs, ys = np.ascontiguousarray(xy.T)  # contiguous coordinate rows: reductions and compares stay fast
    x0, x1, y0, y1 = xs.min(), xs.max(), ys.min(), ys.max()
    lanes = np.nonzero((b[:, 0] <= x1) & (b[:, 2] >= x0) & (b[:, 1] <= y1) & (b[:, 3] >= y0))[0]  # any point's box
    if not len(lanes):
        return out
    for k in lanes:  # the few lanes near the points, each on contiguous 1-D coordinate rows
        x0, y0, x1, y1 = b[k]
        near = np.flatnonzero((xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1))
        if len(near):
            out[near, k] = shapely.intersects_xy(geo.lane_polys[k], xs[near], ys[near])
    return out


def _lane_deviation(geo: SceneGeometry, centres: np.ndarray, centre_lanes: np.ndarray, n: int) -> np.ndarray:
    """Distance of each of the first n centres to the nearest centreline among the on-route lanes
    it is in (else inf)."""
    out = np.full(len(centres), np.inf)
    for i in np.nonzero(geo.on_route)[0]:
        idx = np.nonzero(centre_lanes[:n, i])[0]
        if len(idx):
            out[idx] = np.minimum(out[idx], geo.lane_lines[i].project(centres[idx])[2])
    return out


def path_progress(geo: SceneGeometry, xy: np.ndarray) -> np.ndarray:
    """Arc length [...] of points [..., 2] projected onto the route path."""
    return geo.path.project(xy)[0].reshape(np.shape(xy)[:-1])


def red_light_violation(geo: SceneGeometry, states: np.ndarray, *, boxes: np.ndarray | None = None) -> np.ndarray:
    """[P] bool: the ego box touches a red-light zone while its light is red (TLC = 0).

    Only (box, zone) pairs at red steps whose bounding circles meet become shapely polygons.
    """
    P, T = states.shape[:2]
    if not geo.red_zones:
        return np.zeros(P, bool)
    red = geo.record.light_states[geo.red_zone_light, CURRENT_INDEX:CURRENT_INDEX + T] == LightState.RED  # [Z, T]
    if not red.any():
        return np.zeros(P, bool)
    boxes = ego_boxes(states) if boxes is None else boxes  # [P, T, 5]
    lo, hi = shapely.bounds(geo.red_zones).reshape(-1, 2, 2).transpose(1, 0, 2)  # [Z, 2] each
    zc, zr = (lo + hi) / 2, np.hypot(*((hi - lo) / 2).T)  # zone centres and radii
    d = np.hypot(boxes[..., None, 0] - zc[:, 0], boxes[..., None, 1] - zc[:, 1])  # [P, T, Z]
    near = (d <= zr + 0.5 * np.hypot(boxes[..., None, 3], boxes[..., None, 4])) & red.T[None]
    p, t, z = np.nonzero(near)
    if len(p) == 0:
        return np.zeros(P, bool)
    polys = shapely.polygons(box_corners(boxes[p, t]))
    hit = shapely.intersects(polys, np.asarray(geo.red_zones, dtype=object)[z])
    out = np.zeros(P, bool)
    out[p[hit]] = True
    return out


def speed(states: np.ndarray) -> np.ndarray:
    """Ego speed [...] of states [..., 9]."""
    return np.hypot(states[..., Ego.VX], states[..., Ego.VY])
