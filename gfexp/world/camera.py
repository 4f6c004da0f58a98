"""Three pinhole cameras (l0, f0, r0) rendered by per-pixel ray casting, with depth.

Conventions (all exact, so `lidar2img` and the renderer agree to floating-point precision):

- Camera frame: OpenCV (x right, y down, z forward). A view's forward axis has azimuth `yaw_deg`
  (counter-clockwise from ego +x) and elevation `-pitch_deg` (pitch > 0 looks down).
- Intrinsics: square pixels, fx = fy = (W / 2) / tan(hfov / 2), principal point (W / 2, H / 2).
- Pixel (row r, column c) covers u in [c, c + 1), v in [r, r + 1); the renderer casts one ray
  through its centre (c + 0.5, r + 0.5). A point projected to (u, v) is drawn in pixel
  (floor(v), floor(u)).
- `lidar2img` [V, 4, 4] = K4 @ ego2cam maps an ego-frame homogeneous point to (u d, v d, d, 1),
  d being the depth along the camera's z axis; the renderer's `depth` is that same d.

Rendering: each pixel ray meets the ground plane z = 0 at a point that depends only on the rig, so
the ground is a gather from a per-sample surface-class texture (`raster.surface_texture`) at
precomputed cells; box prisms are intersected with the slab test on (pixel, box) pairs limited to
each box's projected bounding rectangle, the nearest hit wins (depth buffer), and faces are shaded
by their normal (Lambert with ambient). Distance fog blends far ground into the sky colour.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from pydantic import Field, model_validator

from gfexp.configbase import Strict, cite
from gfexp.data.contract import VIEWS, Grid
from gfexp.data.records import AgentType, box_corners
from gfexp.errors import UserError
from gfexp.world.lidar import face_normals, ray_box_hits
from gfexp.data.raster import expand_rects

# Surface colours in raster.SURFACES order: offroad, road, walkway, crosswalk, marking.
SURFACE_RGB = np.array([[0.36, 0.50, 0.30], [0.30, 0.30, 0.32], [0.62, 0.60, 0.56],
                        [0.78, 0.78, 0.76], [0.95, 0.95, 0.90]])
BOX_RGB = {AgentType.VEHICLE: (0.20, 0.35, 0.85), AgentType.PEDESTRIAN: (0.90, 0.25, 0.20),
           AgentType.STATIC: (0.95, 0.60, 0.10)}
SURFACE_RGB32 = np.ascontiguousarray(SURFACE_RGB.T, dtype=np.float32)  # [3, classes]
SKY_RGB = np.array([0.70, 0.80, 0.95])
# Light from behind-left and above (ego frame), so faces turned to the ego are lit and the side
# and top faces of a box get distinct shades.
SUN_DIR = np.array([-0.5, 0.3, 0.8]) / np.linalg.norm([-0.5, 0.3, 0.8])
AMBIENT = 0.45  # shade = AMBIENT + (1 - AMBIENT) * max(0, n . SUN_DIR)


class CameraView(Strict):
    """One pinhole camera on the ego (mount in the ego frame, metres and degrees)."""

    name: str = Field(json_schema_extra=cite("NAVSIM: the TransFuser views l0, f0, r0 (cam_l0, cam_f0, cam_r0)"))
    yaw_deg: float = Field(json_schema_extra=cite(
        "gfexp guess: NAVSIM-like rig, side views at +-55 deg overlapping the front view by 15 deg each"))
    pitch_deg: float = Field(0.0, json_schema_extra=cite("gfexp guess: level optical axes"))
    x_m: float = Field(1.5, json_schema_extra=cite("gfexp guess: roof-front mount, ahead of the rear axle"))
    y_m: float = Field(0.0, json_schema_extra=cite("gfexp guess: on the centre line"))
    z_m: float = Field(1.8, json_schema_extra=cite(
        "gfexp guess: height above the ground (above car roofs, so their tops show)"))
    hfov_deg: float = Field(70.0, json_schema_extra=cite("gfexp guess: horizontal field of view"))


def _default_views() -> tuple[CameraView, ...]:
    # A gfexp guess, NAVSIM-like: side views at +-55 deg overlap the front view by 15 deg each.
    return (CameraView(name="l0", yaw_deg=55.0), CameraView(name="f0", yaw_deg=0.0),
            CameraView(name="r0", yaw_deg=-55.0))


class CameraRig(Strict):
    """The camera rig and the renderer's ground texture settings."""

    views: tuple[CameraView, ...] = Field(_default_views(), json_schema_extra=cite(
        "gfexp guess: NAVSIM-like rig l0 | f0 | r0, side views at +-55 deg"))
    texture_cell_m: float | None = Field(None, json_schema_extra=cite(
        "gfexp: ground texture cell; None takes half the preset's BEV cell"))
    texture_range_m: float = Field(48.0, json_schema_extra=cite(
        "gfexp guess: the texture covers y in [-R, R], x in [-behind, R]"))
    texture_behind_m: float = Field(8.0, json_schema_extra=cite("gfexp guess: texture extent behind the ego"))
    fog_distance_m: float = Field(80.0, json_schema_extra=cite(
        "gfexp guess: ground colour fades as 1 - exp(-depth / this)"))

    @model_validator(mode="after")
    def _check(self) -> "CameraRig":
        names = tuple(v.name for v in self.views)
        if names != VIEWS:
            raise UserError("camera views must be l0, f0, r0 in this order", key="cameras.views",
                            value=names, allowed=[VIEWS])
        for k, v in enumerate(self.views):
            if not 1.0 <= v.hfov_deg <= 170.0:
                raise UserError("must be in [1, 170]", key=f"cameras.views.{k}.hfov_deg", value=v.hfov_deg)
            if v.z_m <= 0:
                raise UserError("cameras must sit above the ground (> 0)", key=f"cameras.views.{k}.z_m",
                                value=v.z_m)
            if not -89.0 <= v.pitch_deg <= 89.0:
                raise UserError("must be in [-89, 89]", key=f"cameras.views.{k}.pitch_deg", value=v.pitch_deg)
        for key in ("texture_range_m", "fog_distance_m"):
            if getattr(self, key) <= 0:
                raise UserError("must be > 0", key=f"cameras.{key}", value=getattr(self, key))
        if self.texture_cell_m is not None and self.texture_cell_m <= 0:
            raise UserError("must be > 0", key="cameras.texture_cell_m", value=self.texture_cell_m)
        if self.texture_behind_m < 0:
            raise UserError("must be >= 0", key="cameras.texture_behind_m", value=self.texture_behind_m)
        return self

    def texture_grid(self, cell: float) -> Grid:
        """The ground texture grid around the ego for a texture cell of `cell` metres."""
        cell = self.texture_cell_m or cell
        r, b = self.texture_range_m, self.texture_behind_m
        return Grid(-b, -r, cell, (int(np.ceil((r + b) / cell)), int(np.ceil(2 * r / cell))))


# ---- geometry ---------------------------------------------------------------------------------


def cam_to_ego_rotation(view: CameraView) -> np.ndarray:
    """R [3, 3] whose columns are the camera's x (right), y (down), z (forward) axes in the ego frame."""
    yaw, pitch = np.deg2rad(view.yaw_deg), np.deg2rad(view.pitch_deg)
    forward = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), -np.sin(pitch)])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    down = np.cross(forward, right)
    return np.stack([right, down, forward], axis=1)


def intrinsics(view: CameraView, hw: tuple[int, int]) -> np.ndarray:
    """K [3, 3]: square pixels, principal point at the image centre."""
    h, w = hw
    f = (w / 2) / np.tan(np.deg2rad(view.hfov_deg) / 2)
    return np.array([[f, 0.0, w / 2], [0.0, f, h / 2], [0.0, 0.0, 1.0]])


def lidar2img(rig: CameraRig, hw: tuple[int, int]) -> np.ndarray:
    """Projections [V, 4, 4] float64: ego homogeneous point -> (u d, v d, d, 1)."""
    out = np.zeros((len(rig.views), 4, 4))
    for k, view in enumerate(rig.views):
        r = cam_to_ego_rotation(view)
        ego2cam = np.eye(4)
        ego2cam[:3, :3] = r.T
        ego2cam[:3, 3] = -r.T @ np.array([view.x_m, view.y_m, view.z_m])
        k4 = np.eye(4)
        k4[:3, :3] = intrinsics(view, hw)
        out[k] = k4 @ ego2cam
    return out


def project(points: np.ndarray, l2i: np.ndarray) -> np.ndarray:
    """Project ego points [N, 3] with one view's `lidar2img` [4, 4]: (u, v, depth) [N, 3]."""
    q = np.c_[points, np.ones(len(points))] @ l2i.T
    return np.stack([q[:, 0] / q[:, 2], q[:, 1] / q[:, 2], q[:, 2]], axis=1)


@dataclass(frozen=True)
class _RigRays:
    """What depends only on the rig and image size: rays, ground depth, texture cells, fog."""

    origins: np.ndarray  # [V, 3]
    dirs: np.ndarray  # [V*H*W, 3] depth-normalised (camera-z component 1), so t is the depth
    ground_depth: np.ndarray  # [V*H*W] depth of the ground hit, inf for rays at or above the horizon
    texel: np.ndarray  # [V*H*W] flat texture cell of the ground hit; nx * ny (one past) outside
    clear: np.ndarray  # [V*H*W] float32 1 - fog weight of the ground hit (0 for sky)
    haze: np.ndarray  # [3, V*H*W] float32 fog weight x sky colour
    l2i: np.ndarray  # [V, 4, 4]


@lru_cache(maxsize=8)
def rig_rays(rig: CameraRig, hw: tuple[int, int], grid: Grid) -> _RigRays:
    """Per-pixel rays of the rig and everything about their ground hits (cached: the ground is
    the plane z = 0 in the ego frame, so it only depends on the rig, the image size and the grid)."""
    h, w = hw
    v, u = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")  # pixel centres
    dirs, origins = [], []
    for view in rig.views:
        k = intrinsics(view, hw)
        cam = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)], axis=-1)
        dirs.append(cam.reshape(-1, 3) @ cam_to_ego_rotation(view).T)
        origins.append(np.array([view.x_m, view.y_m, view.z_m]))
    dirs, origins = np.concatenate(dirs), np.stack(origins)
    start = np.repeat(origins, h * w, axis=0)
    down = dirs[:, 2] < 0
    depth = np.full(len(dirs), np.inf)
    depth[down] = start[down, 2] / -dirs[down, 2]  # ray meets z = 0
    ground = start[:, :2] + np.where(down, depth, 0.0)[:, None] * dirs[:, :2]
    i, j, inside = grid.index(ground)
    texel = np.where(inside & down, i * grid.shape[1] + j, grid.shape[0] * grid.shape[1])
    fog = 1 - np.exp(-depth / rig.fog_distance_m)  # 1 for the sky
    clear = (1 - fog).astype(np.float32)
    haze = (SKY_RGB[:, None] * fog).astype(np.float32)
    l2i = lidar2img(rig, hw)
    for a in (origins, dirs, depth, texel, clear, haze, l2i):
        a.setflags(write=False)
    return _RigRays(origins, dirs, depth, texel, clear, haze, l2i)


# ---- rendering --------------------------------------------------------------------------------


_BOX_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4],
                       [0, 4], [1, 5], [2, 6], [3, 7]])  # corners: 4 bottom, then 4 top
_NEAR = 0.05  # m: boxes are clipped at this depth before their rectangle is taken


def _box_rects(boxes: np.ndarray, l2i: np.ndarray, hw: tuple[int, int]) -> tuple[np.ndarray, ...]:
    """Pixel rectangles [V*N] (r0, r1, c0, c1), view-major, bounding each box's projection.

    Boxes entirely outside one plane of a view's frustum get an empty rectangle; a box crossing
    the near plane is clipped there first (its edges are cut at depth _NEAR), so only its visible
    part bounds the rectangle.
    """
    h, w = hw
    n = len(boxes)
    foot = box_corners(boxes[:, :5])  # [N, 4, 2]
    z = np.concatenate([np.zeros((n, 4)), np.repeat(boxes[:, 5:6], 4, axis=1)], axis=1)
    corners = np.concatenate([np.tile(foot, (1, 2, 1)), z[..., None], np.ones((n, 8, 1))], axis=-1)
    q = np.einsum("nkj,vij->vnki", corners, l2i)  # [V, N, 8, 4]: (u d, v d, d, 1)
    ud, vd, d = q[..., 0], q[..., 1], q[..., 2]
    outside = ((ud < 0).all(-1) | (ud > w * d).all(-1) | (vd < 0).all(-1) | (vd > h * d).all(-1)
               | (d < _NEAR).all(-1))
    # Near-plane clipping: the visible part is the hull of front corners and edge cuts at _NEAR.
    qa, qb = q[..., _BOX_EDGES[:, 0], :], q[..., _BOX_EDGES[:, 1], :]
    da, db = qa[..., 2], qb[..., 2]
    cross = (da - _NEAR) * (db - _NEAR) < 0
    f = np.where(cross, (_NEAR - da) / np.where(cross, db - da, 1.0), 0.0)
    cut = qa + f[..., None] * (qb - qa)
    pts = np.concatenate([q, cut], axis=-2)  # [V, N, 20, 4]
    ok = np.concatenate([d >= _NEAR, cross], axis=-1)
    depth = np.where(ok, np.maximum(pts[..., 2], _NEAR), 1.0)
    u = pts[..., 0] / depth
    v = pts[..., 1] / depth
    big = 1e9
    r0 = np.floor(np.clip(np.where(ok, v, big).min(-1), -1, h + 1))
    r1 = np.floor(np.clip(np.where(ok, v, -big).max(-1), -1, h + 1)) + 1
    c0 = np.floor(np.clip(np.where(ok, u, big).min(-1), -1, w + 1))
    c1 = np.floor(np.clip(np.where(ok, u, -big).max(-1), -1, w + 1)) + 1
    r0, r1 = np.clip(r0, 0, h), np.where(outside, 0, np.clip(r1, 0, h))
    c0, c1 = np.clip(c0, 0, w), np.clip(c1, 0, w)
    return tuple(a.reshape(-1).astype(np.int64) for a in (r0, r1, c0, c1))


def render_cameras(texture: np.ndarray, grid: Grid, boxes: np.ndarray, box_types: np.ndarray,
                   rig: CameraRig, hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Render the three views.

    Args:
        texture: [nx, ny] ground surface classes (raster.SURFACES order) on `grid`, ego frame.
        grid: the texture grid (`rig.texture_grid(cell)`).
        boxes: [N, 6] (x, y, heading, length, width, height) prisms, ego frame.
        box_types: [N] AgentType, choosing each box's colour.
        rig: camera rig; hw: (H, W) image size.

    Returns:
        rgb [V, 3, H, W] float32 in [0, 1], depth [V, H, W] float32 (camera z; inf for sky).
    """
    h, w = hw
    v = len(rig.views)
    rays = rig_rays(rig, tuple(hw), grid)
    # Ground and sky: a gather of each pixel's texture cell (the last, appended cell is off-road).
    surf = np.append(texture.reshape(-1), 0)[rays.texel]
    rgb = np.empty((v, 3, h * w), dtype=np.float32)
    for ch in range(3):
        rgb[:, ch] = (SURFACE_RGB32[ch][surf] * rays.clear + rays.haze[ch]).reshape(v, h * w)
    depth = rays.ground_depth.copy()
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 6)
    if len(boxes):
        _draw_boxes(rgb, depth, rays, boxes, np.asarray(box_types), hw, rig.fog_distance_m)
    return rgb.reshape(v, 3, h, w), depth.reshape(v, h, w).astype(np.float32)


def _draw_boxes(rgb, depth, rays: _RigRays, boxes, box_types, hw, fog_distance) -> None:
    """Depth-tested box faces into rgb [V, 3, H*W] and depth [V*H*W], in place."""
    h, w = hw
    n = len(boxes)
    r0, r1, c0, c1 = _box_rects(boxes, rays.l2i, hw)
    pair, row, col = expand_rects(r0, r1, c0, c1)
    if pair.size == 0:
        return
    view, box = pair // n, pair % n
    pix = view * (h * w) + row * w + col
    t, face = ray_box_hits(rays.origins[view], rays.dirs[pix], boxes[box])
    # Depth buffer: per pixel the nearest hit wins (minimum over its pairs, ground included).
    np.minimum.at(depth, pix, t)
    win = t == depth[pix]
    pix, t, face, box = pix[win], t[win], face[win], box[win]
    palette = np.array([BOX_RGB[AgentType(int(k))] for k in box_types]).reshape(-1, 3)
    shade = AMBIENT + (1 - AMBIENT) * np.maximum(face_normals(boxes[box], face) @ SUN_DIR, 0)
    fog = (1 - np.exp(-t / fog_distance))[:, None]
    colour = palette[box] * shade[:, None] * (1 - fog) + SKY_RGB * fog
    rgb[pix // (h * w), :, pix % (h * w)] = colour
    depth[pix] = t
