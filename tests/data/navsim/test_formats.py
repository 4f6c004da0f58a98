"""NAVSIM format readers without the optional extra: the restricted unpickler, PCD, the scene
filter, the TransFuser LiDAR histogram, the cache's trust gate."""

import os
import pickle

import numpy as np
import pytest

from gfexp.data.sources.navsim import formats
from gfexp.data.sources.navsim.features import crop_box, lidar_histogram
from gfexp.errors import UserError


class _Payload:
    def __reduce__(self):
        return (os.system, ("touch /tmp/gfexp-pwned-by-pickle",))


def test_restricted_unpickler_refuses_a_payload_before_running_it(tmp_path):
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps([{"token": "a"}, _Payload()]))
    marker = "/tmp/gfexp-pwned-by-pickle"
    if os.path.exists(marker):
        os.remove(marker)
    with pytest.raises(formats.RefusedPickle, match="refused to unpickle posix.system|refused to unpickle os.system"):
        formats.load_log(path)
    assert not os.path.exists(marker)


def test_restricted_unpickler_reads_numpy_and_builtins():
    frames = [{"a": np.arange(3, dtype=np.float32), "b": np.float64(2.5), "c": {1, 2}, "d": np.array(["x"]),
               "e": np.int64(7)}]
    got = formats.restricted_loads(pickle.dumps(frames))
    assert got[0]["a"].dtype == np.float32 and got[0]["b"] == 2.5 and got[0]["c"] == {1, 2}
    assert got[0]["d"][0] == "x" and got[0]["e"] == 7


def test_load_log_names_a_missing_key(tmp_path):
    path = tmp_path / "log.pkl"
    path.write_bytes(pickle.dumps([{"token": "t"}]))
    with pytest.raises(UserError, match="key 'timestamp'"):
        formats.load_log(path)


def test_pcd_round_trip_and_layout(tmp_path):
    pts = np.random.default_rng(0).normal(size=(50, 6)).astype(np.float32)
    formats.write_pcd(tmp_path / "a.pcd", pts)
    data = (tmp_path / "a.pcd").read_bytes()
    assert b"FIELDS x y z intensity ring lidar_info\n" in data and b"DATA binary\n" in data
    got = formats.read_pcd(data)
    assert got.shape == (6, 50) and got.dtype == np.float32
    np.testing.assert_array_equal(got, pts.T)
    with pytest.raises(UserError, match="binary"):
        formats.read_pcd(data.replace(b"DATA binary", b"DATA ascii"))
    with pytest.raises(UserError, match="truncated"):
        formats.read_pcd(data[:-10])


def test_scene_filter_fields_and_scene_cutting(tmp_path):
    formats.dump_scene_filter({"num_history_frames": 4, "num_future_frames": 10, "frame_interval": 1,
                               "log_names": ["l"], "tokens": ["t3", "t5"]}, tmp_path / "f.yaml")
    spec = formats.load_scene_filter(tmp_path / "f.yaml")
    assert spec.num_frames == 14 and spec.interval == 1
    frames = [{"token": f"t{i}", "roadblock_ids": ["1"] if i != 4 else []} for i in range(16)]
    # windows of 14 frames starting at 0, 1, 2; current frames 3, 4 (no route: dropped), 5
    assert formats.split_scenes(frames, spec) == [(0, "t3"), (2, "t5")]
    (tmp_path / "bad.yaml").write_text("num_history_frame: 4\n")
    with pytest.raises(UserError, match="num_history_frame"):
        formats.load_scene_filter(tmp_path / "bad.yaml")
    default = formats.SceneFilterSpec()
    assert default.interval == default.num_frames == 14  # navsim: frame_interval None -> num_frames


def test_lidar_histogram_is_transfusers():
    # histogramdd over linspace(-32, 32, G + 1): the last bin is closed on the right; z in (0.2, 100)
    pts = np.array([[32.0, 32.0, 1.0], [-32.0, -32.0, 1.0], [0.0, 0.0, 0.2], [0.0, 0.0, 150.0],
                    [0.1, 0.1, 0.5]] + [[10.1, -5.1, 1.0]] * 7).T
    h = lidar_histogram(pts, 64)
    assert h.shape == (1, 64, 64) and h.dtype == np.float32
    assert h[0, 63, 63] == 0.2 and h[0, 0, 0] == 0.2 and h[0, 32, 32] == 0.2
    assert h[0, 42, 26] == 1.0  # 7 points clipped at 5, / 5
    assert h.sum() == pytest.approx(0.2 * 3 + 1.0)


def test_camera_crop_to_the_preset_aspect():
    assert crop_box((1080, 1920), (256, 448)) == (15, 0, 1890, 1080)
    assert crop_box((1080, 1920), (64, 112)) == (15, 0, 1890, 1080)
    assert crop_box((1000, 1000), (256, 448)) == (0, 214, 1000, 571)


def test_the_cache_is_read_only_when_trusted(tmp_path):
    path = tmp_path / "log" / "tok" / "transfuser_feature.gz"
    formats.dump_cache_file(path, {"status_feature": np.zeros(8)})
    with pytest.raises(UserError, match="trusted_cache"):
        formats.load_cache_file(path, trusted=False)
    assert list(formats.load_cache_file(path, trusted=True)) == ["status_feature"]


def test_quaternion_yaw_round_trip():
    for yaw in (-3.0, -0.5, 0.0, 1.2, 3.1):
        assert formats.quaternion_yaw(formats.yaw_quaternion(yaw)) == pytest.approx(yaw)
    r = formats.quaternion_matrix(formats.yaw_quaternion(0.7))
    np.testing.assert_allclose(r[:2, :2], [[np.cos(0.7), -np.sin(0.7)], [np.sin(0.7), np.cos(0.7)]], atol=1e-12)




def test_transfusers_stitched_view_crops_and_stitches():
    from gfexp.data.sources.navsim.features import transfuser_camera

    views = []
    for k in range(3):
        img = np.zeros((1080, 1920, 3), np.uint8)
        img[28:-28, 416:-416, k] = 255  # what TransFuser keeps of l0 / r0, in the view's own channel
        if k == 1:
            img[28:-28, :, 1] = 255  # f0 keeps the full width
        img[:28] = img[-28:] = 128  # cropped rows
        views.append(img)
    out = transfuser_camera(*views)
    assert out.shape == (3, 256, 1024) and out.dtype == np.float32 and out.max() <= 1.0
    # 1088 + 1920 + 1088 columns -> 272 + 480 + 272; each part in its own channel, no cropped rows
    assert out[0, :, 5:267].min() == 1.0 and out[1, :, 277:747].min() == 1.0 and out[2, :, 757:1019].min() == 1.0
    assert out[0, :, 280:].max() == 0.0 and out[2, :, :740].max() == 0.0


def test_synthetic_scene_reader_builds_nothing_it_does_not_know(tmp_path):
    from gfexp.data.sources.navsim.synthetic_scenes import Inert, load_synthetic_scene

    marker = "/tmp/gfexp-pwned-by-synthetic-scene"
    if os.path.exists(marker):
        os.remove(marker)
    path = tmp_path / "s.pkl"

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    path.write_bytes(pickle.dumps({"scene_metadata": {}, "frames": [], "extended_detections_tracks": Payload()}))
    scene = load_synthetic_scene(path)
    assert isinstance(scene["extended_detections_tracks"], Inert) and not os.path.exists(marker)
