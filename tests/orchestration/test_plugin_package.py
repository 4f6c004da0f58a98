"""examples/plugin_fusion is a pip-installable package whose fusion backend a sweep then uses."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import yaml

from gfexp.store import Store

REPO = Path(__file__).resolve().parents[2]


def _gfexp(*args: str, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gfexp.cli", *args], capture_output=True, text=True,
                          env=env, timeout=300)


def test_installed_plugin_backend_is_found_and_runs(tmp_path):
    target = tmp_path / "site"
    pip = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                          "--no-build-isolation", "--target", str(target),
                          str(REPO / "examples" / "plugin_fusion")], capture_output=True, text=True)
    assert pip.returncode == 0, pip.stderr
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(target), env.get("PYTHONPATH", "")])

    listing = _gfexp("plugins", "--kind", "fusion", env=env)
    assert listing.returncode == 0, listing.stderr
    line = next(x for x in listing.stdout.splitlines() if "lidar_only" in x)
    assert "entry point gfexp_plugin_fusion.lidar_only:LidarOnlyFusion (gfexp-plugin-fusion)" in line

    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump({
        "imports": ["orch_jobs"], "store": str(tmp_path / "store"),
        "base": {"job": "planner_forward", "model": {"head": {"name": "mlp"}}},
        "grid": {"model.fusion.name": ["lidar_only"], "model.fusion.params.dim": [16, 32]},
        "engine": {"jobs": 2}}))
    run = _gfexp("run", str(sweep), env=env)
    assert run.returncode == 0, run.stdout + run.stderr
    store = Store(tmp_path / "store")
    metrics = [store.metrics(e.id) for e in store.scan()]
    # tiny preset: 64-cell LiDAR grid, stage -2 of the tiny CNN has stride 16 -> 4 x 4 tokens
    assert [m["tokens"] for m in metrics] == [16.0, 16.0]
    assert len({m["params"] for m in metrics}) == 2  # the dim knob reached the plugin's constructor

    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"imports": ["orch_jobs"], "store": str(tmp_path / "store"),
                                   "base": {"job": "planner_forward"},
                                   "grid": {"model.fusion.params.levle": [1]},
                                   "variants": {"lidar": {"model.fusion.name": "lidar_only"}}}))
    rejected = _gfexp("run", str(bad), env=env)
    assert rejected.returncode == 2
    assert "key 'model.fusion.params.levle': unknown key" in rejected.stderr
    assert "did you mean 'level'" in rejected.stderr
    assert json.loads((store.root / "sweeps" / "sweep.json").read_text())["sweep"] == "sweep"
