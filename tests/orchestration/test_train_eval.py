"""The default job end to end: one tiny run trained, evaluated and recorded by `gfexp run`."""

from __future__ import annotations

import csv
import json

from gfexp.cli import main as cli
from gfexp.store import Store
from gfexp.sweep import load_sweep


def tiny_base(tmp_path) -> dict:
    """One tiny flatten + mlp run: one training step on 2 scenes, scored on 2."""
    return {"data": {"preset": "tiny", "train_scenes": 2, "val_scenes": 1, "test_scenes": 2,
                     "root": str(tmp_path / "data")},
            "model": {"fusion": {"name": "flatten", "params": {"dim": 32, "n_layer": 1}}, "head": {"name": "mlp"}},
            "train": {"epochs": 1, "batch_size": 2, "max_steps_per_epoch": 1, "warmup_epochs": 0}}


def test_train_eval_run_writes_every_file_of_the_store(write_sweep, tmp_path, capsys):
    path = write_sweep({
        "base": tiny_base(tmp_path),
        "metrics": [{"name": "epdms", "goal": "max"}],
        "table": {"metrics": ["epdms"], "extras": ["params_m"], "scale": {"epdms": 100}}})
    assert cli(["run", str(path)]) == 0
    out = capsys.readouterr().out
    run = load_sweep(path).runs[0]
    store = Store(tmp_path / "store")
    run_dir = store.run_dir(run.id)
    assert store.status(run.id)["state"] == "done"
    for name in ("config.yaml", "env.json", "log.txt", "checkpoint.pt", "scenes.csv", "metrics.json",
                 "scalars.csv"):
        assert (run_dir / name).is_file(), name
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert 0.0 <= metrics["epdms"] <= 1.0 and 0.0 <= metrics["pdms"] <= 1.0
    assert metrics["params_m"] > 0.1
    with open(run_dir / "scenes.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == metrics["scenes"] and rows[0]["token"]
    # the table printed at the end shows this run's EPDMS in percent
    assert f"| {metrics['epdms'] * 100:.2f} | {metrics['params_m']:.2f} | 1 |" in out


def test_inference_cost_grows_with_the_backend_width():
    from gfexp.config import load_experiment
    from gfexp.eval.cost import inference_cost

    def cost(dim: int) -> dict[str, float]:
        cfg = load_experiment({"model": {"fusion": {"name": "flatten", "params": {"dim": dim, "n_layer": 1}},
                                         "head": {"name": "mlp"}}})
        return inference_cost(cfg, runs=2)

    small, large = cost(32), cost(128)
    assert 0 < small["flops_g"] < large["flops_g"]
    assert small["macs_g"] == small["flops_g"] / 2  # the paper's "GFLOPs" are MACs
    assert small["latency_ms"] > 0 and large["latency_ms"] > 0


def test_a_table_of_costs_measures_them_once_for_runs_trained_without_and_never_retrains(write_sweep, tmp_path,
                                                                                         capsys):
    spec = {"base": tiny_base(tmp_path), "metrics": [{"name": "epdms", "goal": "max"}]}
    plain = write_sweep({**spec, "table": {"metrics": ["epdms"], "scale": {"epdms": 100}}}, "plain.yaml")
    assert cli(["run", str(plain)]) == 0  # trained by a sweep whose table shows no cost
    (run,) = load_sweep(plain).runs
    store = Store(tmp_path / "store")
    assert "macs_g" not in store.metrics(run.id) and not (store.run_dir(run.id) / "eval").exists()

    costs = write_sweep({**spec, "table": {"metrics": ["epdms"], "extras": ["macs_g", "latency_ms"],
                                           "scale": {"epdms": 100}, "digits": 4}}, "costs.yaml")
    assert [r.id for r in load_sweep(costs).runs] == [run.id]
    capsys.readouterr()
    assert cli(["run", str(costs)]) == 0
    out = capsys.readouterr().out
    assert "measuring the inference cost" in out and store.status(run.id)["attempts"] == 1  # not retrained
    (record,) = (store.run_dir(run.id) / "eval").iterdir()
    figures = json.loads((record / "metrics.json").read_text())
    definition = json.loads((record / "eval.json").read_text())
    assert definition["kind"] == "inference_cost" and definition["model"] == run.config["model"]
    assert definition["measured_on"]["cpu_count"] >= 1  # where it was timed
    assert figures["macs_g"] == figures["flops_g"] / 2 > 0 and figures["latency_ms"] > 0
    own = store.metrics(run.id)
    assert f"| {own['epdms'] * 100:.4f} | {figures['macs_g']:.4f} |" in out  # the table shows the record

    files = {p: p.read_bytes() for p in sorted(store.run_dir(run.id).rglob("*")) if p.is_file()}
    assert cli(["run", str(costs)]) == 0  # measured once: nothing new, nothing rewritten
    assert "measuring" not in capsys.readouterr().out
    assert {p: p.read_bytes() for p in files} == files


def test_an_evals_axis_evaluates_the_trained_run_again_and_a_rerun_changes_nothing(write_sweep, tmp_path,
                                                                                   capsys):
    path = write_sweep({
        "base": tiny_base(tmp_path),
        "evals": {"postproc": {"eval.postproc": [None, "smooth"], "labels": ["none", "smooth"]}},
        "metrics": [{"name": "epdms", "goal": "max"}],
        "table": {"metrics": ["epdms"], "extras": ["params_m"], "scale": {"epdms": 100}}})
    assert cli(["run", str(path)]) == 0
    out = capsys.readouterr().out
    (run,) = load_sweep(path).runs  # one training, two evaluations
    run_dir = Store(tmp_path / "store").run_dir(run.id)
    (record,) = [p for p in (run_dir / "eval").iterdir()]
    own, smoothed = (json.loads((d / "metrics.json").read_text()) for d in (run_dir, record))
    assert json.loads((record / "eval.json").read_text())["eval"]["postproc"] == "smooth"
    assert f"| none | {own['epdms'] * 100:.2f} | {own['params_m']:.2f} | 1 |" in out
    assert f"| smooth | {smoothed['epdms'] * 100:.2f} | {own['params_m']:.2f} | 1 |" in out
    files = {p: p.read_bytes() for p in sorted(run_dir.rglob("*")) if p.is_file() and p.name != ".lock"}
    assert cli(["run", str(path)]) == 0  # nothing left to train or evaluate
    assert "evaluating" not in capsys.readouterr().out
    assert {p: p.read_bytes() for p in files} == files
    assert sorted(p for p in run_dir.rglob("*") if p.is_file() and p.name != ".lock") == list(files)
    assert Store(tmp_path / "store").status(run.id)["attempts"] == 1
