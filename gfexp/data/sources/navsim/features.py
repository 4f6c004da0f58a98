"""NAVSIM sensors into the contract's Features, and targets from the scene record.

Camera (per view l0, f0, r0, current frame): the JPEG (OpenScene: 1920 x 1080) is cropped about
its centre to the preset's aspect ratio W / H (paper 448 / 256 = 1.75: 1890 x 1080, 15 columns off
each side; rows are cropped instead when the image is narrower than that), then resized to the
preset's H x W with PIL's bilinear filter (antialiased when shrinking), then / 255. The intrinsics
follow the same crop and scale: K' = S (K - crop offset), S = diag(W / crop_w, H / crop_h, 1), in
the continuous pixel convention of `gfexp.world.camera` (pixel (r, c) covers [c, c + 1) x [r, r + 1)).
Distortion is ignored, as TransFuser does.

lidar2img [V, 4, 4] = K4' @ inv(T_cam->lidar), T_cam->lidar = [sensor2lidar_rotation |
sensor2lidar_translation]: it maps a point of the LiDAR frame, the frame of `lidar_bev`, to
(u d, v d, d, 1). gfexp treats the LiDAR frame as the ego frame, as TransFuser does with its
LiDAR histogram (not verified here, docs/navsim.md: the lidar-to-rear-axle offset in OpenScene logs).

lidar_bev: TransFuser's `_get_lidar_feature` exactly (navsim/agents/transfuser/transfuser_features.py):
points x, y, z of the PCD, those with z < max_height_lidar (100 m) and z > lidar_split_height
(0.2 m), `np.histogramdd` of x, y over bins `linspace(-32, 32, G + 1)` (the last bin closed on the
right), counts clipped at 5, / 5; axis 1 is x, axis 2 is y. G is the preset's grid (TransFuser: 256
at 4 px/m, the paper preset).

status: driving_command one-hot (4), ego_dynamic_state[:2] (vx, vy), [2:4] (ax, ay) of the
current frame (TransFuser's status_feature).

Targets come from the scene record with the one target code every source shares (`gfexp.data.targets`,
`gfexp.data.raster`), so a NAVSIM scene and a synthetic one have one definition of trajectory,
semantic BEV and agent boxes.
"""

from __future__ import annotations

import numpy as np
import torch

from gfexp.data.contract import LIDAR_HIST_MAX, LIDAR_RANGE_M, LIDAR_SPLIT_HEIGHT_M, VIEWS, Features, Preset, \
    Targets, status_vector
from gfexp.data.records import SceneRecord

MAX_HEIGHT_LIDAR_M = 100.0  # TransfuserConfig.max_height_lidar
STITCHED_HW = (256, 1024)  # TransFuser camera_feature (H, W)
TF_CROP_ROWS = 28  # TransFuser crops 28 rows top and bottom of every view
TF_CROP_SIDE_COLS = 416  # and 416 columns each side of l0 and r0


def crop_box(image_hw: tuple[int, int], out_hw: tuple[int, int]) -> tuple[int, int, int, int]:
    """(x0, y0, w, h) of the centred crop of an image of `image_hw` to the aspect of `out_hw`."""
    ih, iw = image_hw
    oh, ow = out_hw
    if iw * oh >= ow * ih:  # too wide: crop columns
        w = int(round(ih * ow / oh))
        return (iw - w) // 2, 0, w, ih
    h = int(round(iw * oh / ow))
    return 0, (ih - h) // 2, iw, h


def resize_view(image: np.ndarray, out_hw: tuple[int, int]) -> np.ndarray:
    """uint8 [H0, W0, 3] -> float32 [3, H, W] in [0, 1]: centred crop to the aspect, bilinear resize."""
    from PIL import Image

    x0, y0, w, h = crop_box(image.shape[:2], out_hw)
    crop = Image.fromarray(np.ascontiguousarray(image[y0:y0 + h, x0:x0 + w]))
    out = np.asarray(crop.resize((out_hw[1], out_hw[0]), Image.BILINEAR), dtype=np.float32) / 255.0
    return np.ascontiguousarray(out.transpose(2, 0, 1))


def adjust_intrinsics(k: np.ndarray, image_hw: tuple[int, int], out_hw: tuple[int, int]) -> np.ndarray:
    x0, y0, w, h = crop_box(image_hw, out_hw)
    k = np.asarray(k, dtype=np.float64).copy()
    k[0, 2] -= x0
    k[1, 2] -= y0
    return np.diag([out_hw[1] / w, out_hw[0] / h, 1.0]) @ k


def lidar2img(cam: dict, image_hw: tuple[int, int], out_hw: tuple[int, int]) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = np.asarray(cam["sensor2lidar_rotation"], dtype=np.float64)
    t[:3, 3] = np.asarray(cam["sensor2lidar_translation"], dtype=np.float64).reshape(3)
    k4 = np.eye(4)
    k4[:3, :3] = adjust_intrinsics(cam["cam_intrinsic"], image_hw, out_hw)
    return k4 @ np.linalg.inv(t)


def lidar_histogram(points: np.ndarray, grid: int) -> np.ndarray:
    """TransFuser's LiDAR feature from points [6 or 3, N] (nuplan row layout): float32 [1, G, G]."""
    xyz = np.asarray(points[:3], dtype=np.float64).T
    xyz = xyz[xyz[:, 2] < MAX_HEIGHT_LIDAR_M]
    above = xyz[xyz[:, 2] > LIDAR_SPLIT_HEIGHT_M]
    bins = np.linspace(-LIDAR_RANGE_M, LIDAR_RANGE_M, grid + 1)
    hist = np.histogramdd(above[:, :2], bins=(bins, bins))[0]
    hist[hist > LIDAR_HIST_MAX] = LIDAR_HIST_MAX
    return (hist / LIDAR_HIST_MAX)[None].astype(np.float32)


def transfuser_camera(l0: np.ndarray, f0: np.ndarray, r0: np.ndarray) -> np.ndarray:
    """TransFuser's stitched camera_feature float32 [3, 256, 1024] from three uint8 views: rows
    28:-28 of each, columns 416:-416 of l0 and r0, stitched l0 | f0 | r0, resized to 1024 x 256.
    TransFuser resizes with cv2.INTER_LINEAR; gfexp uses PIL's bilinear (values differ by a few
    levels of 255 where the image has detail; not bit-exact)."""
    from PIL import Image

    rc, cc = TF_CROP_ROWS, TF_CROP_SIDE_COLS
    stitched = np.concatenate([l0[rc:-rc, cc:-cc], f0[rc:-rc], r0[rc:-rc, cc:-cc]], axis=1)
    img = Image.fromarray(np.ascontiguousarray(stitched)).resize((STITCHED_HW[1], STITCHED_HW[0]), Image.BILINEAR)
    return np.ascontiguousarray((np.asarray(img, dtype=np.float32) / 255.0).transpose(2, 0, 1))


def features(frame: dict, images: dict[str, np.ndarray], points: np.ndarray, preset: Preset) -> Features:
    """Features of the current frame: `images` view -> uint8 [H0, W0, 3], `points` [6, N]."""
    from gfexp.data.sources.navsim.formats import VIEW_CHANNEL
    from gfexp.data.sources.navsim.scenes import command_index

    hw = tuple(preset.camera_hw)
    cams = [resize_view(images[v], hw) for v in VIEWS]
    l2i = [lidar2img(frame["cams"][VIEW_CHANNEL[v]], images[v].shape[:2], hw) for v in VIEWS]
    dyn = np.asarray(frame["ego_dynamic_state"], dtype=np.float64)
    return Features(
        camera=torch.from_numpy(np.stack(cams)),
        lidar2img=torch.from_numpy(np.stack(l2i).astype(np.float32)),
        lidar_bev=torch.from_numpy(lidar_histogram(points, preset.lidar_grid)),
        status=torch.from_numpy(status_vector(command_index(frame), dyn[:2], dyn[2:4])),
        token=str(frame["token"]),
    )


def targets(record: SceneRecord, preset: Preset) -> Targets:
    """Trajectory, semantic BEV and agent boxes of the record, as every source makes them."""
    from gfexp.data.targets import build_targets

    return build_targets(record, preset)


def cache_features(cache_feat: dict, cache_targ: dict, token: str, camera: torch.Tensor,
                   lidar2img_: torch.Tensor) -> tuple[Features, Targets]:
    """Features / targets from NAVSIM's own TransFuser cache (paper preset shapes): lidar_feature,
    status_feature, trajectory, agent_states / agent_labels, bev_semantic_map. The contract's
    per-view camera cannot be recovered from the stitched camera_feature, so it comes from the JPEGs."""
    def t(x, dtype):
        return torch.as_tensor(np.asarray(x)).to(dtype)

    feats = Features(camera=camera, lidar2img=lidar2img_, lidar_bev=t(cache_feat["lidar_feature"], torch.float32),
                     status=t(cache_feat["status_feature"], torch.float32), token=token)
    targs = Targets(trajectory=t(cache_targ["trajectory"], torch.float32),
                    bev_semantic=t(cache_targ["bev_semantic_map"], torch.int64),
                    agents=t(cache_targ["agent_states"], torch.float32),
                    agents_mask=t(cache_targ["agent_labels"], torch.bool), token=token)
    return feats, targs

