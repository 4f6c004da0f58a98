"""Road-network builders: multi-lane straight and curved roads, merges, walkways, shoulders.

Every builder writes into a `MapBuilder`, which turns lanes and surfaces into a `records.MapRecord`
(shapely geometry). Intersections (3- and 4-way, lights, crosswalks) live in `intersections.py`.

Conventions (right-hand traffic): a road is laid along a *reference line* (the centre divider) given as
poses [K, 3] (x, y, heading). Its forward lanes run along the reference on its right side, lane 0
next to the divider; its backward lanes run the other way on the left side. Lateral offsets are
positive to the left of the reference.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import pairwise

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from gfexp.data.records import Lane, MapRecord, TrafficLight

SAMPLE_M = 1.0  # spacing of the points of built centrelines and reference lines


# ---- polylines --------------------------------------------------------------------------------


def reference_line(start: np.ndarray, heading: float, pieces: list[tuple[float, float]]) -> np.ndarray:
    """Poses [K, 3] of a line made of constant-curvature pieces, sampled every SAMPLE_M.

    Args:
        start: (x, y) of the first pose.
        heading: initial heading, rad.
        pieces: (length m, curvature 1/m) per piece; curvature 0 is a straight.
    """
    kappa = np.concatenate([np.full(max(round(L / SAMPLE_M), 1), k) for L, k in pieces])
    ds = np.full(len(kappa), sum(L for L, _ in pieces) / len(kappa))
    h = heading + np.concatenate([[0.0], np.cumsum(kappa * ds)])
    mid = 0.5 * (h[1:] + h[:-1])  # midpoint rule keeps arcs on their circle to O(ds^2)
    x = start[0] + np.concatenate([[0.0], np.cumsum(ds * np.cos(mid))])
    y = start[1] + np.concatenate([[0.0], np.cumsum(ds * np.sin(mid))])
    return np.stack([x, y, h], axis=1)


def straight_line(start, heading: float, length: float) -> np.ndarray:
    return reference_line(np.asarray(start, float), heading, [(length, 0.0)])


def offset(ref: np.ndarray, d: float | np.ndarray) -> np.ndarray:
    """Points [K, 2] at lateral offset `d` (scalar or [K], left positive) of reference poses [K, 3]."""
    n = np.stack([-np.sin(ref[:, 2]), np.cos(ref[:, 2])], axis=1)
    return ref[:, :2] + n * np.asarray(d, float).reshape(-1, 1)


def strip(ref: np.ndarray, d_right: float | np.ndarray, d_left: float | np.ndarray) -> BaseGeometry:
    """Polygon between two lateral offsets of a reference line."""
    ring = np.vstack([offset(ref, d_right), offset(ref, d_left)[::-1]])
    poly = shapely.Polygon(ring)
    return poly if poly.is_valid else poly.buffer(0)


def smoothstep(u: np.ndarray) -> np.ndarray:
    """Quintic 0 -> 1 blend with zero slope and curvature at both ends (smooth lane changes)."""
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (10 - 15 * u + 6 * u ** 2)


def bezier(p0, h0: float, p3, h3: float, k: float = 0.4) -> np.ndarray:
    """Cubic Bezier [K, 2] from p0 (heading h0) to p3 (heading h3), sampled about every 0.5 m.

    `k` scales the control arms by the chord; 0.4 approximates a quarter circle for 90 degree turns.
    """
    p0, p3 = np.asarray(p0, float), np.asarray(p3, float)
    d = np.linalg.norm(p3 - p0)
    p1 = p0 + k * d * np.array([np.cos(h0), np.sin(h0)])
    p2 = p3 - k * d * np.array([np.cos(h3), np.sin(h3)])
    t = np.linspace(0.0, 1.0, max(int(d / 0.5), 4) + 1)[:, None]
    return (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t ** 2 * p2 + t ** 3 * p3


# ---- builder ----------------------------------------------------------------------------------


@dataclass
class RoadLanes:
    """Lane ids of one road: forward lanes (along the reference) and backward lanes, 0 at the divider."""

    forward: list[int]
    backward: list[int]
    ref: np.ndarray  # [K, 3] reference poses
    half_width_right: float  # lanes + shoulder, right of the reference (m)
    half_width_left: float


@dataclass
class MapBuilder:
    """Collects lanes and surfaces, then assembles a `MapRecord`."""

    lanes: dict[int, Lane] = field(default_factory=dict)
    surfaces: list[BaseGeometry] = field(default_factory=list)  # drivable pieces
    walkways: list[BaseGeometry] = field(default_factory=list)
    crosswalks: list[BaseGeometry] = field(default_factory=list)
    intersections: list[BaseGeometry] = field(default_factory=list)
    lights: list[TrafficLight] = field(default_factory=list)
    parking: list[np.ndarray] = field(default_factory=list)  # [K, 3] lines where parked cars may stand
    sidewalks: list[np.ndarray] = field(default_factory=list)  # [K, 2] walkway centre lines
    _next_road: int = 0

    def add_lane(self, centerline: np.ndarray, *, width: float, speed_limit: float, road_id: int,
                 in_intersection: bool = False, light_id: int | None = None) -> int:
        lane_id = len(self.lanes)
        self.lanes[lane_id] = Lane(id=lane_id, centerline=np.ascontiguousarray(centerline, dtype=np.float64),
                                   width=width, speed_limit=speed_limit, in_intersection=in_intersection,
                                   light_id=light_id, road_id=road_id)
        return lane_id

    def connect(self, a: int, b: int) -> None:
        """Make lane b a successor of lane a."""
        la, lb = self.lanes[a], self.lanes[b]
        if b not in la.successors:
            la.successors = la.successors + (b,)
        if a not in lb.predecessors:
            lb.predecessors = lb.predecessors + (a,)

    def new_road_id(self) -> int:
        self._next_road += 1
        return self._next_road - 1

    def build(self) -> MapRecord:
        drivable = shapely.union_all(self.surfaces + self.intersections)
        return MapRecord(lanes=self.lanes, drivable=drivable, walkways=list(self.walkways),
                         crosswalks=list(self.crosswalks), intersections=list(self.intersections),
                         lights=list(self.lights))


@dataclass(frozen=True)
class RoadSpec:
    """Cross-section of a road: lane counts per direction and sizes (m, m/s)."""

    lanes_forward: int = 2
    lanes_backward: int = 2
    lane_width: float = 3.5
    shoulder: float = 2.5  # drivable strip beyond the outer lanes, where parked cars stand
    walkway: float = 3.0
    speed_limit: float = 13.9


def add_road(b: MapBuilder, ref: np.ndarray, spec: RoadSpec) -> RoadLanes:
    """Lanes, drivable surface, walkways and parking lines of one road along `ref` [K, 3]."""
    rid = b.new_road_id()
    w = spec.lane_width
    fwd = [b.add_lane(offset(ref, -(i + 0.5) * w), width=w, speed_limit=spec.speed_limit, road_id=rid)
           for i in range(spec.lanes_forward)]
    back_ref = _reverse(ref)
    bwd = [b.add_lane(offset(back_ref, -(i + 0.5) * w), width=w, speed_limit=spec.speed_limit, road_id=rid)
           for i in range(spec.lanes_backward)]
    for ids in (fwd, bwd):
        for left, right in pairwise(ids):
            b.lanes[left].right, b.lanes[right].left = right, left
    right = spec.lanes_forward * w + spec.shoulder
    left = spec.lanes_backward * w + spec.shoulder
    b.surfaces.append(strip(ref, -right, left))
    _add_sides(b, ref, -right, -1.0, spec)
    _add_sides(b, back_ref, -left, -1.0, spec)
    return RoadLanes(fwd, bwd, ref, right, left)


def _add_sides(b: MapBuilder, ref: np.ndarray, edge: float, sign: float, spec: RoadSpec) -> None:
    """Walkway strip beyond a road edge at lateral offset `edge` (sign: which way is outwards)."""
    outer = edge + sign * spec.walkway
    b.walkways.append(strip(ref, min(edge, outer), max(edge, outer)))
    b.sidewalks.append(offset(ref, edge + sign * spec.walkway / 2))
    if spec.shoulder >= 2.2:  # a parked car (1.9 m wide) must fit inside the shoulder
        park = ref.copy()
        park[:, :2] = offset(ref, edge - sign * spec.shoulder / 2)
        b.parking.append(park)


def _reverse(ref: np.ndarray) -> np.ndarray:
    out = ref[::-1].copy()
    out[:, 2] = out[:, 2] + np.pi
    return out


# ---- merge ------------------------------------------------------------------------------------


@dataclass
class MergeLanes:
    road: RoadLanes  # the main road; its forward lanes are split at the merge point (see below)
    ramp: int  # the merging lane (ends at the merge point)
    before: int  # main right lane before the merge point
    after: int  # main right lane after the merge point; predecessors (before, ramp)


def add_merge(b: MapBuilder, spec: RoadSpec, *, length_before: float, length_after: float,
              taper: float) -> MergeLanes:
    """A straight road along +x through x = 0 plus an extra right lane that tapers into it.

    The extra lane runs one lane width right of the outermost forward lane for x < -taper, then
    blends into it (quintic, so the merge is smooth) and ends at x = 0, where the outer forward lane
    is split: `before` and `ramp` both have `after` as their successor.
    """
    ref = straight_line((-length_before, 0.0), 0.0, length_before + length_after)
    road = add_road(b, ref, spec)
    w, n = spec.lane_width, spec.lanes_forward
    outer = road.forward[-1]
    line = b.lanes[outer].centerline
    cut = int(np.searchsorted(line[:, 0], 0.0))
    before_line, after_line = line[: cut + 1], line[cut:]
    b.lanes[outer].centerline = np.ascontiguousarray(before_line)
    after = b.add_lane(after_line, width=w, speed_limit=spec.speed_limit, road_id=b.lanes[outer].road_id)
    left_of_outer = b.lanes[outer].left
    if left_of_outer is not None:  # the split lane keeps its left neighbour after the cut
        b.lanes[after].left = left_of_outer
    b.connect(outer, after)
    x = before_line[:, 0]
    y_main = -(n - 0.5) * w
    y = y_main - w * (1.0 - smoothstep((x + taper) / taper))
    ramp = b.add_lane(np.stack([x, y], axis=1), width=w, speed_limit=spec.speed_limit, road_id=b.new_road_id())
    b.lanes[ramp].left = outer
    b.lanes[outer].right = ramp
    b.connect(ramp, after)
    # surface: the ramp lane plus its own shoulder beyond it; the road's right walkway moves out
    edge = y - w / 2 - spec.shoulder
    ramp_ref = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    b.surfaces.append(strip(ramp_ref, edge, np.full_like(x, y_main)))
    b.walkways[0] = shapely.union_all([strip(ramp_ref, edge - spec.walkway, edge),
                                       strip(ref[ref[:, 0] >= 0], -road.half_width_right - spec.walkway,
                                             -road.half_width_right)])
    b.sidewalks[0] = np.concatenate([np.stack([x, edge - spec.walkway / 2], 1),
                                     offset(ref[ref[:, 0] > 0], -road.half_width_right - spec.walkway / 2)])
    if b.parking and spec.shoulder >= 2.2:
        b.parking[0] = b.parking[0][b.parking[0][:, 0] > 5.0]  # no parked car in the taper
    return MergeLanes(road, ramp, outer, after)
