"""A smoke test on real NAVSIM data: runs only when GFEXP_NAVSIM_ROOT names a folder holding
navsim_logs/, sensor_blobs/ and maps/ (docs/navsim.md). GFEXP_NAVSIM_SPLIT picks the data split
(default test); two scenes of its first log are converted and checked against the contract."""

import os
from pathlib import Path

import pytest

ROOT = os.environ.get("GFEXP_NAVSIM_ROOT")
pytestmark = pytest.mark.skipif(not ROOT, reason="GFEXP_NAVSIM_ROOT is not set (no real NAVSIM data here)")


def test_two_real_scenes_convert_to_the_contract(tmp_path):
    pytest.importorskip("pyogrio")
    from gfexp.data.config import DataConfig
    from gfexp.data.contract import Preset
    from gfexp.data.sources.base import source_of
    from gfexp.data.sources.navsim import formats

    root = Path(ROOT)
    split = os.environ.get("GFEXP_NAVSIM_SPLIT", "test")
    first = sorted((root / "navsim_logs" / split).glob("*.pkl"))[0].stem
    formats.dump_scene_filter({"num_history_frames": 4, "num_future_frames": 10, "frame_interval": 1,
                               "has_route": True, "max_scenes": 2, "log_names": [first]}, tmp_path / "f.yaml")
    cfg = DataConfig(source="navsim", preset="paper", root=str(tmp_path / "data"), navsim={
        "logs": str(root / "navsim_logs"), "sensor_blobs": str(root / "sensor_blobs"), "maps": str(root / "maps"),
        "splits": {"test": {"data_split": split, "scene_filter": str(tmp_path / "f.yaml")}}, "jobs": 1,
        "max_missing_fraction": 1.0})
    ds = source_of(cfg).open(cfg, "test")
    assert 1 <= len(ds) <= 2
    f, t = ds[0]
    f.validate(Preset.get("paper"))
    t.validate(Preset.get("paper"))
    rec = ds.record(ds.tokens[0])
    assert rec.map.lanes and rec.route
