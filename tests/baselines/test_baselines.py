"""The baseline planners (baselines/gfexp_baselines, PLANNER registry) on a tiny generated split."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from gfexp.cli import main as cli
from gfexp.config import ExperimentConfig, dump_yaml, load_experiment, resolved_dict
from gfexp.configbase import Component
from gfexp.data.config import DataConfig
from gfexp.data.contract import collate
from gfexp.data import open_split
from gfexp.data.records import CURRENT_INDEX, Ego
from gfexp.errors import UserError
from gfexp.eval.commands import score_plans
from gfexp.eval.pdm import score_split
from gfexp.eval.planners import build_planner, ego_history, evaluate_planner, plan_split
from gfexp.registry import JOB, PLANNER

REPO = Path(__file__).resolve().parents[2]
BASELINES = ("standstill", "constant_velocity", "ego_mlp", "pdm_closed", "expert")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A tiny train split (3 scenes) and a test split of 4 scenes of mixed kinds (8 tokens)."""
    root = tmp_path_factory.mktemp("baselines")
    cfg = ExperimentConfig(data=DataConfig(root=str(root / "data"), train_scenes=3, test_scenes=4))
    train = open_split(cfg.data, "train")
    test = open_split(cfg.data, "test")
    return cfg, train, test, root


def planned(name: str, data, **params) -> np.ndarray:
    cfg, train, test, _ = data
    planner = build_planner(Component(name=name, params=params), seed=cfg.seed, eval_cfg=cfg.eval)
    if planner.learns:
        planner.fit(train)
    return plan_split(planner, test, batch_size=3)


@pytest.fixture(scope="module")
def scores(data, tmp_path_factory):
    """Metrics of every baseline with its default params, through `evaluate_planner`."""
    cfg, _, _, root = data
    return {name: evaluate_planner(cfg, root / "out" / name, planner=Component(name=name)) for name in BASELINES}


def test_the_five_baselines_are_entry_point_plugins(capsys):
    assert set(BASELINES) <= set(PLANNER.names())
    assert all(PLANNER.origins()[n].startswith("entry point gfexp_baselines.") for n in BASELINES)
    assert cli(["plugins", "--kind", "planner"]) == 0
    assert "entry point gfexp_baselines.constant_velocity:ConstantVelocity" in capsys.readouterr().out


@pytest.mark.parametrize("name", BASELINES)
def test_every_baseline_plans_finite_trajectories(name, data):
    plans = planned(name, data)
    assert plans.shape == (len(data[2]), 8, 3) and np.isfinite(plans).all()


def test_standstill_stays_put_and_gets_no_progress_from_rest(data, scores):
    _, _, test, _ = data
    assert not planned("standstill", data).any()
    assert scores["standstill"]["ep"] == min(m["ep"] for m in scores.values())
    # From a moving start the tracker brakes over some metres, so EP is the braking distance over
    # the reference's progress; from rest the ego does not move at all: EP 0 wherever the
    # reference progresses (IDM from rest covers more than the 5 m EP threshold in 4 s).
    at_rest = []
    for token in test.tokens:
        rec = test.record(token)
        log = rec.ego_log.copy()
        log[CURRENT_INDEX, [Ego.VX, Ego.VY, Ego.AX, Ego.AY, Ego.YAW_RATE]] = 0.0
        at_rest.append(dataclasses.replace(rec, ego_log=log, prev_token=None))
    rows = score_split(at_rest, np.zeros((len(at_rest), 8, 3)))
    assert all(r.progress < 1e-6 for r in rows)
    assert [r.ep for r in rows] == [0.0] * len(rows)


def test_expert_replays_the_target_and_scores_highest(data, scores):
    _, _, test, _ = data
    targets = collate([test[i] for i in range(len(test))])[1].trajectory.numpy()
    np.testing.assert_allclose(planned("expert", data), targets, atol=1e-4)
    assert scores["expert"]["epdms"] == max(m["epdms"] for m in scores.values())
    assert scores["expert"]["epdms"] > scores["standstill"]["epdms"]


def test_pdm_closed_is_the_scorers_own_reference(data, scores):
    rows = list(csv.DictReader((data[3] / "out" / "pdm_closed" / "scenes.csv").open()))
    assert [float(r["ep"]) for r in rows] == [1.0] * len(rows)  # EP normalises by this very plan
    assert scores["pdm_closed"]["pdms"] >= max(scores[n]["pdms"] for n in ("standstill", "constant_velocity"))


def straight_history(rec, speed: float, heading: float):
    """The record with an ego log driving straight at `speed` along `heading` (world frame)."""
    t = (np.arange(len(rec.ego_log)) - CURRENT_INDEX) * 0.1
    log = rec.ego_log.copy()
    log[:, Ego.X] = 10.0 + speed * t * np.cos(heading)
    log[:, Ego.Y] = -3.0 + speed * t * np.sin(heading)
    log[:, Ego.HEADING] = heading
    log[:, Ego.VX], log[:, Ego.VY] = speed, 0.0
    return dataclasses.replace(rec, ego_log=log)


def test_constant_velocity_kalman_matches_a_hand_extrapolation(data):
    _, _, test, _ = data
    rec = straight_history(test.record(test.tokens[0]), speed=7.0, heading=0.3)
    planner = build_planner(Component(name="constant_velocity"))
    feats = collate([test[0]])[0]
    t = 0.5 * np.arange(1, 9)
    expected = np.stack([7.0 * t, np.zeros(8), np.zeros(8)], -1)  # (v t, 0, 0) in the ego frame
    np.testing.assert_allclose(planner.plan(feats, [rec])[0], expected, atol=1e-9)
    for step in (1, 3):  # every 0.1 s log state, or every 0.3 s: the same line
        every = build_planner(Component(name="constant_velocity", params={"history_step": step}))
        np.testing.assert_allclose(every.plan(feats, [rec])[0], expected, atol=1e-9)
    # Only the past is read: changing the logged future changes nothing.
    future = rec.ego_log.copy()
    future[CURRENT_INDEX + 1:, :3] += 5.0
    np.testing.assert_array_equal(planner.plan(feats, [dataclasses.replace(rec, ego_log=future)]),
                                  planner.plan(feats, [rec]))
    assert ego_history(rec).shape == (4, 3) and np.allclose(ego_history(rec)[-1], 0)
    # Noisy positions: the filter's velocity is close to the truth, and its knobs reach the filter.
    noisy = rec.ego_log.copy()
    noisy[:, :2] += np.random.default_rng(0).normal(0, 0.05, noisy[:, :2].shape)
    step3 = build_planner(Component(name="constant_velocity", params={"history_step": 3}))
    kf = step3.filter(ego_history(dataclasses.replace(rec, ego_log=noisy), 3)[:, :2])
    assert abs(np.hypot(kf.x[1, 0], kf.x[3, 0]) - 7.0) < 0.5
    tight = build_planner(Component(name="constant_velocity", params={"measurement_noise": 0.01}))
    assert tight.filter(ego_history(rec)[:, :2]).R[0, 0] == pytest.approx(1e-4)


def test_ego_mlp_fits_and_is_deterministic_for_a_seed(data):
    cfg, train, test, _ = data

    def fitted(seed):
        planner = build_planner(Component(name="ego_mlp", params={"hidden_dim": 64, "epochs": 20}), seed=seed)
        with pytest.raises(Exception, match="after fit"):
            planner.plan(collate([test[0]])[0], None)
        planner.fit(train)
        return planner, plan_split(planner, test)

    a, plans_a = fitted(3)
    b, plans_b = fitted(3)
    _, plans_c = fitted(4)
    assert a.losses[-1] < a.losses[0]  # L1 on the train split went down
    np.testing.assert_array_equal(plans_a, plans_b)
    assert a.losses == b.losses
    assert not np.array_equal(plans_a, plans_c)
    assert build_planner(Component(name="ego_mlp")).num_parameters() == 8 * 512 + 512 + 2 * (512 * 512 + 512) + 512 * 24 + 24


def test_gfexp_eval_planner_writes_metrics(data, tmp_path, capsys):
    cfg, _, test, _ = data
    config = tmp_path / "exp.yaml"
    config.write_text(dump_yaml(cfg))
    out = tmp_path / "standstill"
    assert cli(["eval", "--planner", "standstill", "--split", "test", "--config", str(config),
                "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["scenes"] == len(test) and "epdms" in capsys.readouterr().out
    assert len(list(csv.DictReader((out / "scenes.csv").open()))) == len(test)
    assert cli(["eval", "--planner", "expert", "--config", str(config), "--out", str(tmp_path / "e"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["epdms"] > metrics["epdms"]


def test_default_planner_evaluations_are_records_never_rewritten(data, tmp_path, capsys, monkeypatch):
    """Without --out, each evaluation definition is its own folder under results/baselines/<...>/: a
    rerun reports it unchanged, another post-processor gets a folder of its own."""
    cfg, _, test, _ = data
    config = tmp_path / "exp.yaml"
    config.write_text(dump_yaml(cfg))
    monkeypatch.chdir(tmp_path)
    assert cli(["eval", "--planner", "standstill", "--config", str(config)]) == 0
    assert "(a new record)" in capsys.readouterr().out
    (first,) = [p for p in (tmp_path / "results/baselines").glob("*/*") if p.is_dir()]
    before = {f.name: f.read_bytes() for f in first.iterdir()}
    assert cli(["eval", "--planner", "standstill", "--config", str(config)]) == 0
    assert "(an existing record, unchanged)" in capsys.readouterr().out
    assert {f.name: f.read_bytes() for f in first.iterdir()} == before
    assert cli(["eval", "--planner", "standstill", "--config", str(config), "--postproc", "smooth"]) == 0
    folders = [p for p in first.parent.iterdir() if p.is_dir() and not p.name.startswith(".")]
    assert len(folders) == 2 and {f.name: f.read_bytes() for f in first.iterdir()} == before


def test_unknown_planner_exits_2_naming_the_planners(capsys):
    assert cli(["eval", "--planner", "nope"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and all(name in err for name in BASELINES)
    assert cli(["eval"]) == 2  # neither a target nor --planner


def test_planner_block_is_validated_before_launch():
    with pytest.raises(UserError) as exc:
        load_experiment({"job": "baseline_eval", "planner": {"name": "constnat_velocity"}})
    assert exc.value.key == "planner.name" and "constant_velocity" in exc.value.allowed
    with pytest.raises(UserError, match="unknown key") as exc:
        load_experiment({"job": "baseline_eval", "planner": {"name": "ego_mlp", "params": {"epoch": 3}}})
    assert exc.value.key == "planner.params.epoch"
    with pytest.raises(UserError, match="needs a `planner"):
        load_experiment({"job": "baseline_eval"})
    with pytest.raises(UserError, match="only by a baseline job"):
        load_experiment({"planner": {"name": "expert"}})
    assert "planner" not in resolved_dict(load_experiment({}))  # trained runs keep their ids


def test_baseline_sweep_rows_and_job(data, tmp_path):
    from gfexp.sweep import load_sweep

    sweep = load_sweep(REPO / "sweeps" / "baselines.yaml")
    assert [r.axes["variant"] for r in sweep.runs] == list(BASELINES)
    assert all(r.config["job"] == "baseline_eval" for r in sweep.runs)
    cfg, _, test, _ = data
    run_cfg = load_experiment({**yaml.safe_load(dump_yaml(cfg)), "job": "baseline_eval",
                               "planner": {"name": "constant_velocity"}})
    metrics = JOB.get("baseline_eval")(run_cfg, tmp_path)
    assert (tmp_path / "metrics.json").is_file() and (tmp_path / "scenes.csv").is_file()
    assert metrics["scenes"] == len(test) and metrics["params_m"] == 0.0


def test_score_plans_is_the_shared_scoring_path(data, scores, tmp_path):
    cfg, _, test, _ = data
    metrics = score_plans(cfg, test, planned("expert", data), tmp_path)
    assert metrics["epdms"] == pytest.approx(scores["expert"]["epdms"])


def test_gfexp_eval_of_a_baseline_run_folder_keeps_records_like_a_checkpoint(data, tmp_path, capsys):
    """`gfexp eval RUN` on a baseline run (no checkpoint; its config names the planner): another
    post-processor is a new record under RUN/eval/<key>/, asked twice it is found unchanged."""
    cfg, _, test, _ = data
    run_cfg = load_experiment({**yaml.safe_load(dump_yaml(cfg)), "job": "baseline_eval",
                               "planner": {"name": "constant_velocity"}})
    (tmp_path / "config.yaml").write_text(dump_yaml(run_cfg))
    own = JOB.get("baseline_eval")(run_cfg, tmp_path)
    assert cli(["eval", str(tmp_path), "--postproc", "smooth", "--json"]) == 0
    smoothed = json.loads(capsys.readouterr().out)
    (record,) = (tmp_path / "eval").iterdir()
    assert smoothed["scenes"] == len(test) and smoothed["epdms"] != own["epdms"]
    before = {f.name: f.read_bytes() for f in record.iterdir()}
    assert cli(["eval", str(tmp_path), "--postproc", "smooth"]) == 0
    assert "(an existing record, unchanged)" in capsys.readouterr().out
    assert {f.name: f.read_bytes() for f in record.iterdir()} == before
    assert cli(["eval", str(tmp_path / "nowhere")]) == 2  # not a run folder: the usual error
