import numpy as np
import pytest

from gfexp.data.contract import Preset
from gfexp.errors import UserError
from gfexp.world.lidar import LidarConfig, beam_directions, cast_lidar, face_normals, lidar_histogram, ray_box_hits

TINY = Preset.get("tiny")
EXACT = LidarConfig(range_noise_m=0.0, dropout=0.0, mount_x_m=0.0, mount_height_m=2.0).resolved(TINY)


def test_ray_box_hits_entry_point_and_face():
    boxes = np.array([[10.0, 0.0, 0.0, 4.0, 2.0, 1.5]] * 3)
    origins = np.array([[0.0, 0.0, 1.0], [10.0, 5.0, 1.0], [0.0, 0.0, 1.0]])
    dirs = np.array([[1.0, 0.0, 0.0], [0.0, -2.0, 0.0], [0.0, 1.0, 0.0]])
    t, face = ray_box_hits(origins, dirs, boxes)
    assert t[0] == pytest.approx(8.0) and face[0] == 1  # rear face (-x) at x = 8
    assert t[1] == pytest.approx(2.0) and face[1] == 2  # left face (+y) at y = 1, |dir| = 2
    assert np.isinf(t[2])  # pointing away
    n = face_normals(boxes[:2], face[:2])
    np.testing.assert_allclose(n, [[-1, 0, 0], [0, 1, 0]], atol=1e-12)


def test_rotated_box_is_hit_on_its_rotated_face():
    box = np.array([[10.0, 0.0, np.pi / 2, 4.0, 2.0, 1.5]])  # heading +y: 2 m deep along x
    t, face = ray_box_hits(np.array([0.0, 0.0, 1.0]), np.array([[1.0, 0.0, 0.0]]), box)
    assert t[0] == pytest.approx(9.0) and face[0] == 2  # its left side (+y in its frame) faces -x
    np.testing.assert_allclose(face_normals(box, face), [[-1, 0, 0]], atol=1e-12)


def test_lidar_hits_the_box_at_the_right_range():
    box = np.array([[20.0, 0.0, 0.0, 4.0, 2.0, 1.6]])
    pts = cast_lidar(box, EXACT, np.random.default_rng(0))
    on_box = pts[pts[:, 2] > 0.05]
    assert len(on_box) >= 8  # 2 rings x 5 azimuth steps at the tiny preset
    np.testing.assert_allclose(on_box[:, 0], 18.0, atol=1e-9)  # all on the rear face x = 18
    assert np.abs(on_box[:, 1]).max() <= 1.0 + 1e-9 and on_box[:, 2].max() <= 1.6 + 1e-9
    # Without the box every ray below the horizon returns from the ground at range h / sin(-e).
    ground = cast_lidar(np.zeros((0, 6)), EXACT, np.random.default_rng(0))
    np.testing.assert_allclose(ground[:, 2], 0.0, atol=1e-9)
    dirs, rng_ground = beam_directions(EXACT)
    assert len(ground) == int((rng_ground <= EXACT.max_range_m).sum())
    r = np.linalg.norm(ground - EXACT.origin, axis=1)
    elev = np.arcsin((ground[:, 2] - 2.0) / r)
    np.testing.assert_allclose(r, 2.0 / np.sin(-elev), rtol=1e-9)


def test_noise_and_dropout_follow_the_config_and_the_seed():
    cfg = EXACT.model_copy(update={"range_noise_m": 0.05, "dropout": 0.3})
    a = cast_lidar(np.zeros((0, 6)), cfg, np.random.default_rng(3))
    b = cast_lidar(np.zeros((0, 6)), cfg, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    clean = cast_lidar(np.zeros((0, 6)), EXACT, np.random.default_rng(3))
    assert 0.65 < len(a) / len(clean) < 0.75
    dz = a[:, 2]  # ground points move along their ray: z error = noise * sin(elevation)
    assert 0.005 < dz.std() < 0.05


def test_histogram_cells_split_height_and_clipping():
    cell = 64 / 256
    pts = np.array([[10.0, -5.0, 1.0], [10.1, -4.9, 1.5], [10.0, -5.0, 0.1], [33.0, 0.0, 1.0]]
                   + [[-31.9, 31.9, 0.5]] * 7)
    h = lidar_histogram(pts, 256)
    assert h.shape == (1, 256, 256) and h.dtype == np.float32
    i, j = int((10 + 32) / cell), int((-5 + 32) / cell)  # (168, 108)
    assert (i, j) == (168, 108)
    assert h[0, i, j] == pytest.approx(2 / 5)  # z = 0.1 m is below the 0.2 m split
    assert h[0, 0, 255] == 1.0  # 7 points, clipped at 5
    assert h.sum() == pytest.approx(2 / 5 + 1.0)  # x = 33 m is outside the grid


@pytest.mark.parametrize("key,value", [("dropout", 1.0), ("beams", 0), ("max_range_m", -1.0),
                                       ("mount_height_m", 0.0), ("fov_up_deg", -40.0)])
def test_impossible_values_name_the_key(key, value):
    with pytest.raises(UserError) as err:
        LidarConfig(**{key: value})
    assert err.value.key == f"lidar.{key}"


def test_resolved_takes_the_preset_sizes():
    cfg = LidarConfig().resolved(Preset.get("paper"))
    assert (cfg.beams, cfg.azimuth_steps) == (32, 1024)
    assert LidarConfig(beams=8).resolved(TINY).beams == 8
    with pytest.raises(UserError):
        cast_lidar(np.zeros((0, 6)), LidarConfig(), np.random.default_rng(0))
