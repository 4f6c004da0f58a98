"""`gfexp navsim predict|export`: per-token (8, 3) trajectories and NAVSIM's submission pickle
layout, checked by unpickling with stand-in navsim / nuplan modules (navsim cannot be installed)."""

import json
import pickle
import sys
import types
from dataclasses import dataclass

import numpy as np
import pytest

from gfexp.integrations.navsim_export import read_predictions, write_predictions, write_submission

META = {"team_name": "t", "authors": "a", "email": "e@x", "institution": "i", "country / region": "c"}


@pytest.fixture()
def stand_in_navsim(monkeypatch):
    """Modules under navsim's and nuplan's names, as NAVSIM's environment would provide them."""
    @dataclass
    class TrajectorySampling:
        num_poses: int = None
        time_horizon: float = None
        interval_length: float = None

    @dataclass
    class Trajectory:
        poses: np.ndarray
        trajectory_sampling: TrajectorySampling = None

    mods = {}
    for name, cls in (("navsim.common.dataclasses", Trajectory),
                      ("nuplan.planning.simulation.trajectory.trajectory_sampling", TrajectorySampling)):
        mod = types.ModuleType(name)
        cls.__module__, cls.__qualname__ = name, cls.__name__
        setattr(mod, cls.__name__, cls)
        mods[name] = mod
    return mods


def _load_with(mods, data: bytes):
    mods = dict(mods)
    for name in list(mods):
        parts = name.split(".")
        for k in range(1, len(parts)):
            mods.setdefault(".".join(parts[:k]), types.ModuleType(".".join(parts[:k])))
    saved = {k: sys.modules.get(k) for k in mods}
    sys.modules.update(mods)
    try:
        return pickle.loads(data)
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


def _preds(tmp_path, n=3, second=0):
    rng = np.random.default_rng(0)
    first = {f"tok{i}": rng.normal(size=(8, 3)) for i in range(n)}
    sec = {f"syn{i}": rng.normal(size=(8, 3)) for i in range(second)}
    return write_predictions(tmp_path / "p.json", first, sec, navsim_split="navhard" if second else "navtest"), first


@pytest.mark.parametrize("version", ["v2", "v1.1"])
def test_submission_pickle_layout(tmp_path, stand_in_navsim, version):
    path, first = _preds(tmp_path, second=2 if version == "v2" else 0)
    out = write_submission(tmp_path / "s.pkl", read_predictions(path), version=version, metadata=META)
    assert "navsim.common.dataclasses" not in sys.modules  # the stand-ins are gone after the dump
    sub = _load_with(stand_in_navsim, out.read_bytes())
    stages = ["first_stage_predictions", "second_stage_predictions"] if version == "v2" else ["predictions"]
    assert list(sub) == list(META) + stages
    assert all(isinstance(sub[s], list) and len(sub[s]) == 1 and isinstance(sub[s][0], dict) for s in stages)
    traj = sub[stages[0]][0]["tok1"]
    assert type(traj).__module__ == "navsim.common.dataclasses" and type(traj).__name__ == "Trajectory"
    assert traj.poses.shape == (8, 3) and traj.poses.dtype == np.float32
    np.testing.assert_allclose(traj.poses, first["tok1"], rtol=1e-6)
    ts = traj.trajectory_sampling
    assert (ts.num_poses, ts.time_horizon, ts.interval_length) == (8, 4.0, 0.5)
    if version == "v2":
        assert sorted(sub["second_stage_predictions"][0]) == ["syn0", "syn1"]


def _write_config(fx, path, root) -> None:
    """An experiment YAML reading the fixture's test split through the navsim source."""
    import yaml

    cfg = {"data": {"source": "navsim", "preset": "tiny", "root": str(root), "navsim": {
        "logs": str(fx.logs), "sensor_blobs": str(fx.sensor_blobs), "maps": str(fx.maps), "jobs": 1,
        "splits": {"test": {"data_split": "test", "scene_filter": str(fx.scene_filter)}}}}}
    path.write_text(yaml.safe_dump(cfg))


def test_predict_writes_8x3_per_token(tmp_path, capsys):
    pytest.importorskip("pyogrio")
    from gfexp.cli import main
    from gfexp.data.sources.navsim.fixtures import write_fixture

    fx = write_fixture(tmp_path / "fx", scenes=1)
    _write_config(fx, tmp_path / "c.yaml", tmp_path / "data")
    out = tmp_path / "pred.json"
    assert main(["navsim", "predict", "--planner", "constant_velocity", "--config", str(tmp_path / "c.yaml"),
                 "--out", str(out)]) == 0
    preds = json.loads(out.read_text())
    assert sorted(preds["first_stage"]) == sorted(fx.records)
    assert all(np.asarray(p).shape == (8, 3) for p in preds["first_stage"].values())
    assert preds["sampling"] == {"num_poses": 8, "time_horizon": 4.0, "interval_length": 0.5}
    sub = tmp_path / "sub.pkl"
    assert main(["navsim", "export", str(out), "--team-name", "t", "--authors", "a", "--email", "e",
                 "--institution", "i", "--country", "c", "--out", str(sub)]) == 0
    assert sub.is_file()


def test_navhard_second_stage_from_synthetic_scenes(tmp_path):
    pytest.importorskip("pyogrio")

    from gfexp.cli import main
    from gfexp.data.sources.navsim.fixtures import write_fixture, write_synthetic_scenes
    from gfexp.data.sources.navsim.synthetic_scenes import Inert, load_synthetic_scene

    fx = write_fixture(tmp_path / "fx", scenes=1, cache=False)
    pairs = write_synthetic_scenes(fx, tmp_path / "synthetic_scene_pickles")
    scene = load_synthetic_scene(next(iter(sorted((tmp_path / "synthetic_scene_pickles").glob("*.pkl")))))
    assert isinstance(scene["extended_traffic_light_data"][0], Inert)  # a nuPlan object, never built
    _write_config(fx, tmp_path / "c.yaml", tmp_path / "data")
    out = tmp_path / "pred.json"
    assert main(["navsim", "predict", "--planner", "standstill", "--config", str(tmp_path / "c.yaml"),
                 "--navsim-split", "navhard", "--synthetic-scenes", str(tmp_path / "synthetic_scene_pickles"),
                 "--synthetic-sensor-blobs", str(fx.sensor_blobs / "test"), "--out", str(out)]) == 0
    preds = json.loads(out.read_text())
    assert sorted(preds["second_stage"]) == sorted(pairs)
    for syn, original in pairs.items():  # the same current frame: the same plan (standstill: no records)
        np.testing.assert_allclose(preds["second_stage"][syn], preds["first_stage"][original], atol=1e-6)
