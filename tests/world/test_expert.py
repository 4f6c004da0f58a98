import numpy as np
import pytest
import shapely
from scipy.signal import savgol_filter

from gfexp.data.records import (
    CURRENT_INDEX,
    Ego,
    box_corners,
    ego_box,
    poses_world_to_ego,
)
from gfexp.world import control
from gfexp.world.scenarios import KINDS, generate_episode

CALM = ("free_driving", "turn_protected", "merge", "overtake", "give_way", "traffic_light")


def _violations(rec):
    """(steps with an ego corner off the drivable area, [(agent, step)] box overlaps)."""
    corners = box_corners(ego_box(rec.ego_log))  # [T, 4, 2]
    inside = shapely.contains_xy(rec.map.drivable.buffer(1e-6), corners[..., 0], corners[..., 1])
    ego = shapely.polygons(corners)
    hits = []
    for a in range(len(rec.agent_ids)):
        ok = np.isfinite(rec.agent_boxes[a, :, 0])
        if ok.any():
            hit = shapely.intersects(ego[ok], shapely.polygons(box_corners(rec.agent_boxes[a, ok])))
            hits += [(a, int(k)) for k in np.nonzero(ok)[0][hit]]
    return np.nonzero(~inside.all(axis=1))[0], hits


def test_expert_never_collides_nor_leaves_the_road_over_207_episodes():
    bad = []
    for kind in KINDS:
        for seed in range(23):
            rec = generate_episode(kind, 1000 + seed, samples=1)[0]
            off, hits = _violations(rec)
            if len(off) or hits:
                bad.append((kind, seed, off[:3].tolist(), hits[:3]))
    assert bad == []


def _comfort(states, dt=0.1):
    """NAVSIM-style comfort quantities (Savitzky-Golay derivatives, docs/reference.md §3.2)."""
    v, h = states[:, Ego.VX], np.unwrap(states[:, Ego.HEADING])
    ax = savgol_filter(np.gradient(v, dt), 8, 2)
    jx = savgol_filter(np.gradient(ax, dt), 15, 2)
    yaw = savgol_filter(np.gradient(h, dt), 5, 2)
    yaw_acc = savgol_filter(np.gradient(yaw, dt), 5, 3)
    return ax, np.abs(states[:, Ego.AY]), np.abs(jx), np.abs(yaw), np.abs(yaw_acc)


@pytest.mark.parametrize("kind", CALM)
def test_expert_drives_comfortably_without_an_emergency(kind):
    for seed in range(3):
        rec = generate_episode(kind, seed, samples=1)[0]
        ax, ay, jx, yaw, yaw_acc = _comfort(rec.ego_log)
        assert -4.05 < ax.min() and ax.max() < 2.40
        assert ay.max() < 4.89 and jx.max() < 4.13 and yaw.max() < 0.95 and yaw_acc.max() < 1.93


def test_expert_keeps_its_lane_outside_intersections():
    for kind in ("free_driving", "merge", "traffic_light", "emergency_cut_in"):
        rec = generate_episode(kind, 4, samples=1)[0]
        centre = shapely.points(ego_box(rec.ego_log)[:, :2])
        route = shapely.MultiLineString([rec.map.lanes[i].centerline for i in rec.route])
        outside = ~shapely.within(centre, shapely.union_all(rec.map.intersections)) if rec.map.intersections \
            else np.ones(len(rec.ego_log), bool)
        assert shapely.distance(centre, route)[outside].max() < 0.5


def test_expert_log_is_trackable_by_the_lqr_controller():
    for kind in ("free_driving", "turn_protected", "give_way"):
        rec = generate_episode(kind, 2, samples=1)[0]
        now = rec.ego_log[CURRENT_INDEX]
        plan = poses_world_to_ego(rec.ego_log[CURRENT_INDEX + 5:: 5, :3], now[:3])
        driven = control.simulate_plan(now[None], plan[None])[0]
        err = np.linalg.norm(driven[:, :2] - rec.ego_log[CURRENT_INDEX:, :2], axis=1)
        assert err.max() < 1.5


@pytest.mark.parametrize("world", [{"lanes": 1, "lane_width": 2.8}, {"speed_limit": 20.0, "max_curvature": 1 / 80},
                                   {"traffic_density": 3.0, "pedestrian_density": 4.0, "lanes": 3}])
def test_expert_stays_safe_across_world_configs(world):
    bad = []
    for kind in KINDS:
        for seed in range(2):
            rec = generate_episode(kind, 2000 + seed, samples=1, world=world)[0]
            off, hits = _violations(rec)
            if len(off) or hits:
                bad.append((kind, seed, off[:3].tolist(), hits[:3]))
    assert bad == []
