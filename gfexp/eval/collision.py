"""Collisions of the simulated ego with the logged agents: NC (at-fault logic) and TTC.

Boxes are oriented rectangles, so overlap is tested exactly with the separating-axis theorem in
numpy (vectorised over every ego-box / agent-box pair that survives a bounding-circle test),
instead of building shapely polygons for every proposal, step and agent.

NC follows NAVSIM's `get_collision_type` on the *first* step each track is hit (a track already
hit is skipped afterwards): ego stopped -> not at fault; track stopped -> at fault; track behind
the ego -> not at fault; the ego's front bumper touches it -> at fault; otherwise (lateral) at
fault only while the ego straddles lanes or leaves the drivable area. An at-fault hit scores 0
for vehicles and pedestrians, `nc_static_score` (0.5) for static objects; NC is the minimum.
"""

from __future__ import annotations

import numpy as np
import shapely

from gfexp.data.records import AgentType, Ego, box_corners, wrap_angle
from gfexp.eval.config import ScorerConfig
from gfexp.eval.geometry import EgoAreas, SceneGeometry, ego_boxes, speed


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Exact overlap of oriented boxes a [n, 5] and b [n, 5] (touching counts). Returns [n] bool."""
    ca, cb = box_corners(a), box_corners(b)  # [n, 4, 2]
    axes = np.stack([np.cos(a[:, 2]), np.sin(a[:, 2]), -np.sin(a[:, 2]), np.cos(a[:, 2]),
                     np.cos(b[:, 2]), np.sin(b[:, 2]), -np.sin(b[:, 2]), np.cos(b[:, 2])], -1)
    axes = axes.reshape(-1, 4, 2)  # [n, 4 axes, 2]
    pa = np.einsum("nkd,ncd->nkc", axes, ca)  # [n, 4 axes, 4 corners]
    pb = np.einsum("nkd,ncd->nkc", axes, cb)
    separated = (pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))
    return ~separated.any(-1)


def _radius(boxes: np.ndarray) -> np.ndarray:
    return 0.5 * np.hypot(boxes[..., 3], boxes[..., 4])


def pairwise_hits(ego: np.ndarray, agents: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Overlap of ego boxes [P, T, 5] with agent boxes [A, T, 5] at the same step: [P, T, A] bool."""
    P, T = ego.shape[:2]
    A = agents.shape[0]
    hits = np.zeros((P, T, A), bool)
    if A == 0:
        return hits
    # agents whose swept bounding box (over every valid step, grown by the bounding circles)
    # misses that of every ego box cannot pass the circle test below: leave them out
    keep = _may_meet(ego, agents, valid)
    if not keep.any():
        return hits
    if not keep.all():
        sub = np.nonzero(keep)[0]
        hits[:, :, sub] = pairwise_hits(ego, agents[sub], valid[sub])
        return hits
    ag = np.nan_to_num(agents.transpose(1, 0, 2))  # [T, A, 5]
    d = np.hypot(ego[:, :, None, 0] - ag[None, :, :, 0], ego[:, :, None, 1] - ag[None, :, :, 1])
    near = (d <= _radius(ego)[:, :, None] + _radius(ag)[None]) & valid.T[None]
    p, t, a = np.nonzero(near)
    if len(p):
        hits[p, t, a] = boxes_overlap(ego[p, t], ag[t, a])
    return hits


def _may_meet(ego: np.ndarray, agents: np.ndarray, valid: np.ndarray, slack: float = 1e-3) -> np.ndarray:
    """[A] bool: a conservative test that some valid step of agent a may pass the circle test.

    Where two circles meet, the bounding squares of the circles meet, so the squares' union over
    all ego boxes and over the agent's valid steps meet too (`slack` m absorbs rounding).
    """
    r = _radius(ego)
    ex0, ex1 = np.min(ego[..., 0] - r), np.max(ego[..., 0] + r)
    ey0, ey1 = np.min(ego[..., 1] - r), np.max(ego[..., 1] + r)
    ra = _radius(agents)
    x, y = agents[..., 0], agents[..., 1]
    inf = np.inf
    ax0 = np.min(np.where(valid, x - ra, inf), axis=1)
    ax1 = np.max(np.where(valid, x + ra, -inf), axis=1)
    ay0 = np.min(np.where(valid, y - ra, inf), axis=1)
    ay1 = np.max(np.where(valid, y + ra, -inf), axis=1)
    return (ax0 <= ex1 + slack) & (ax1 >= ex0 - slack) & (ay0 <= ey1 + slack) & (ay1 >= ey0 - slack)


def bearing(states: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """|angle| [n] between the ego heading and the direction from its rear axle to points xy [n, 2]."""
    d = xy - states[:, :2]
    return np.abs(wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - states[:, Ego.HEADING]))


def _front_bumper_hits(ego: np.ndarray, agents: np.ndarray) -> np.ndarray:
    """[n] bool: the ego's front edge (front-left to front-right corner) touches the agent box."""
    front = box_corners(ego)[:, :2]  # [n, 2, 2]
    return shapely.intersects(shapely.linestrings(front), shapely.polygons(box_corners(agents)))


def no_collision(geo: SceneGeometry, states: np.ndarray, areas: EgoAreas,
                 cfg: ScorerConfig, *, boxes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """NC per proposal.

    Args:
        states: [P, T, 9] simulated ego states.
    Returns:
        nc [P] in {0, 0.5, 1}; hits [P, T, A] overlaps; first [P, A] step of each track's first hit
        (T where never hit): TTC skips a track from that step on.
    """
    ego = ego_boxes(states) if boxes is None else boxes  # `boxes`: ego_boxes(states), if the caller has it
    hits = pairwise_hits(ego, geo.agent_boxes, geo.agent_valid)
    hits[:, :, geo.agent_ignored] = False
    P, T, A = hits.shape
    first = np.where(hits.any(1), hits.argmax(1), T)  # [P, A]
    nc = np.ones(P)
    p, a = np.nonzero(first < T)
    if len(p) == 0:
        return nc, hits, first
    t = first[p, a]
    st = states[p, t]
    ag = geo.agent_boxes[a, t]
    track_speed = np.hypot(*geo.agent_velocity[a, t].T)
    ego_stopped = speed(st) < cfg.stopped_speed
    track_stopped = np.nan_to_num(track_speed) < cfg.stopped_speed
    behind = bearing(st, ag[:, :2]) > np.deg2rad(cfg.behind_angle_deg)
    front = _front_bumper_hits(ego[p, t], ag)
    lateral_fault = areas.multiple_lanes[p, t] | areas.non_drivable[p, t]
    at_fault = ~ego_stopped & (track_stopped | (~behind & (front | lateral_fault)))
    static = geo.agent_types[a] == AgentType.STATIC
    score = np.where(static, cfg.nc_static_score, 0.0)
    np.minimum.at(nc, p[at_fault], score[at_fault])
    return nc, hits, first


def time_to_collision(geo: SceneGeometry, states: np.ndarray, areas: EgoAreas, first: np.ndarray,
                      cfg: ScorerConfig, *, boxes: np.ndarray | None = None,
                      overlaps: np.ndarray | None = None) -> np.ndarray:
    """TTC [P] in {0, 1}: constant-velocity forward projection of the ego box.

    `overlaps` [P, T, A] (optional): NC's hits of the unprojected boxes, which are exactly the
    offset-0 projections (the box moved by 0 m), so that offset is not tested twice.

    At each step t (up to T - 1 - max offset) the ego box is moved along its heading at its current
    speed by k * dt for k in `ttc_offsets` and tested against the agents at step t + k. A hit fails
    TTC when the agent is ahead, or when the ego straddles lanes / is off-road / in an intersection
    and the agent is not behind. Tracks already hit (NC) by step t are skipped.
    """
    P, T = states.shape[:2]
    ttc = np.ones(P)
    if geo.agent_boxes.shape[0] == 0:
        return ttc
    n = T - max(cfg.ttc_offsets)
    base = ego_boxes(states[:, :n]) if boxes is None else boxes[:, :n]  # [P, n, 5]
    v = speed(states[:, :n])
    moving = v >= cfg.ttc_min_speed
    ahead_lim, behind_lim = np.deg2rad(cfg.ahead_angle_deg), np.deg2rad(cfg.behind_angle_deg)
    risky = areas.multiple_lanes[:, :n] | areas.non_drivable[:, :n] | areas.in_intersection[:, :n]
    ks = np.asarray(cfg.ttc_offsets)
    # every offset at once: time axis [K * n], ego box at t moved by v t k dt, agents at t + k
    known = np.asarray([k == 0 and overlaps is not None for k in ks])
    test = ks[~known]
    hits = np.empty((P, len(ks), n, geo.agent_boxes.shape[0]), bool)
    if known.any():
        hits[:, known] = overlaps[:, None, :n]
    if len(test):
        shift = v[:, None, :] * test[None, :, None] * cfg.dt  # [P, K', n]
        proj = np.repeat(base[:, None], len(test), axis=1)  # [P, K', n, 5]
        proj[..., 0] += shift * np.cos(base[:, None, :, 2])
        proj[..., 1] += shift * np.sin(base[:, None, :, 2])
        agents = np.concatenate([geo.agent_boxes[:, k:k + n] for k in test], axis=1)
        valid = np.concatenate([geo.agent_valid[:, k:k + n] for k in test], axis=1)
        hits[:, ~known] = pairwise_hits(proj.reshape(P, -1, 5), agents, valid).reshape(P, len(test), n, -1)
    hits[..., geo.agent_ignored] = False
    hits &= moving[:, None, :, None]
    hits &= (first[:, None, :] > np.arange(n)[None, :, None])[:, None]  # skip tracks already collided
    p, ki, t, a = np.nonzero(hits)
    if len(p):
        ang = bearing(states[p, t], geo.agent_boxes[a, t + ks[ki], :2])
        fail = (ang < ahead_lim) | (risky[p, t] & (ang <= behind_lim))
        ttc[p[fail]] = 0.0
    return ttc
