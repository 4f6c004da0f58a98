"""Sweep expansion (grid x zip x variants x seeds minus exclude) and run ids."""

from __future__ import annotations

import json

import pytest

from gfexp.cli import main as cli
from gfexp.config import ExperimentConfig, load_experiment, resolved_dict
from gfexp.sweep import load_sweep, run_id

SPEC = {
    "imports": ["orch_jobs"],
    "base": {"job": "echo", "train": {"epochs": 1}},
    "grid": {"train.lr": [0.1, 0.2]},
    "zip": {"sched": {"train.epochs": [1, 2], "train.warmup_epochs": [0, 1], "labels": ["short", "long"]}},
    "variants": {"mlp": {"model.head.name": "mlp"}, "cascade": {"model.head.name": "cascade"}},
    "seeds": [0, 1],
    "exclude": [{"sched": "long", "variant": "mlp"}, {"train.lr": 0.2, "seed": 1}],
}

# Written out by hand: 2 x 2 x 2 x 2 = 16 runs, minus 4 (long+mlp), minus 4 (lr 0.2 + seed 1),
# plus the one run both rules remove (lr 0.2, long, mlp, seed 1) = 9.
EXPECTED = [
    ("0.1", "short", "mlp", "0"), ("0.1", "short", "mlp", "1"),
    ("0.1", "short", "cascade", "0"), ("0.1", "short", "cascade", "1"),
    ("0.1", "long", "cascade", "0"), ("0.1", "long", "cascade", "1"),
    ("0.2", "short", "mlp", "0"), ("0.2", "short", "cascade", "0"),
    ("0.2", "long", "cascade", "0"),
]


def test_expansion_matches_hand_listed_runs():
    sweep = load_sweep(SPEC, file="s.yaml")
    assert list(sweep.axes) == ["train.lr", "sched", "variant", "seed"]
    got = [tuple(r.axes.values()) for r in sweep.runs]
    assert got == EXPECTED
    long_cascade = sweep.runs[4]
    assert long_cascade.overrides == {"train.lr": 0.1, "train.epochs": 2, "train.warmup_epochs": 1,
                                      "model.head.name": "cascade", "seed": 0, "train.seed": 0}
    cfg = long_cascade.config
    assert (cfg["train"]["lr"], cfg["train"]["epochs"], cfg["train"]["warmup_epochs"]) == (0.1, 2, 1)
    assert (cfg["model"]["head"]["name"], cfg["seed"], cfg["train"]["seed"]) == ("cascade", 0, 0)
    assert cfg["imports"] == ["orch_jobs"]
    assert len({r.id for r in sweep.runs}) == 9


def test_zip_without_labels_names_levels_by_values():
    sweep = load_sweep({**SPEC, "zip": {"sched": {"train.epochs": [1, 2]}}, "exclude": []}, file="s.yaml")
    assert sweep.axes["sched"] == ["train.epochs=1", "train.epochs=2"]


def test_run_id_is_stable_and_sensitive():
    base = resolved_dict(load_experiment({"train": {"lr": 1e-3}}))
    same = resolved_dict(load_experiment({"train": {"lr": 0.001}, "name": "renamed"}))
    workers = resolved_dict(load_experiment({"train": {"lr": 1e-3, "num_workers": 4},
                                             "data": {"num_workers": 2, "root": "/elsewhere"}}))
    assert run_id(base) == run_id(same) == run_id(workers)  # name and worker counts don't count
    reordered = json.loads(json.dumps(base, sort_keys=True))  # key order must not matter
    assert run_id(reordered) == run_id(base)
    assert len(run_id(base)) == 16 and int(run_id(base), 16) >= 0
    changed = {
        "lr": {"train": {"lr": 2e-3}},
        "seed": {"train": {"lr": 1e-3}, "seed": 1},
        "fusion": {"train": {"lr": 1e-3}, "model": {"fusion": {"name": "bev"}}},
        "param": {"train": {"lr": 1e-3}, "model": {"fusion": {"name": "gaussian",
                                                              "params": {"num_gaussians": 64}}}},
        "eval": {"train": {"lr": 1e-3}, "eval": {"miou": False}},
    }
    ids = {k: run_id(resolved_dict(load_experiment(v))) for k, v in changed.items()}
    assert len(set(ids.values())) == len(ids) and run_id(base) not in ids.values()


def test_the_same_run_from_two_sweeps_has_one_id():
    a = load_sweep({**SPEC, "exclude": []}, file="a.yaml")
    b = load_sweep({"imports": ["orch_jobs"], "base": {"job": "echo", "train": {"lr": 0.2}},
                    "zip": {"z": {"train.epochs": [2], "train.warmup_epochs": [1]}},
                    "grid": {"model.head.name": ["mlp"]}, "seeds": [1]}, file="b.yaml")
    target = next(r for r in a.runs if tuple(r.axes.values()) == ("0.2", "long", "mlp", "1"))
    assert b.runs[0].id == target.id


def test_dry_run_lists_every_run_and_starts_nothing(write_sweep, tmp_path, capsys):
    path = write_sweep(SPEC)
    assert cli(["run", str(path), "--dry-run"]) == 0
    out = capsys.readouterr().out
    sweep = load_sweep(path)
    for run in sweep.runs:
        line = next(line for line in out.splitlines() if run.id in line)
        assert "new" in line and f"train.lr={run.overrides['train.lr']}" in line
    assert "9 new" in out
    assert not (tmp_path / "store").exists()


@pytest.mark.parametrize("seeds,expected", [(None, ["5"]), ([3, 4], ["3", "4"])])
def test_seeds_default_to_the_base_seed(seeds, expected):
    spec = {"imports": ["orch_jobs"], "base": {"job": "echo", "seed": 5}}
    if seeds is not None:
        spec["seeds"] = seeds
    sweep = load_sweep(spec, file="s.yaml")
    assert [r.axes["seed"] for r in sweep.runs] == expected
    assert [r.config["seed"] for r in sweep.runs] == [int(s) for s in expected]


def test_a_config_states_only_its_delta_over_the_defaults():
    cfg = load_experiment({"model": {"fusion": {"params": {"num_gaussians": 64}}}})
    assert (cfg.model.fusion.name, cfg.model.fusion.params) == ("gaussian", {"num_gaussians": 64})
    defaults = ExperimentConfig()
    assert cfg.model.head == defaults.model.head and cfg.train == defaults.train  # the rest stays
    other = load_experiment({"model": {"fusion": {"name": "bev"}}})
    assert (other.model.fusion.name, other.model.fusion.params) == ("bev", {})
