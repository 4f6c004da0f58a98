import numpy as np
import shapely

from gfexp.data.records import (
    CURRENT_INDEX, EGO_STATE_DIM, NUM_STEPS, Lane, MapRecord, SceneRecord, TrafficLight, box_corners,
    ego_to_world, poses_ego_to_world, poses_world_to_ego, world_to_ego,
)


def _record(token="tok") -> SceneRecord:
    lane = Lane(id=1, centerline=np.array([[0.0, 0.0], [50.0, 0.0]]), width=3.5, speed_limit=13.9,
                successors=(2,), left=None, right=None)
    lane2 = Lane(id=2, centerline=np.array([[50.0, 0.0], [60.0, 5.0]]), width=3.5, speed_limit=8.0,
                 predecessors=(1,), in_intersection=True, light_id=0)
    m = MapRecord(lanes={1: lane, 2: lane2}, drivable=lane.polygon().union(lane2.polygon()),
                  walkways=[shapely.box(0, 3, 50, 5)], crosswalks=[shapely.box(40, -2, 42, 2)],
                  intersections=[shapely.box(50, -5, 60, 5)],
                  lights=[TrafficLight(id=0, stop_line=np.array([[50.0, -2], [50.0, 2]]), lane_ids=(2,))])
    rng = np.random.default_rng(0)
    boxes = rng.normal(size=(3, NUM_STEPS, 5))
    boxes[2, :10] = np.nan
    return SceneRecord(
        token=token, scenario="free_driving", seed=7, map=m,
        agent_ids=np.array([4, 5, 6]), agent_types=np.array([0, 1, 2]), agent_boxes=boxes,
        agent_velocity=rng.normal(size=(3, NUM_STEPS, 2)),
        light_states=np.zeros((1, NUM_STEPS), np.int8), ego_log=rng.normal(size=(NUM_STEPS, EGO_STATE_DIM)),
        route=(1, 2), command=1, prev_token=None, meta={"emergency": False},
    )


def test_record_round_trips_unchanged(tmp_path):
    rec = _record()
    rec.save(tmp_path / "r.npz")
    back = SceneRecord.load(tmp_path / "r.npz")
    for name in ("agent_ids", "agent_types", "agent_boxes", "agent_velocity", "light_states", "ego_log"):
        np.testing.assert_array_equal(getattr(back, name), getattr(rec, name))
    assert (back.token, back.route, back.command, back.meta) == (rec.token, rec.route, rec.command, rec.meta)
    assert back.map.drivable.equals_exact(rec.map.drivable, 0)
    assert [g.wkb for g in back.map.walkways] == [g.wkb for g in rec.map.walkways]
    assert back.map.lanes[2] .light_id == 0 and back.map.lanes[1].successors == (2,)
    np.testing.assert_array_equal(back.map.lanes[1].centerline, rec.map.lanes[1].centerline)
    np.testing.assert_array_equal(back.map.lights[0].stop_line, rec.map.lights[0].stop_line)
    assert back.ego_pose.tolist() == rec.ego_log[CURRENT_INDEX, :3].tolist()


def test_frame_transforms_invert():
    pose = np.array([10.0, -3.0, 0.7])
    pts = np.random.default_rng(1).normal(size=(20, 2)) * 10
    np.testing.assert_allclose(ego_to_world(world_to_ego(pts, pose), pose), pts, atol=1e-12)
    # a point 1 m ahead of the pose is (1, 0) in its frame
    ahead = pose[:2] + [np.cos(0.7), np.sin(0.7)]
    np.testing.assert_allclose(world_to_ego(ahead, pose), [1.0, 0.0], atol=1e-12)
    poses = np.c_[pts, np.linspace(-3, 3, 20)]
    np.testing.assert_allclose(poses_ego_to_world(poses_world_to_ego(poses, pose), pose)[:, :2], pts, atol=1e-9)


def test_box_corners_axis_aligned():
    c = box_corners(np.array([1.0, 2.0, 0.0, 4.0, 2.0]))
    np.testing.assert_allclose(c, [[3, 3], [3, 1], [-1, 1], [-1, 3]])
