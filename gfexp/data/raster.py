"""BEV rasters: polygon and polyline painting on metric grids, the semantic BEV target, the
camera ground texture.

A `Grid` maps array index (i, j) to the metric cell centre
(x0 + (i + 0.5) * cell, y0 + (j + 0.5) * cell): axis 0 is x, axis 1 is y, both increasing with the
index. A cell is painted when its *centre* lies inside a polygon (nonzero winding, so overlapping
polygons of one class add up instead of cancelling) or inside a polyline's band: each segment
widened to a rectangle of the line's width with square caps (half a cell at least, so thin lines
stay connected on coarse grids).

Polygons are filled by a vectorised scanline: every edge deposits its winding sign (+1 / -1) at
the first cell whose centre lies past its crossing of each row; a cumulative sum along axis 1 then
gives every cell centre's winding number. The cost is O(edge-row crossings + cells), with one
handful of numpy calls per class, whatever the number of polygons or segments.

Semantic BEV (`semantic_bev`): rows index x from 0 to 32 m forward, columns index y from -32 m
(column 0, right of the ego) to +32 m (last column, left). Both axes increase with the index, as in
the LiDAR histogram, so `bev_semantic` coincides cell for cell with the x >= 0 half of a LiDAR grid
of the same cell size (`lidar_bev[0, G // 2:, :]` at the paper preset).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from gfexp.data.contract import BEV_CLASSES, Grid
from gfexp.data.records import box_corners

CLASS = {name: i for i, name in enumerate(BEV_CLASSES)}
CENTERLINE_WIDTH_M = 0.5  # NAVSIM draws centrelines 2 px wide at 0.25 m/px


def expand_ranges(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flatten integer ranges [lo_k, hi_k) into (owner k, value) pairs, vectorised.

    Args:
        lo, hi: [K] int arrays; empty ranges (hi <= lo) contribute nothing.

    Returns:
        owner [P] index into K, value [P] with lo[owner] <= value < hi[owner].
    """
    n = np.maximum(hi - lo, 0)
    owner = np.repeat(np.arange(len(n)), n)
    start = np.cumsum(n) - n
    value = np.arange(owner.size) - np.repeat(start - lo, n)
    return owner, value


def expand_rects(r0, r1, c0, c1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flatten rectangles [r0, r1) x [c0, c1) into (owner, row, col) triples, vectorised."""
    w = np.maximum(c1 - c0, 0)
    owner, flat = expand_ranges(np.zeros_like(r0), np.maximum(r1 - r0, 0) * w)
    wo = w[owner]
    return owner, r0[owner] + flat // np.maximum(wo, 1), c0[owner] + flat % np.maximum(wo, 1)


# ---- polygons ---------------------------------------------------------------------------------


def polygon_edges(geoms: list[BaseGeometry]) -> tuple[np.ndarray, np.ndarray]:
    """Edges (start [E, 2], end [E, 2]) of the rings of polygons, exteriors counter-clockwise and
    holes clockwise, so that nonzero winding treats holes and overlaps correctly."""
    parts = shapely.get_parts(np.asarray(geoms, dtype=object))
    parts = parts[shapely.get_type_id(parts) == 3]  # polygons only (clipping can leave lines)
    if parts.size == 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    parts = _orient(parts)
    rings = shapely.get_rings(parts)
    coords, ring = shapely.get_coordinates(rings, return_index=True)
    same = ring[1:] == ring[:-1]
    return coords[:-1][same], coords[1:][same]


def _orient(parts: np.ndarray) -> np.ndarray:
    if hasattr(shapely, "orient_polygons"):  # shapely >= 2.1
        return shapely.orient_polygons(parts)
    from shapely.geometry.polygon import orient

    return np.array([orient(p, 1.0) for p in parts], dtype=object)


def box_edges(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edges of boxes [N, >=5] (x, y, heading, length, width): all share one orientation."""
    c = box_corners(boxes[:, :5])
    return c.reshape(-1, 2), np.roll(c, -1, axis=1).reshape(-1, 2)


def winding_mask(grid: Grid, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Cells [nx, ny] whose centre has a nonzero winding number w.r.t. the edges (start -> end)."""
    nx, ny = grid.shape
    if len(start) == 0:
        return np.zeros((nx, ny), dtype=bool)
    a0, a1 = (start[:, 0] - grid.x0) / grid.cell - 0.5, (end[:, 0] - grid.x0) / grid.cell - 0.5
    b0, b1 = (start[:, 1] - grid.y0) / grid.cell - 0.5, (end[:, 1] - grid.y0) / grid.cell - 0.5
    # Row i (centre at a = i in these units) is crossed by an edge when min(a) <= i < max(a).
    lo = np.clip(np.ceil(np.minimum(a0, a1)), 0, nx).astype(np.int64)
    hi = np.clip(np.ceil(np.maximum(a0, a1)), 0, nx).astype(np.int64)
    edge, row = expand_ranges(lo, hi)
    da = a1[edge] - a0[edge]
    b = b0[edge] + (row - a0[edge]) * (b1[edge] - b0[edge]) / da
    col = np.clip(np.ceil(b), 0, ny).astype(np.int64)  # first column centred at or past the crossing
    sign = np.sign(da)
    acc = np.bincount(row * (ny + 1) + col, weights=sign, minlength=nx * (ny + 1))
    return np.cumsum(acc.reshape(nx, ny + 1), axis=1)[:, :ny] != 0


def fill_polygons(out: np.ndarray, grid: Grid, geoms: list[BaseGeometry], value: int) -> None:
    """Paint `value` into `out` [nx, ny] where cell centres lie inside any of `geoms`."""
    if len(geoms):
        out[winding_mask(grid, *polygon_edges(geoms))] = value


def fill_boxes(out: np.ndarray, grid: Grid, boxes: np.ndarray, value: int) -> None:
    """Paint `value` where cell centres lie inside any box [N, >=5], and in the cell holding each
    box's centre, so that a box smaller than a cell (a pedestrian at the tiny preset) stays visible."""
    if len(boxes):
        out[winding_mask(grid, *box_edges(boxes))] = value
        i, j, inside = grid.index(boxes[:, :2])
        out[i[inside], j[inside]] = value


# ---- polylines --------------------------------------------------------------------------------


def segments(lines: list[np.ndarray]) -> np.ndarray:
    """The segments [S, 2, 2] (start, end) of polylines [K, 2]."""
    if not lines:
        return np.zeros((0, 2, 2))
    return np.concatenate([np.stack([ln[:-1], ln[1:]], axis=1) for ln in lines])


def polyline_mask(grid: Grid, seg: np.ndarray, half_width: float) -> np.ndarray:
    """Cells [nx, ny] whose centre lies within `half_width` of any segment [S, 2, 2] (`segments`),
    each segment widened into a rectangle with square caps (it reaches `half_width` past both
    ends, so consecutive segments of a polyline join without gaps).

    The half width is raised to half a cell, so that a line drawn on a coarse grid stays connected.
    The rectangles are filled together by the winding scanline.
    """
    r = max(half_width, grid.cell / 2)
    lo, hi = seg.min(axis=1), seg.max(axis=1)  # keep segments whose band can reach the grid
    x1, y1 = grid.x0 + grid.shape[0] * grid.cell, grid.y0 + grid.shape[1] * grid.cell
    near = (hi[:, 0] >= grid.x0 - r) & (lo[:, 0] <= x1 + r) & (hi[:, 1] >= grid.y0 - r) & (lo[:, 1] <= y1 + r)
    p, q = seg[near, 0], seg[near, 1]
    length = np.linalg.norm(q - p, axis=1, keepdims=True)
    ok = length[:, 0] > 0
    u = (q[ok] - p[ok]) / length[ok] * r  # along the segment, length r
    n = np.stack([-u[:, 1], u[:, 0]], axis=1)  # to its left, length r
    a, b = p[ok] - u, q[ok] + u
    corners = np.stack([a + n, b + n, b - n, a - n], axis=1)  # [S, 4, 2], one orientation for all
    return winding_mask(grid, corners.reshape(-1, 2), np.roll(corners, -1, axis=1).reshape(-1, 2))


# ---- the semantic BEV target ------------------------------------------------------------------


@dataclass
class EgoScene:
    """The map and boxes around the ego at t = 0, in the ego frame, split by what draws them.

    Attributes:
        drivable, walkways, crosswalks: polygons clipped to the region of interest.
        centerlines: segments [S, 2, 2] of lane centrelines (lanes and intersection connectors).
        boundaries: segments [S, 2, 2] of lane edges outside intersections (painted markings).
        boxes: [N, 6] (x, y, heading, length, width, height) box centres.
        box_types: [N] AgentType.
    """

    drivable: list[BaseGeometry]
    walkways: list[BaseGeometry]
    crosswalks: list[BaseGeometry]
    centerlines: np.ndarray
    boundaries: np.ndarray
    boxes: np.ndarray
    box_types: np.ndarray


def semantic_bev(scene: EgoScene, grid: Grid, box_class: dict[int, int],
                 centerline_width: float = CENTERLINE_WIDTH_M) -> np.ndarray:
    """The semantic BEV target [nx, ny] int64, classes drawn 1 -> 6, later over earlier.

    Args:
        scene: ego-frame map and boxes.
        grid: the target grid (`bev_grid(preset)`).
        box_class: AgentType -> BEV class index (4 static, 5 vehicle, 6 pedestrian).
        centerline_width: metric width of centrelines (0.5 m = 2 px at 0.25 m cells).
    """
    out = np.zeros(grid.shape, dtype=np.int64)
    fill_polygons(out, grid, scene.drivable, CLASS["road"])
    fill_polygons(out, grid, scene.walkways, CLASS["walkway"])
    out[polyline_mask(grid, scene.centerlines, centerline_width / 2)] = CLASS["centerline"]
    classes = np.array([box_class[int(t)] for t in scene.box_types], dtype=np.int64)
    for cls in sorted(set(box_class.values())):  # 4, 5, 6: painting order is the class order
        fill_boxes(out, grid, scene.boxes[classes == cls], cls)
    return out


# ---- the camera ground texture ----------------------------------------------------------------

SURFACES = ("offroad", "road", "walkway", "crosswalk", "marking")  # texture class indices
MARKING_WIDTH_M = 0.15


def surface_texture(scene: EgoScene, grid: Grid, marking_width: float = MARKING_WIDTH_M) -> np.ndarray:
    """Ground surface classes [nx, ny] uint8 (SURFACES order) for the camera renderer."""
    out = np.zeros(grid.shape, dtype=np.uint8)
    fill_polygons(out, grid, scene.drivable, SURFACES.index("road"))
    fill_polygons(out, grid, scene.walkways, SURFACES.index("walkway"))
    fill_polygons(out, grid, scene.crosswalks, SURFACES.index("crosswalk"))
    out[polyline_mask(grid, scene.boundaries, marking_width / 2)] = SURFACES.index("marking")
    return out
