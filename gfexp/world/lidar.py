"""A spinning LiDAR: rays cast against the flat ground (z = 0) and box prisms, with range noise and
dropout, and the NAVSIM TransFuser BEV histogram of its points.

Frames: everything is in the current ego frame (rear axle on the ground, x forward, y left, z up).
Box prisms are [N, 6] rows (x, y, heading, length, width, height): a footprint box centred at
(x, y) extruded from z = 0 to z = height.

The ray-box test is the slab method in each box's own frame, vectorised over (ray, box) *pairs*:
only rays whose azimuth falls within a box's angular extent are paired with it, so the cost grows
with what the boxes cover, not with rays x boxes. The camera renderer reuses `ray_box_hits`.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from pydantic import Field, model_validator

from gfexp.configbase import Strict, cite
from gfexp.data.contract import LIDAR_HIST_MAX, LIDAR_RANGE_M, LIDAR_SPLIT_HEIGHT_M, Preset
from gfexp.errors import UserError
from gfexp.data.raster import expand_rects
from gfexp.data.records import PACIFICA, box_corners, wrap_angle


class LidarConfig(Strict):
    """LiDAR model. `beams` / `azimuth_steps` left at None take the preset's values (`resolved`)."""

    beams: int | None = Field(None, json_schema_extra=cite(
        "gfexp: rings; None takes the preset's (32 paper, 16 tiny), sized for the TransFuser histogram"))
    azimuth_steps: int | None = Field(None, json_schema_extra=cite(
        "gfexp: rays per ring; None takes the preset's"))
    fov_up_deg: float = Field(3.0, json_schema_extra=cite(
        "gfexp guess: highest ring elevation, Pandar-like (up rings would see no box)"))
    fov_down_deg: float = Field(-25.0, json_schema_extra=cite("gfexp guess: lowest ring elevation, Pandar-like"))
    max_range_m: float = Field(80.0, json_schema_extra=cite("gfexp guess: no return beyond this range"))
    mount_x_m: float = Field(PACIFICA.rear_axle_to_center, json_schema_extra=cite(
        "gfexp guess: roof centre, ahead of the rear axle by nuPlan's Pacifica rear_axle_to_center"))
    mount_y_m: float = Field(0.0, json_schema_extra=cite("gfexp guess: on the centre line"))
    mount_height_m: float = Field(1.9, json_schema_extra=cite("gfexp guess: above the ground, on the roof"))
    range_noise_m: float = Field(0.02, json_schema_extra=cite("gfexp guess: Gaussian range noise std"))
    dropout: float = Field(0.05, json_schema_extra=cite("gfexp guess: probability that a return is lost"))

    @model_validator(mode="after")
    def _check(self) -> "LidarConfig":
        for key in ("beams", "azimuth_steps"):
            v = getattr(self, key)
            if v is not None and v < 1:
                raise UserError("must be a positive integer", key=f"lidar.{key}", value=v)
        if not -90.0 <= self.fov_down_deg < self.fov_up_deg <= 90.0:
            raise UserError("need -90 <= fov_down_deg < fov_up_deg <= 90", key="lidar.fov_up_deg",
                            value=(self.fov_down_deg, self.fov_up_deg))
        if self.max_range_m <= 0:
            raise UserError("must be > 0", key="lidar.max_range_m", value=self.max_range_m)
        if self.mount_height_m <= 0:
            raise UserError("the LiDAR must sit above the ground (> 0)", key="lidar.mount_height_m",
                            value=self.mount_height_m)
        if self.range_noise_m < 0:
            raise UserError("must be >= 0", key="lidar.range_noise_m", value=self.range_noise_m)
        if not 0.0 <= self.dropout < 1.0:
            raise UserError("must be in [0, 1)", key="lidar.dropout", value=self.dropout)
        return self

    def resolved(self, preset: Preset) -> "LidarConfig":
        """This config with beams / azimuth steps filled from `preset` where left at None."""
        return self.model_copy(update={
            "beams": self.beams or preset.lidar_beams,
            "azimuth_steps": self.azimuth_steps or preset.lidar_azimuth_steps,
        })

    @property
    def origin(self) -> np.ndarray:
        return np.array([self.mount_x_m, self.mount_y_m, self.mount_height_m])


# ---- ray-box intersection ---------------------------------------------------------------------


def ray_box_hits(origins: np.ndarray, dirs: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Slab intersection of rays with box prisms, one ray per box (pairs).

    Args:
        origins: [P, 3] ray origins (outside the boxes); a single [3] origin broadcasts.
        dirs: [P, 3] ray directions (any length: t is in units of |dir|).
        boxes: [P, 6] (x, y, heading, length, width, height) prisms on the ground.

    Returns:
        t [P]: ray parameter of the entry point (inf where the ray misses or starts inside),
        face [P] int8: entry face, 0/1 the box's +x/-x side (front/rear), 2/3 its +y/-y side
        (left/right), 4 the top, 5 the bottom (see `face_normals`).
    """
    origins = np.broadcast_to(origins, dirs.shape)
    c, s = np.cos(boxes[:, 2]), np.sin(boxes[:, 2])
    rx, ry = origins[:, 0] - boxes[:, 0], origins[:, 1] - boxes[:, 1]
    hz = boxes[:, 5] / 2
    with np.errstate(divide="ignore", invalid="ignore"):  # rays parallel to a slab: +-inf (or nan: miss)
        # Box frame: x along the heading, y to its left, z up from the prism's mid-height.
        dx = c * dirs[:, 0] + s * dirs[:, 1]
        dy = -s * dirs[:, 0] + c * dirs[:, 1]
        ax, bx = _slab(c * rx + s * ry, dx, boxes[:, 3] / 2)
        ay, by = _slab(-s * rx + c * ry, dy, boxes[:, 4] / 2)
        az, bz = _slab(origins[:, 2] - hz, dirs[:, 2], hz)
    near = np.maximum(np.maximum(ax, ay), az)
    far = np.minimum(np.minimum(bx, by), bz)
    hit = (near <= far) & (near > 0)
    # The entry face is the slab entered last; the ray enters a slab from the side it comes from.
    face = np.where(near == ax, np.where(dx < 0, 0, 1), np.where(near == ay, np.where(dy < 0, 2, 3),
                                                                 np.where(dirs[:, 2] < 0, 4, 5)))
    return np.where(hit, near, np.inf), face.astype(np.int8)


def _slab(o: np.ndarray, d: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Entry and exit parameters of a ray (origin o, direction d, one axis) through [-half, half]."""
    inv = 1.0 / d
    t1, t2 = (-half - o) * inv, (half - o) * inv
    return np.minimum(t1, t2), np.maximum(t1, t2)


def face_normals(boxes: np.ndarray, face: np.ndarray) -> np.ndarray:
    """Outward unit normals [P, 3] (ego frame) of faces [P] (`ray_box_hits` codes) of boxes [P, 6]."""
    c, s = np.cos(boxes[:, 2]), np.sin(boxes[:, 2])
    sign = np.where(face % 2 == 0, 1.0, -1.0)
    side_x, side_y = face < 2, (face >= 2) & (face < 4)
    normal = np.zeros((len(face), 3))
    normal[:, 0] = np.where(side_x, c, np.where(side_y, -s, 0.0)) * sign
    normal[:, 1] = np.where(side_x, s, np.where(side_y, c, 0.0)) * sign
    normal[:, 2] = np.where(face >= 4, sign, 0.0)
    return normal


def azimuth_extent(origin: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth interval [lo, hi] (rad, lo may be < -pi) of box footprints seen from `origin`."""
    corners = box_corners(boxes[:, :5]) - origin[:2]  # [N, 4, 2]
    centre = np.arctan2(boxes[:, 1] - origin[1], boxes[:, 0] - origin[0])
    rel = wrap_angle(np.arctan2(corners[..., 1], corners[..., 0]) - centre[:, None])
    return centre + rel.min(axis=1), centre + rel.max(axis=1)


# ---- the scan ---------------------------------------------------------------------------------


@lru_cache(maxsize=8)
def beam_directions(config: LidarConfig) -> tuple[np.ndarray, np.ndarray]:
    """Unit ray directions [beams * steps, 3] (ring-major, azimuth j * 2 pi / steps from +x,
    counter-clockwise) and their ground ranges [beams * steps] (inf for rays that never reach it)."""
    elev = np.deg2rad(np.linspace(config.fov_down_deg, config.fov_up_deg, config.beams))
    azim = np.arange(config.azimuth_steps) * (2 * np.pi / config.azimuth_steps)
    e, a = np.meshgrid(elev, azim, indexing="ij")
    dirs = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)
    with np.errstate(divide="ignore"):
        ground = np.where(dirs[:, 2] < 0, config.mount_height_m / -dirs[:, 2], np.inf)
    dirs.setflags(write=False)
    ground.setflags(write=False)
    return dirs, ground


def ray_ranges(boxes: np.ndarray, config: LidarConfig) -> np.ndarray:
    """Noise-free range [beams * steps] of every ray: nearest of ground and boxes (inf: nothing)."""
    dirs, ground = beam_directions(config)
    ranges = ground.copy()
    origin = config.origin
    if len(boxes):
        dist = np.linalg.norm(boxes[:, :2] - origin[:2], axis=1) - np.hypot(boxes[:, 3], boxes[:, 4]) / 2
        boxes = boxes[dist < config.max_range_m]
    if len(boxes) == 0:
        return ranges
    steps, step = config.azimuth_steps, 2 * np.pi / config.azimuth_steps
    lo, hi = azimuth_extent(origin, boxes)
    c0 = np.ceil(lo / step).astype(np.int64)
    c1 = np.minimum(np.floor(hi / step).astype(np.int64) + 1, c0 + steps)
    b0, b1 = _ring_band(boxes, config)
    box, ring, col = expand_rects(b0, b1, c0, c1)
    ray = ring * steps + col % steps
    t, _ = ray_box_hits(origin, dirs[ray], boxes[box])
    np.minimum.at(ranges, ray, t)
    return ranges


def _ring_band(boxes: np.ndarray, config: LidarConfig) -> tuple[np.ndarray, np.ndarray]:
    """Rings [b0, b1) that can reach each box, from bounds on its horizontal distance [near, far].

    A ring's ray is at height mount + d tan(e) at horizontal distance d: it must still be above
    the ground at `near` (e >= atan2(-mount, near)) and below the top somewhere, at `near` for a
    top above the mount, at `far` for one below it.
    """
    centre = np.linalg.norm(boxes[:, :2] - config.origin[:2], axis=1)
    half_diag = np.hypot(boxes[:, 3], boxes[:, 4]) / 2
    near, far = np.maximum(centre - half_diag, 0.1), centre + half_diag
    rise = boxes[:, 5] - config.mount_height_m
    lo = np.rad2deg(np.arctan2(-config.mount_height_m, near))
    hi = np.rad2deg(np.arctan2(rise, np.where(rise >= 0, near, far)))
    step = (config.fov_up_deg - config.fov_down_deg) / max(config.beams - 1, 1)
    b0 = np.floor((lo - config.fov_down_deg) / step).astype(np.int64)
    b1 = np.ceil((hi - config.fov_down_deg) / step).astype(np.int64) + 1
    return np.clip(b0, 0, config.beams), np.clip(b1, 0, config.beams)


def cast_lidar(boxes: np.ndarray, config: LidarConfig, rng: np.random.Generator) -> np.ndarray:
    """One LiDAR sweep against the ground and box prisms.

    Args:
        boxes: [N, 6] (x, y, heading, length, width, height) prisms, ego frame.
        config: a resolved config (beams and azimuth_steps set, see `LidarConfig.resolved`).
        rng: draws the range noise and the dropout, one value each per ray in a fixed order, so the
            same generator state gives the same points.

    Returns:
        points [M, 3] float64 (x, y, z) in the ego frame, rays in ring-major order.
    """
    if config.beams is None or config.azimuth_steps is None:
        raise UserError("the LiDAR config is not resolved (call .resolved(preset))", key="lidar.beams")
    dirs, _ = beam_directions(config)
    ranges = ray_ranges(np.asarray(boxes, dtype=np.float64).reshape(-1, 6), config)
    noise = rng.normal(0.0, 1.0, size=len(ranges)) * config.range_noise_m
    kept = rng.random(len(ranges)) >= config.dropout
    keep = kept & (ranges <= config.max_range_m)
    r = ranges[keep] + noise[keep]
    return config.origin + r[:, None] * dirs[keep]


def lidar_histogram(points: np.ndarray, grid: int) -> np.ndarray:
    """NAVSIM TransFuser LiDAR feature [1, grid, grid] float32 in [0, 1].

    Points with z > 0.2 m are counted in `grid` x `grid` cells over x, y in [-32, 32) m: cell
    (i, j) holds x in [-32 + i c, -32 + (i + 1) c) and y in [-32 + j c, -32 + (j + 1) c) with
    c = 64 / grid (axis 1 is x, axis 2 is y, both increasing). Counts are clipped at 5, then / 5.
    """
    cell = 2 * LIDAR_RANGE_M / grid
    p = points[points[:, 2] > LIDAR_SPLIT_HEIGHT_M]
    i = np.floor((p[:, 0] + LIDAR_RANGE_M) / cell).astype(np.int64)
    j = np.floor((p[:, 1] + LIDAR_RANGE_M) / cell).astype(np.int64)
    ok = (i >= 0) & (i < grid) & (j >= 0) & (j < grid)
    counts = np.bincount(i[ok] * grid + j[ok], minlength=grid * grid).reshape(1, grid, grid)
    return (np.minimum(counts, LIDAR_HIST_MAX) / LIDAR_HIST_MAX).astype(np.float32)
