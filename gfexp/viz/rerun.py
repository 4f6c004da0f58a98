"""Interactive recordings (.rrd) of a sample: cameras, LiDAR, semantic BEV, map, agents, plans and
the Gaussians of each encoder block. Open one with `rerun file.rrd`.

Everything in the BEV is logged in the current ego frame, x forward and y left, under `bev/`.
rerun's Ellipses2D cannot be rotated, so Gaussians are drawn as closed line strips (their 1-sigma
outline), one `block` timeline step per encoder block.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from gfexp.data.contract import BEV_CLASSES, VIEWS, Features, Targets
from gfexp.world.records import CURRENT_INDEX, AgentType, SceneRecord, box_corners, world_to_ego

CLASS_COLORS = [(0, 0, 0), (90, 90, 90), (200, 170, 120), (250, 250, 250), (255, 140, 0), (40, 110, 255),
                (230, 40, 60)]
AGENT_COLORS = {AgentType.VEHICLE: CLASS_COLORS[5], AgentType.PEDESTRIAN: CLASS_COLORS[6],
                AgentType.STATIC: CLASS_COLORS[4]}


def open_recording(path: str | Path, name: str = "gfexp") -> rr.RecordingStream:
    """A recording stream writing to `path` (offline: nothing is spawned or served)."""
    stream = rr.RecordingStream(application_id=name)
    stream.save(str(path))
    return stream


def _closed(corners: np.ndarray) -> np.ndarray:
    return np.concatenate([corners, corners[..., :1, :]], axis=-2)


def log_sample(stream: rr.RecordingStream, feats: Features, targs: Targets) -> None:
    """The tensors of one sample: camera images, LiDAR histogram, semantic BEV, expert plan."""
    for v, view in enumerate(VIEWS):
        img = (feats.camera[v].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        stream.log(f"camera/{view}", rr.Image(img))
    stream.log("lidar_bev", rr.Image((feats.lidar_bev[0].numpy() * 255).astype(np.uint8)))
    stream.log("semantic", rr.AnnotationContext(
        [(i, name, CLASS_COLORS[i]) for i, name in enumerate(BEV_CLASSES)]), static=True)
    stream.log("semantic", rr.SegmentationImage(targs.bev_semantic.numpy().astype(np.uint8)))
    log_plan(stream, "expert", targs.trajectory.numpy(), color=(0, 220, 120))


def log_scene(stream: rr.RecordingStream, record: SceneRecord) -> None:
    """Map and agents of a scene record at t = 0, in the ego frame."""
    pose = record.ego_pose
    lanes = [world_to_ego(lane.centerline, pose) for lane in record.map.lanes.values()]
    stream.log("bev/map/lanes", rr.LineStrips2D(lanes, colors=(200, 200, 200), radii=0.05), static=True)
    for name in ("walkways", "crosswalks", "intersections"):
        outlines = [world_to_ego(np.asarray(g.exterior.coords), pose) for g in getattr(record.map, name)
                    if hasattr(g, "exterior")]
        if outlines:
            stream.log(f"bev/map/{name}", rr.LineStrips2D(outlines, radii=0.05), static=True)
    boxes = record.agent_boxes[:, CURRENT_INDEX]
    present = ~np.isnan(boxes[:, 0])
    if present.any():
        boxes = boxes[present].copy()
        boxes[:, :2] = world_to_ego(boxes[:, :2], pose)
        boxes[:, 2] -= pose[2]
        kinds = record.agent_types[present]
        stream.log("bev/agents", rr.LineStrips2D(
            list(_closed(box_corners(boxes))), colors=[AGENT_COLORS[AgentType(k)] for k in kinds],
            labels=[AgentType(k).name.lower() for k in kinds], radii=0.08))


def log_plan(stream: rr.RecordingStream, name: str, poses: np.ndarray, *, color=(255, 255, 0)) -> None:
    """A trajectory [T, 3] starting at the ego (the origin)."""
    path = np.vstack([np.zeros((1, 2)), np.asarray(poses)[:, :2]])
    stream.log(f"bev/plans/{name}", rr.LineStrips2D([path], colors=color, radii=0.1))


def gaussian_outlines(means, scales, rotations, n: int = 24) -> np.ndarray:
    """1-sigma outlines [P, n + 1, 2] of 2D Gaussians: means/scales [P, 2], rotations (sin, cos) [P, 2]."""
    t = np.linspace(0, 2 * np.pi, n + 1)
    unit = np.stack([np.cos(t), np.sin(t)], -1)  # [n + 1, 2]
    local = unit[None] * np.asarray(scales)[:, None, :]
    s, c = rotations[:, 0][:, None], rotations[:, 1][:, None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return np.stack([x, y], -1) + np.asarray(means)[:, None, :]


def log_gaussians(stream: rr.RecordingStream, blocks: list[dict[str, np.ndarray]]) -> None:
    """Gaussians of each encoder block (dicts with means, scales, rotations [, opacity, labels])."""
    for b, g in enumerate(blocks):
        stream.set_time("block", sequence=b)
        alpha = np.clip(g.get("opacity", np.ones(len(g["means"]))), 0.1, 1.0)
        labels = g.get("labels")
        colors = [(*CLASS_COLORS[int(lab) + 1 if labels is not None else 5], int(255 * a))
                  for lab, a in zip(labels if labels is not None else np.zeros(len(alpha)), alpha)]
        stream.log("bev/gaussians", rr.LineStrips2D(
            list(gaussian_outlines(g["means"], g["scales"], g["rotations"])), colors=colors, radii=0.04))
