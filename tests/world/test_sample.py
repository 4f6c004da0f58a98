import numpy as np
import pytest
import shapely
import torch

from gfexp.data.contract import Preset
from gfexp.errors import UserError
from gfexp.world.camera import CameraRig, lidar2img
from gfexp.data.raster import CLASS
from gfexp.data.records import (
    CURRENT_INDEX, EGO_STATE_DIM, NUM_STEPS, AgentType, Ego, Lane, MapRecord, SceneRecord, ego_to_world,
)
from gfexp.world.lidar import lidar_histogram
from gfexp.data.targets import offset_polyline
from gfexp.world.sample import SensorConfig, build_sample, lidar_points
from gfexp.viz.show import draw_sample

TINY, PAPER = Preset.get("tiny"), Preset.get("paper")
HEADING = 0.6  # the ego drives along this world heading, so every target needs the frame change
START = np.array([100.0, -50.0])


def _world(xy) -> np.ndarray:
    """Ego-frame points at t = 0 -> world frame."""
    return ego_to_world(np.asarray(xy, float), np.r_[START, HEADING])


def _record(agents=(), token="tok") -> SceneRecord:
    """A straight two-lane road along the ego's heading, a walkway on its left; `agents` are
    (type, ego-frame x, y, relative heading, length, width) at every step."""
    centre = lambda dy: _world(np.c_[np.linspace(-80, 120, 21), np.full(21, dy)])  # noqa: E731
    lanes = {1: Lane(id=1, centerline=centre(0.0), width=3.5, speed_limit=10.0),
             2: Lane(id=2, centerline=centre(3.5), width=3.5, speed_limit=10.0)}
    walk = shapely.Polygon(_world([[-80, 6], [120, 6], [120, 9], [-80, 9]]))
    m = MapRecord(lanes=lanes, drivable=shapely.union_all([ln.polygon() for ln in lanes.values()]), walkways=[walk])
    boxes = np.array([[*_world([x, y]), HEADING + h, ln, w] for _, x, y, h, ln, w in agents]).reshape(-1, 5)
    t = (np.arange(NUM_STEPS) - CURRENT_INDEX) * 0.1
    ego = np.zeros((NUM_STEPS, EGO_STATE_DIM))
    ego[:, :2] = START + 6.0 * t[:, None] * [np.cos(HEADING), np.sin(HEADING)]
    ego[:, Ego.HEADING], ego[:, Ego.VX], ego[:, Ego.AX] = HEADING, 6.0, 0.5
    return SceneRecord(
        token=token, scenario="free_driving", seed=0, map=m, agent_ids=np.arange(len(boxes)),
        agent_types=np.array([a[0] for a in agents], np.int64),
        agent_boxes=np.repeat(boxes[:, None], NUM_STEPS, axis=1), agent_velocity=np.zeros((len(boxes), NUM_STEPS, 2)),
        light_states=np.zeros((0, NUM_STEPS), np.int8), ego_log=ego, route=(1,), command=2)


V, P, S = AgentType.VEHICLE, AgentType.PEDESTRIAN, AgentType.STATIC
AGENTS = [(V, 15.0, 0.0, 0.0, 4.5, 2.0), (V, 8.0, 3.5, 0.2, 4.6, 1.9), (P, 12.0, 7.0, 0.0, 0.6, 0.6),
          (S, 25.0, -1.5, 0.0, 1.0, 1.0), (V, -10.0, 3.5, 0.0, 4.5, 2.0), (V, 40.0, 0.0, 0.0, 4.5, 2.0)]


@pytest.mark.parametrize("preset", [TINY, PAPER], ids=["tiny", "paper"])
def test_shapes_follow_the_contract(preset):
    feats, targs = build_sample(_record(AGENTS), preset)
    feats.validate(preset)
    targs.validate(preset)
    assert feats.token == targs.token == "tok"
    assert feats.camera.dtype == torch.float32 and 0 <= feats.camera.min() and feats.camera.max() <= 1
    assert feats.lidar2img.dtype == torch.float32 and targs.bev_semantic.dtype == torch.int64
    np.testing.assert_allclose(feats.lidar2img.numpy(), lidar2img(CameraRig(), preset.camera_hw), rtol=1e-6)
    assert feats.lidar_bev.max() > 0  # the boxes around the ego return points above 0.2 m


def test_targets_in_the_ego_frame():
    feats, targs = build_sample(_record(AGENTS), TINY)
    np.testing.assert_allclose(targs.trajectory.numpy(),
                               np.c_[3.0 * np.arange(1, 9), np.zeros(8), np.zeros(8)], atol=1e-4)
    np.testing.assert_allclose(feats.status.numpy(), [0, 0, 1, 0, 6.0, 0, 0.5, 0], atol=1e-6)  # command "right"
    # Vehicles within 32 m, nearest first (8, 10 and 15 m); the pedestrian, the static box and the
    # vehicle at 40 m are left out; the rest of the 30 slots are zeros.
    assert targs.agents_mask.tolist() == [True] * 3 + [False] * 27
    np.testing.assert_allclose(targs.agents[:3].numpy(), [[8.0, 3.5, 0.2, 4.6, 1.9], [-10.0, 3.5, 0.0, 4.5, 2.0],
                                                          [15.0, 0.0, 0.0, 4.5, 2.0]], atol=1e-4)
    assert not targs.agents[3:].any()


def test_semantic_bev_of_a_record():
    _, targs = build_sample(_record(AGENTS), PAPER)
    sem = targs.bev_semantic.numpy()
    cell = lambda x, y: sem[int(x / 0.25), int((y + 32) / 0.25)]  # noqa: E731
    assert cell(15.0, 0.6) == CLASS["vehicle"] and cell(12.0, 7.0) == CLASS["pedestrian"]
    assert cell(25.0, -1.5) == CLASS["static_object"]
    assert cell(20.0, -1.0) == CLASS["road"] and cell(20.0, 0.1) == CLASS["centerline"]
    assert cell(20.0, 7.5) == CLASS["walkway"] and cell(20.0, -10.0) == CLASS["background"]


def test_same_seed_same_bytes_and_the_seed_drives_the_lidar():
    rec = _record(AGENTS)
    a_f, a_t = build_sample(rec, TINY, seed=5)
    b_f, b_t = build_sample(rec, TINY, seed=5)
    for a, b in [(a_f, b_f), (a_t, b_t)]:
        for name, t in a.tensors().items():
            assert t.numpy().tobytes() == getattr(b, name).numpy().tobytes(), name
    pts = lidar_points(rec, "tiny", seed=5)  # the very points behind lidar_bev
    assert lidar_histogram(pts, TINY.lidar_grid).tobytes() == a_f.lidar_bev.numpy().tobytes()
    sensors = SensorConfig(lidar={"dropout": 0.5})
    c = build_sample(rec, TINY, sensors=sensors, seed=5)[0].lidar_bev
    d = build_sample(rec, TINY, sensors=sensors, seed=6)[0].lidar_bev
    assert not torch.equal(c, d)


def test_sensor_config_errors_name_the_key():
    with pytest.raises(UserError) as err:
        SensorConfig(lidar={"dropout": 1.5})
    assert err.value.key == "lidar.dropout"


def test_offset_polyline_shifts_left():
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    np.testing.assert_allclose(offset_polyline(line, 1.0)[[0, 2]], [[0.0, 1.0], [9.0, 10.0]], atol=1e-12)


def test_draw_sample_writes_a_figure(tmp_path):
    rec = _record(AGENTS)
    path = draw_sample(*build_sample(rec, TINY), tmp_path / "s.png", record=rec)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 20_000


def test_empty_scene_gives_ground_only_sensors_and_empty_targets():
    rec = _record([])
    rec.map.walkways.clear()
    feats, targs = build_sample(rec, TINY)
    feats.validate(TINY)
    targs.validate(TINY)
    assert feats.lidar_bev.sum() == 0  # every return is from the ground, below 0.2 m
    assert not targs.agents_mask.any() and not targs.agents.any()
    assert set(np.unique(targs.bev_semantic.numpy())) == {CLASS["background"], CLASS["road"], CLASS["centerline"]}
