"""The ray engine against a local Ray instance (one per test session)."""

from __future__ import annotations

from gfexp.cli import main as cli
from gfexp.store import Store
from gfexp.sweep import load_sweep


def test_ray_engine_runs_each_run_as_a_task_and_records_failures(ray_local, write_sweep, tmp_path,
                                                                 ledger):
    path = write_sweep({"imports": ["orch_jobs"], "base": {"job": "echo", "train": {"epochs": 1}},
                        "variants": {"a": {"train.lr": 0.001}, "b": {"train.lr": 0.004},
                                     "bad": {"job": "raise"}},
                        "engine": {"name": "ray", "jobs": 2}, "resources": {"cpus": 1}})
    assert cli(["run", str(path), "--no-table"]) == 1
    sweep, store = load_sweep(path), Store(tmp_path / "store")
    by_variant = {r.axes["variant"]: r for r in sweep.runs}
    assert store.metrics(by_variant["a"].id)["score"] == 0.001 * 1000 + 1
    assert store.metrics(by_variant["b"].id)["score"] == 0.004 * 1000 + 1
    bad = store.status(by_variant["bad"].id)
    assert (bad["state"], bad["error"], bad["engine"]) == ("failed", "RuntimeError: planned failure of seed 0", "ray")
    assert ray_local.is_initialized()  # the engine used the session's instance and left it running
    # a rerun on the same instance skips the done runs and retries only the failed one
    assert cli(["run", str(path), "--no-table"]) == 1
    assert len(ledger()) == 2 and store.status(by_variant["bad"].id)["attempts"] == 2
