"""Interactive recordings (.rrd) of samples and of what a model made of them. Open one with
`rerun file.rrd`. Each scene is one step of the `scene` timeline; the entity tree is:

    info                          TextDocument    token and scenario kind
    world                         ViewCoordinates ego frame, x forward, y left, z up (static)
    world/lidar                   Points3D        the sample's LiDAR returns (orange: above the
                                                  0.2 m split, the points the histogram counts)
    world/cameras/<view>          Transform3D     camera -> ego, decomposed from `lidar2img`
    world/cameras/<view>/image    Pinhole, Image  intrinsics from `lidar2img`, the camera image
    lidar_bev                     Image           the LiDAR histogram the model sees
    bev_map/gt, bev_map/pred      SegmentationImage  semantic BEV target / the map head's argmax
    bev/map/<layer>, bev/agents   LineStrips2D    lanes, walkways, ..., agent boxes at t = 0
    bev/plans/expert, .../chosen  LineStrips2D    the expert's and the model's trajectory
    bev/gaussians/init, /block<i> LineStrips2D    Gaussians before and after encoder block i
    bev/cascade/anchors, /stage<s> LineStrips2D   the anchor vocabulary and each stage's candidates

Both 2D spaces are drawn as `gfexp data show` draws them, forward up and left on the left: the
BEV is logged in screen metres (u, v) = (-y, -x) (rerun's 2D views put +v down, so ego (x, y)
logged as is would be a mirror image), and map images are flipped on both axes.
rerun's Ellipses2D cannot be rotated, so a Gaussian is its 1-sigma outline, a closed line strip.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import scipy.linalg

from gfexp.data.contract import BEV_CLASSES, LIDAR_SPLIT_HEIGHT_M, VIEWS, Features, Targets
from gfexp.viz.scene import MAP_LAYERS, ego_scene
from gfexp.data.records import AgentType, SceneRecord

CLASS_COLORS = [(0, 0, 0), (90, 90, 90), (200, 170, 120), (250, 250, 250), (255, 140, 0), (40, 110, 255),
                (230, 40, 60)]
AGENT_COLORS = {AgentType.VEHICLE: CLASS_COLORS[5], AgentType.PEDESTRIAN: CLASS_COLORS[6],
                AgentType.STATIC: CLASS_COLORS[4]}
EXPERT_COLOR, CHOSEN_COLOR = (0, 220, 120), (255, 220, 0)
STAGE_COLORS = [(80, 200, 255), (255, 90, 200), (170, 120, 255), (255, 160, 60)]


def open_recording(path: str | Path, name: str = "gfexp") -> rr.RecordingStream:
    """A recording stream writing to `path` (offline: nothing is spawned or served). `name` is
    rerun's application id: letters, digits, `-` and `_` (rerun rewrites anything else)."""
    stream = rr.RecordingStream(application_id=name)
    stream.save(str(path))
    return stream


def close_recording(stream: rr.RecordingStream) -> None:
    """Flush and close the file, so its footer is written before anyone reads it."""
    stream.flush()
    stream.disconnect()


def log_statics(stream: rr.RecordingStream) -> None:
    """What holds for every scene: the 3D axes and the class colours of maps and Gaussians."""
    stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    classes = rr.AnnotationContext([(i, name, CLASS_COLORS[i]) for i, name in enumerate(BEV_CLASSES)])
    for path in ("bev_map", "bev/gaussians"):
        stream.log(path, classes, static=True)


# ---- frames ----------------------------------------------------------------------------------


def bev_screen(xy: np.ndarray) -> np.ndarray:
    """Ego (x, y) [..., 2] -> screen metres (-y, -x): forward up, left on the left."""
    xy = np.asarray(xy, dtype=np.float64)
    return np.stack([-xy[..., 1], -xy[..., 0]], -1)


def map_screen(grid: np.ndarray) -> np.ndarray:
    """A BEV array with rows along +x and columns along +y, flipped so forward is up, left left."""
    return np.ascontiguousarray(np.flip(np.asarray(grid), (0, 1)))


def camera_model(l2i: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K [3, 3], camera -> ego rotation [3, 3], camera centre [3] in the ego frame) of one view's
    `lidar2img` = K4 @ ego2cam: an RQ decomposition, so the viewer shows the very projection the
    model was given rather than a second copy of the rig config."""
    m = np.asarray(l2i, dtype=np.float64)
    k, r = scipy.linalg.rq(m[:3, :3])
    signs = np.diag(np.sign(np.diag(k)))  # RQ is unique up to these signs; K's diagonal is > 0
    k, r = k @ signs, signs @ r
    t = np.linalg.solve(k, m[:3, 3])
    return k / k[2, 2], r.T, -r.T @ t


# ---- a sample --------------------------------------------------------------------------------


def log_sample(stream: rr.RecordingStream, feats: Features, targs: Targets) -> None:
    """The tensors of one sample: cameras with their pinholes, LiDAR histogram, semantic BEV, expert."""
    log_cameras(stream, feats)
    stream.log("lidar_bev", rr.Image((map_screen(feats.lidar_bev[0].numpy()) * 255).astype(np.uint8)))
    stream.log("bev_map/gt", rr.SegmentationImage(map_screen(targs.bev_semantic.numpy()).astype(np.uint8)))
    log_plan(stream, "expert", targs.trajectory.numpy(), color=EXPERT_COLOR)


def log_cameras(stream: rr.RecordingStream, feats: Features) -> None:
    h, w = feats.camera.shape[-2:]
    for v, view in enumerate(VIEWS):
        k, cam_to_ego, centre = camera_model(feats.lidar2img[v].numpy())
        stream.log(f"world/cameras/{view}", rr.Transform3D(translation=centre, mat3x3=cam_to_ego))
        stream.log(f"world/cameras/{view}/image",
                   rr.Pinhole(image_from_camera=k, resolution=[w, h], camera_xyz=rr.ViewCoordinates.RDF))
        img = (feats.camera[v].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        stream.log(f"world/cameras/{view}/image", rr.Image(img))


def log_lidar(stream: rr.RecordingStream, points: np.ndarray) -> None:
    """Ego-frame points [M, 3]; the ones the histogram counts (above the split height) in orange."""
    above = points[:, 2] > LIDAR_SPLIT_HEIGHT_M
    colors = np.where(above[:, None], [255, 140, 0], [150, 150, 150]).astype(np.uint8)
    stream.log("world/lidar", rr.Points3D(points, colors=colors, radii=0.05))


def log_info(stream: rr.RecordingStream, record: SceneRecord) -> None:
    stream.log("info", rr.TextDocument(f"token {record.token}\nscenario {record.scenario}"))


def _closed(corners: np.ndarray) -> np.ndarray:
    return np.concatenate([corners, corners[..., :1, :]], axis=-2)


def log_scene(stream: rr.RecordingStream, record: SceneRecord) -> None:
    """Map and agents of a scene record at t = 0, in the ego frame (`gfexp.viz.scene`). Every layer
    is logged each scene, empty when absent, so nothing of an earlier scene stays on screen."""
    scene = ego_scene(record)
    stream.log("bev/map/lanes", rr.LineStrips2D([bev_screen(lane) for lane in scene.lanes],
                                                 colors=(200, 200, 200), radii=0.05))
    for name in MAP_LAYERS:
        stream.log(f"bev/map/{name}", rr.LineStrips2D([bev_screen(r) for r in scene.layers[name]], radii=0.05))
    stream.log("bev/agents", rr.LineStrips2D(
        [bev_screen(c) for c in _closed(scene.boxes)], colors=[AGENT_COLORS[k] for k in scene.kinds],
        labels=[k.name.lower() for k in scene.kinds], radii=0.08))


def log_plan(stream: rr.RecordingStream, name: str, poses: np.ndarray, *, color=(255, 255, 0)) -> None:
    """A trajectory [T, 3] starting at the ego (the origin)."""
    stream.log(f"bev/plans/{name}", rr.LineStrips2D([_from_ego(poses)], colors=color, radii=0.1))


def _from_ego(poses: np.ndarray) -> np.ndarray:
    """Screen polyline of a trajectory [T, >= 2], the ego's origin prepended."""
    return bev_screen(np.vstack([np.zeros((1, 2)), np.asarray(poses)[:, :2]]))


# ---- a model's view --------------------------------------------------------------------------


def gaussian_outlines(means, scales, rotations, n: int = 24) -> np.ndarray:
    """1-sigma outlines [P, n + 1, 2] of 2D Gaussians: means/scales [P, 2], rotations (sin, cos) [P, 2]."""
    t = np.linspace(0, 2 * np.pi, n + 1)
    unit = np.stack([np.cos(t), np.sin(t)], -1)  # [n + 1, 2]
    local = unit[None] * np.asarray(scales)[:, None, :]
    s, c = rotations[:, 0][:, None], rotations[:, 1][:, None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return np.stack([x, y], -1) + np.asarray(means)[:, None, :]


def block_name(b: int) -> str:
    """Entity name of the Gaussians after block b (0: the initialisation, before any block)."""
    return "init" if b == 0 else f"block{b}"


def log_gaussians(stream: rr.RecordingStream, blocks: list[dict[str, np.ndarray]]) -> None:
    """Gaussians after each encoder block (dicts of means, scales, rotations, labels 1..6, opacity),
    one entity per block so that blocks can be compared within one scene step. Colour: the most
    likely class; alpha: the opacity (floored at 0.1 so that faint ones still show)."""
    for b, g in enumerate(blocks):
        alpha = (255 * np.clip(g["opacity"], 0.1, 1.0)).astype(np.uint8)
        colors = np.c_[np.asarray(CLASS_COLORS, dtype=np.uint8)[g["labels"]], alpha]
        outlines = bev_screen(gaussian_outlines(g["means"], g["scales"], g["rotations"]))
        stream.log(f"bev/gaussians/{block_name(b)}", rr.LineStrips2D(
            list(outlines), colors=colors, class_ids=g["labels"], radii=0.04))


def log_cascade(stream: rr.RecordingStream, anchors: np.ndarray | None, stages: list) -> None:
    """The anchors [K, T, 2] and each stage's candidates [K, T, 3], alpha by the softmax of their
    scores relative to the best, so the choice shows without reading numbers."""
    if anchors is not None:
        stream.log("bev/cascade/anchors", rr.LineStrips2D([_from_ego(a) for a in anchors],
                                                           colors=(160, 160, 160, 110), radii=0.03))
    for s, (candidates, scores) in enumerate(stages, start=1):
        p = np.exp(scores - scores.max())
        alpha = (40 + 215 * p).astype(np.uint8)  # softmax / its max = exp(score - max score)
        colors = np.c_[np.tile(STAGE_COLORS[(s - 1) % len(STAGE_COLORS)], (len(alpha), 1)), alpha]
        stream.log(f"bev/cascade/stage{s}", rr.LineStrips2D(
            [_from_ego(c) for c in candidates], colors=colors.astype(np.uint8), radii=0.05))


def log_model_view(stream: rr.RecordingStream, view) -> None:
    """Everything a `gfexp.viz.model.ModelView` holds; parts the model lacks are left out."""
    log_plan(stream, "chosen", view.trajectory, color=CHOSEN_COLOR)
    if view.bev_classes is not None:
        stream.log("bev_map/pred", rr.SegmentationImage(map_screen(view.bev_classes).astype(np.uint8)))
    log_gaussians(stream, view.gaussians)
    log_cascade(stream, view.anchors, view.stages)
