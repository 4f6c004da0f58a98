"""World -> NAVSIM files (the fixture writer) -> the `navsim` source: the same features within
tolerance, the expert's EPDMS unchanged, and the files in NAVSIM's exact layout."""

import json
import pickle
import shutil

import numpy as np
import pytest

pytest.importorskip("pyogrio")  # the navsim extra: pip install 'gfexp[navsim]'
pytest.importorskip("pyproj")

from gfexp.data.config import DataConfig  # noqa: E402
from gfexp.data.dataset import MANIFEST, SampleDataset  # noqa: E402
from gfexp.data.sources.base import source_of  # noqa: E402
from gfexp.data.sources.navsim import formats  # noqa: E402
from gfexp.data.sources.navsim.fixtures import write_fixture  # noqa: E402
from gfexp.data.sources.navsim.source import convert, NavsimConfig  # noqa: E402
from gfexp.errors import UserError  # noqa: E402


def _cfg(fx, root, **extra):
    return DataConfig(source="navsim", preset=extra.pop("preset", "tiny"), root=str(root), navsim={
        "logs": str(fx.logs), "sensor_blobs": str(extra.pop("sensor_blobs", fx.sensor_blobs)), "maps": str(fx.maps),
        "splits": {"test": {"data_split": "test", "scene_filter": str(fx.scene_filter)}}, "jobs": 1, **extra})


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    base = tmp_path_factory.mktemp("navsim")
    fx = write_fixture(base / "navsim", scenes=2, seed=0)
    cfg = _cfg(fx, base / "data")
    ds = source_of(cfg).open(cfg, "test")
    return fx, cfg, ds


def test_features_and_targets_come_back(world):
    fx, _, ds = world
    assert ds.tokens == list(fx.records)  # log order, scene order
    for i, token in enumerate(ds.tokens):
        f, t = ds[i]
        f0, t0 = fx.samples[token]
        cam = (f.camera - f0.camera).abs()
        assert float(cam.mean()) < 0.03 and float(cam.quantile(0.95)) < 0.1  # JPEG + resampling
        np.testing.assert_allclose(f.lidar2img.numpy(), f0.lidar2img.numpy(), rtol=1e-5, atol=1e-3)
        assert float((f.lidar_bev == f0.lidar_bev).float().mean()) > 0.999  # float32 PCD rounding
        np.testing.assert_allclose(f.status.numpy(), f0.status.numpy(), atol=1e-5)
        np.testing.assert_allclose(t.trajectory.numpy(), t0.trajectory.numpy(), atol=1e-5)
        # The world's roads lie on cell edges, so 1e-9 m of reprojection flips centreline cells
        assert float((t.bev_semantic == t0.bev_semantic).float().mean()) > 0.95
        assert bool((t.agents_mask == t0.agents_mask).all())
        np.testing.assert_allclose(t.agents.numpy(), t0.agents.numpy(), atol=1e-4)


def test_records_and_the_experts_epdms_are_unchanged(world):
    from gfexp.eval.pdm import aggregate, human_plan, score_split

    fx, _, ds = world
    got = [ds.record(t) for t in ds.tokens]
    want = [fx.records[t] for t in ds.tokens]
    for g, w in zip(got, want):
        assert g.prev_token == w.prev_token and g.command == w.command
        assert [lid - 1 for lid in g.route] == list(w.route)  # lane fid = world id + 1
        assert len(g.map.lights) == len(w.map.lights)
        np.testing.assert_array_equal(g.light_states[:, ::5], w.light_states[:, ::5])  # at the 2 Hz frames
        shift = g.ego_pose[:2] - w.ego_pose[:2]
        np.testing.assert_allclose(g.ego_log[::5, :3] - [*shift, 0], w.ego_log[::5, :3], atol=1e-6)
    a = aggregate(score_split(got, [human_plan(r) for r in got]))
    b = aggregate(score_split(want, [human_plan(r) for r in want]))
    for key in ("epdms", "pdms", "nc", "dac", "ttc", "ep"):
        assert a[key] == pytest.approx(b[key], abs=1e-6), key


def test_the_files_have_navsims_layout(world):
    fx, _, _ = world
    logs = sorted((fx.logs / "test").glob("*.pkl"))
    frames = formats.load_log(logs[0])
    assert len(frames) == 15 and isinstance(frames, list)
    fr = frames[3]
    assert set(formats.FRAME_KEYS) <= set(fr)
    assert np.asarray(fr["can_bus"]).shape == (18,) and len(fr["ego2global_rotation"]) == 4
    assert np.asarray(fr["driving_command"]).shape == (4,) and len(fr["ego_dynamic_state"]) == 4
    assert set(fr["cams"]) == set(formats.CAM_CHANNELS)
    cam = fr["cams"]["CAM_F0"]
    assert set(cam) == set(formats.CAM_KEYS) and np.asarray(cam["cam_intrinsic"]).shape == (3, 3)
    assert np.asarray(cam["sensor2lidar_rotation"]).shape == (3, 3)
    assert cam["data_path"] == f"{fr['log_name']}/CAM_F0/{fr['token']}.jpg"
    assert fr["lidar_path"] == f"{fr['log_name']}/MergedPointCloud/{fr['token']}.pcd"
    anns = fr["anns"]
    assert set(anns) == set(formats.ANN_KEYS) and np.asarray(anns["gt_boxes"]).shape[1] == 7
    assert all(isinstance(t, (list, tuple)) and len(t) == 2 for t in fr["traffic_lights"])
    assert [f["frame_idx"] for f in frames] == list(range(15))
    assert formats.read_jpeg(fx.sensor_blobs / "test" / cam["data_path"]).shape == (1080, 1920, 3)
    assert formats.read_pcd((fx.sensor_blobs / "test" / fr["lidar_path"]).read_bytes()).shape[0] == 6
    import pyogrio

    versions = json.loads((fx.maps / "nuplan-maps-v1.0.json").read_text())
    location = fr["map_location"]
    gpkg = fx.maps / location / versions[location]["version"] / "map.gpkg"
    layers = {str(n) for n, _ in pyogrio.list_layers(gpkg)}
    assert {"meta", "lanes_polygons", "baseline_paths", "lane_connectors", "lane_groups_polygons",
            "gen_lane_connectors_scaled_width_polygons", "stop_polygons", "intersections"} <= layers
    meta = pyogrio.read_info(gpkg, layer="lanes_polygons")
    assert meta["crs"] == "EPSG:4326"
    data = formats.load_cache_file(formats.cache_path(fx.cache, fr["log_name"], fr["token"], "transfuser_feature"),
                                   trusted=True)
    assert {k: tuple(v.shape) for k, v in data.items()} == formats.FEATURE_KEYS
    data = formats.load_cache_file(formats.cache_path(fx.cache, fr["log_name"], fr["token"], "transfuser_target"),
                                   trusted=True)
    assert {k: tuple(v.shape) for k, v in data.items()} == formats.TARGET_KEYS
    spec = formats.load_scene_filter(fx.scene_filter)
    assert (spec.num_history_frames, spec.num_future_frames, spec.frame_interval) == (4, 10, 1)
    assert pickle.loads(logs[0].read_bytes())[3]["token"] == fr["token"]


def test_the_folder_is_content_addressed_and_reused(world, tmp_path):
    fx, cfg, ds = world
    manifest = json.loads((ds.path / MANIFEST).read_text())
    assert manifest["complete"] and manifest["source"] == "navsim" and manifest["missing"] == {}
    assert set(manifest["files"]) == {f"{s}/{t}.npz" for t in ds.tokens for s in ("samples", "records")}
    nc = NavsimConfig.model_validate(cfg.navsim)
    assert convert(nc, "tiny", "test", cfg.root, quiet=True) == ds.path  # reused, nothing converted
    other = tmp_path / "filter.yaml"
    other.write_text(fx.scene_filter.read_text() + "\n# edited\n")
    nc2 = nc.model_copy(update={"splits": {"test": nc.splits["test"].model_copy(update={"scene_filter": str(other)})}})
    from gfexp.data.sources.navsim.source import dataset_folder

    assert dataset_folder(nc2, "tiny", "test", cfg.root)[0] != ds.path
    assert dataset_folder(nc.model_copy(update={"jobs": 2}), "tiny", "test", cfg.root)[0] == ds.path
    assert dataset_folder(nc, "paper", "test", cfg.root)[0] != ds.path


def test_parallel_conversion_gives_the_same_files(world, tmp_path):
    fx, cfg, ds = world
    par = _cfg(fx, tmp_path / "par", jobs=2)
    folder = source_of(par).ensure(par, "test")
    a, b = (json.loads((f / MANIFEST).read_text()) for f in (folder, ds.path))
    assert a["tokens"] == b["tokens"]
    assert {k: v[0] for k, v in a["files"].items() if k.startswith("samples/")} == \
        {k: v[0] for k, v in b["files"].items() if k.startswith("samples/")}


def test_a_bad_navsim_block_names_its_key():
    from gfexp.config import load_experiment

    block = {"logs": "l", "sensor_blobs": "s", "maps": "m", "splits": {}}
    with pytest.raises(UserError, match="data.navsim.logz.*did you mean 'logs'"):
        load_experiment({"data": {"source": "navsim", "navsim": {**block, "logz": 1}}})
    with pytest.raises(UserError, match="data.navsim.max_missing_fraction"):
        load_experiment({"data": {"source": "navsim", "navsim": {**block, "max_missing_fraction": 2}}})


def test_a_damaged_sample_is_converted_again(world, tmp_path):
    fx, cfg, ds = world
    folder = tmp_path / "copy"
    shutil.copytree(ds.path, folder)
    sample = folder / "samples" / f"{ds.tokens[1]}.npz"
    raw = bytearray(sample.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    sample.write_bytes(bytes(raw))
    again = SampleDataset(folder)
    f, _ = again[1]
    f0, _ = ds[1]
    assert bool((f.camera == f0.camera).all())


def test_a_deleted_record_is_converted_again_on_open(world, tmp_path):
    fx, cfg, ds = world
    copy = _cfg(fx, tmp_path / "data")
    folder = source_of(copy).ensure(copy, "test")
    record = folder / "records" / f"{ds.tokens[2]}.npz"
    want = record.read_bytes()
    record.unlink()
    assert source_of(copy).ensure(copy, "test") == folder
    assert record.read_bytes() == want


def test_missing_sensor_files_are_listed_or_an_error(world, tmp_path):
    fx, _, ds = world
    blobs = tmp_path / "blobs"
    shutil.copytree(fx.sensor_blobs, blobs)
    gone = next(iter(sorted(blobs.rglob("CAM_F0/*.jpg"))))
    gone.unlink()
    cfg = _cfg(fx, tmp_path / "data", sensor_blobs=blobs, max_missing_fraction=0.5)
    folder = source_of(cfg).ensure(cfg, "test")
    manifest = json.loads((folder / MANIFEST).read_text())
    assert list(manifest["missing"]) == [gone.stem] and gone.stem not in manifest["tokens"]
    assert len(manifest["tokens"]) == len(ds.tokens) - 1
    strict = _cfg(fx, tmp_path / "data2", sensor_blobs=blobs, max_missing_fraction=0.0)
    with pytest.raises(UserError, match="lack sensor files"):
        source_of(strict).ensure(strict, "test")


def test_trusted_cache_gives_navsims_own_features(world, tmp_path):
    fx, _, _ = world
    cfg = _cfg(fx, tmp_path / "data", preset="paper", trusted_cache=str(fx.cache))
    ds = source_of(cfg).open(cfg, "test")
    token = ds.tokens[0]
    f, t = ds[0]
    fr = next(fr for fr in formats.load_log(sorted((fx.logs / "test").glob("*.pkl"))[0]) if fr["token"] == token)
    feat = formats.load_cache_file(formats.cache_path(fx.cache, fr["log_name"], token, "transfuser_feature"), trusted=True)
    np.testing.assert_array_equal(f.lidar_bev.numpy(), feat["lidar_feature"].numpy())
    assert tuple(f.camera.shape) == (3, 3, 256, 448) and tuple(t.bev_semantic.shape) == (128, 256)
    with pytest.raises(UserError, match="paper"):
        bad = _cfg(fx, tmp_path / "d3", preset="tiny", trusted_cache=str(fx.cache))
        source_of(bad).check(bad)


def test_gfexp_eval_scores_navsim_scenes(world, tmp_path, capsys):
    import yaml

    from gfexp.cli import main

    fx, cfg, ds = world
    path = tmp_path / "navsim.yaml"
    path.write_text(yaml.safe_dump({"data": cfg.model_dump(mode="json", exclude_defaults=True)}))
    assert main(["eval", "--planner", "expert", "--config", str(path), "--out", str(tmp_path / "ev"), "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    from gfexp.eval.pdm import aggregate, human_plan, score_split

    want = aggregate(score_split([fx.records[t] for t in ds.tokens], [human_plan(fx.records[t]) for t in ds.tokens]))
    assert metrics["scenes"] == len(ds.tokens)
    assert metrics["epdms"] == pytest.approx(want["epdms"], abs=1e-6)
