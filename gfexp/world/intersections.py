"""3- and 4-way intersections: arms, connector lanes, traffic lights, crosswalks.

An intersection is centred at the origin with straight arms pointing outwards at headings from
`ARM_HEADINGS` (east, north, west, south). Each arm is a `map.add_road` whose reference line starts at
distance `radius` from the centre and runs outwards, so its forward lanes leave the intersection and
its backward lanes enter it. Connectors (Bezier lanes, `in_intersection=True`) join entering lanes to
leaving lanes: straight lane i -> i, right turn outermost -> outermost, left turn innermost ->
innermost. One traffic light per entering arm governs all connectors that start on that arm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from gfexp.data.records import TrafficLight, wrap_angle
from gfexp.world.map import (
    MapBuilder,
    RoadLanes,
    RoadSpec,
    add_road,
    bezier,
    straight_line,
)

ARM_HEADINGS = {"east": 0.0, "north": np.pi / 2, "west": np.pi, "south": -np.pi / 2}
CROSSWALK_WIDTH_M = 3.0
STOP_LINE_GAP_M = 1.0  # stop line sits this far outside the crosswalk


@dataclass
class Intersection:
    arms: dict[str, RoadLanes]
    connectors: dict[tuple[str, str], list[tuple[int, int, int]]]  # (from, to) -> [(in lane, connector, out lane)]
    lights: dict[str, int]  # arm -> light id (only when signalised)
    radius: float
    stop_distance: float  # distance of every stop line from the centre
    crossings: dict[str, np.ndarray]  # arm -> [2, 2] walking line over its crosswalk, walkway to walkway


def turn_of(src: str, dst: str) -> str:
    """'straight', 'left' or 'right' for a movement entering from arm src and leaving by arm dst."""
    h_in = ARM_HEADINGS[src] + np.pi  # entering heading points towards the centre
    d = float(wrap_angle(ARM_HEADINGS[dst] - h_in))
    return "straight" if abs(d) < 0.3 else ("left" if d > 0 else "right")


def add_intersection(b: MapBuilder, spec: RoadSpec, arms: tuple[str, ...], *, arm_length: float,
                     signalised: bool = True, corner: float = 3.0) -> Intersection:
    """Build the intersection's arms, surface, connectors, crosswalks and (optionally) lights.

    Args:
        arms: 3 or 4 names out of ARM_HEADINGS.
        arm_length: length of each arm, m.
        corner: extra clearance between the road edge and the intersection's boundary, m (turn radius).
    """
    half = max(spec.lanes_forward, spec.lanes_backward) * spec.lane_width + spec.shoulder
    radius = half + corner
    roads = {a: add_road(b, straight_line(_polar(radius, h), h, arm_length), spec)
             for a, h in ((a, ARM_HEADINGS[a]) for a in arms)}
    mouth = [shapely.LineString(_mouth(r)) for r in roads.values()]
    area = shapely.convex_hull(shapely.union_all(mouth))
    b.intersections.append(area)
    stop = radius + CROSSWALK_WIDTH_M + STOP_LINE_GAP_M
    lights = {}
    if signalised:
        for a in arms:
            lights[a] = len(b.lights)
            b.lights.append(TrafficLight(id=lights[a], stop_line=_stop_line(roads[a], stop), lane_ids=()))
    connectors = {}
    for src in arms:
        for dst in arms:
            if src != dst:
                connectors[(src, dst)] = _connect(b, roads[src], roads[dst], turn_of(src, dst), spec,
                                                  lights.get(src))
    for a in arms:
        b.crosswalks.append(_crosswalk(roads[a], radius))
        if signalised:
            ids = tuple(c for (src, _), cs in connectors.items() if src == a for _, c, _ in cs)
            b.lights[lights[a]].lane_ids = ids
    crossings = {a: _crossing(roads[a], radius, spec.walkway) for a in arms}
    return Intersection(roads, connectors, lights, radius, stop, crossings)


def _polar(r: float, h: float) -> tuple[float, float]:
    return (r * np.cos(h), r * np.sin(h))


def _mouth(road: RoadLanes) -> np.ndarray:
    """The two road edge points where an arm meets the intersection."""
    p, h = road.ref[0, :2], road.ref[0, 2]
    n = np.array([-np.sin(h), np.cos(h)])
    return np.stack([p - n * road.half_width_right, p + n * road.half_width_left])


def _stop_line(road: RoadLanes, dist: float) -> np.ndarray:
    """Stop line [2, 2] across the entering (backward) lanes of an arm, `dist` from the centre."""
    h = road.ref[0, 2]
    u, n = np.array([np.cos(h), np.sin(h)]), np.array([-np.sin(h), np.cos(h)])
    p = u * dist
    return np.stack([p, p + n * (road.half_width_left - 0.0)])


def _crosswalk(road: RoadLanes, radius: float):
    h = road.ref[0, 2]
    u, n = np.array([np.cos(h), np.sin(h)]), np.array([-np.sin(h), np.cos(h)])
    a, c = radius + 0.5, radius + 0.5 + CROSSWALK_WIDTH_M
    r, l = road.half_width_right, road.half_width_left
    return shapely.Polygon([u * a - n * r, u * c - n * r, u * c + n * l, u * a + n * l])


def _crossing(road: RoadLanes, radius: float, walkway: float) -> np.ndarray:
    """Line [2, 2] along the middle of an arm's crosswalk, from walkway centre to walkway centre."""
    h = road.ref[0, 2]
    u, n = np.array([np.cos(h), np.sin(h)]), np.array([-np.sin(h), np.cos(h)])
    mid = u * (radius + 0.5 + CROSSWALK_WIDTH_M / 2)
    return np.stack([mid - n * (road.half_width_right + walkway / 2), mid + n * (road.half_width_left + walkway / 2)])


def _connect(b: MapBuilder, src: RoadLanes, dst: RoadLanes, turn: str, spec: RoadSpec,
             light: int | None) -> list[tuple[int, int, int]]:
    """Connector lanes for one movement; speed limits fall with curvature (lateral comfort)."""
    n_in, n_out = len(src.backward), len(dst.forward)
    if turn == "straight":
        pairs = [(i, i) for i in range(min(n_in, n_out))]
    elif turn == "right":
        pairs = [(n_in - 1, n_out - 1)]
    else:
        pairs = [(0, 0)]
    out = []
    rid = b.new_road_id()
    for i, j in pairs:
        lin, lout = b.lanes[src.backward[i]], b.lanes[dst.forward[j]]
        p0, p3 = lin.centerline[-1], lout.centerline[0]
        h0 = np.arctan2(*(lin.centerline[-1] - lin.centerline[-2])[::-1])
        h3 = np.arctan2(*(lout.centerline[1] - lout.centerline[0])[::-1])
        line = bezier(p0, h0, p3, h3, k=0.55 if turn == "straight" else 0.4)
        c = b.add_lane(line, width=spec.lane_width, speed_limit=spec.speed_limit, road_id=rid,
                       in_intersection=True, light_id=light)
        b.connect(lin.id, c)
        b.connect(c, lout.id)
        out.append((lin.id, c, lout.id))
    return out
