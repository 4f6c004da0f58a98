"""Training loop: exact resume, NaN stop with the last good checkpoint kept, weights_only
checkpoints, the warm-up + cosine schedule, `gfexp train` on a generated tiny split."""

import json
import math

import pytest
import torch
import yaml
from torch.utils.data import Dataset

from gfexp.cli import main as cli_main
from gfexp.config import load_experiment, resolved_dict
from gfexp.configbase import Component
from gfexp.data.contract import Preset, collate, random_sample
from gfexp.errors import RunFailure, UserError
from gfexp.models.config import PlannerConfig
from gfexp.models.heads.cascade import default_anchors
from gfexp.train import LAST_GOOD, TrainConfig, WarmupCosine, load_checkpoint, planner_from_checkpoint, train

TINY = Preset.get("tiny")
SMALL_CNN = Component(name="tiny_cnn", params={"width": 8})
MODEL = PlannerConfig(
    image_backbone=SMALL_CNN, lidar_backbone=SMALL_CNN,
    fusion=Component(name="gaussian", params={"num_gaussians": 16, "dim": 16, "num_blocks": 1,
                                                "dropout": 0.1}),  # dropout: RNG state must resume
    head=Component(name="cascade", params={"dim": 32, "num_heads": 4, "ffn_dim": 64, "top_m": 2,
                                           "num_anchors": 4}),
    map_params={"hidden": 8})
ANCHORS = default_anchors(4)


class Samples(Dataset):
    """An in-memory split; `poison_after` makes later fetches carry a NaN target."""

    def __init__(self, n: int, poison_after: int | None = None):
        self.items = [random_sample(TINY, seed=i, token=f"s{i}") for i in range(n)]
        self.poison_after, self.fetches = poison_after, 0

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        self.fetches += 1
        feats, targs = self.items[i]
        if self.poison_after is not None and self.fetches > self.poison_after:
            targs = type(targs)(**{**targs.tensors(), "trajectory": targs.trajectory * math.nan}, token=targs.token)
        return feats, targs


def cfg(**kw) -> TrainConfig:
    return TrainConfig(**{"epochs": 2, "batch_size": 2, "lr": 1e-3, "warmup_epochs": 1, "grad_clip": 5.0,
                          **kw})


def test_resume_ends_with_the_same_weights(tmp_path):
    data = Samples(4)
    straight = train(MODEL, cfg(), data, tmp_path / "a", preset=TINY, anchors=ANCHORS)
    first = train(MODEL, cfg(), data, tmp_path / "b", preset=TINY, anchors=ANCHORS, stop_after=1)
    assert first.epochs_done == 1 and first.steps == 2
    resumed = train(MODEL, cfg(), data, tmp_path / "b", preset=TINY, anchors=ANCHORS)
    assert resumed.epochs_done == 2 and resumed.steps == straight.steps == 4
    a = load_checkpoint(straight.checkpoint)
    b = load_checkpoint(resumed.checkpoint)
    assert a["model"].keys() == b["model"].keys()
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert resumed.history == straight.history
    assert math.isfinite(straight.final_loss)


def test_checkpoint_is_weights_only_and_holds_the_training_state(tmp_path):
    result = train(MODEL, cfg(epochs=1), Samples(2), tmp_path, preset=TINY, anchors=ANCHORS)
    ckpt = torch.load(result.checkpoint, weights_only=True)
    assert {"model", "optimizer", "scheduler", "rng", "epoch", "step", "history", "config"} <= set(ckpt)
    assert ckpt["epoch"] == 1 and ckpt["step"] == 1 and ckpt["scheduler"]["step_count"] == 1
    assert torch.equal(ckpt["model"]["head.anchors"], ANCHORS)  # the vocabulary travels with the weights
    assert ckpt["config"]["model"]["head"]["name"] == "cascade"
    assert (tmp_path / LAST_GOOD).is_file()
    planner = planner_from_checkpoint(result.checkpoint)
    assert not planner.training and torch.equal(planner.head.anchors, ANCHORS)
    feats = collate([random_sample(TINY, seed=9)])[0]
    with torch.no_grad():
        assert planner(feats).trajectory.shape == (1, 8, 3)


def test_nan_loss_stops_with_the_step_and_keeps_the_last_good_checkpoint(tmp_path):
    data = Samples(2, poison_after=2)  # epoch 1 (2 fetches) is clean, epoch 2 is not
    with pytest.raises(RunFailure, match="step 1"):
        train(MODEL, cfg(batch_size=2), data, tmp_path, preset=TINY, anchors=ANCHORS)
    ckpt = load_checkpoint(tmp_path / "checkpoint.pt")
    good = load_checkpoint(tmp_path / LAST_GOOD)
    assert ckpt["epoch"] == good["epoch"] == 1
    assert all(torch.isfinite(v).all() for v in ckpt["model"].values() if v.is_floating_point())


def test_head_epochs_train_the_head_alone_and_resume(tmp_path):
    """train.head_epochs: after the joint epochs only the planning head moves (the rest frozen, its
    batch-norm statistics included), on a fresh cosine from lr; a run stopped between resumes."""
    data = Samples(4)
    joint = load_checkpoint(train(MODEL, cfg(), data, tmp_path / "joint", preset=TINY, anchors=ANCHORS).checkpoint)
    straight = train(MODEL, cfg(head_epochs=1), data, tmp_path / "a", preset=TINY, anchors=ANCHORS)
    assert straight.epochs_done == 3 and straight.steps == 6
    assert set(straight.history[-1]) == {"trajectory_cls", "trajectory_reg", "total"}  # no map terms
    after = load_checkpoint(straight.checkpoint)["model"]
    moved = {k for k in after if not torch.equal(after[k], joint["model"][k])}
    assert moved and all(k.startswith("head.") for k in moved)  # BN running stats of the backbones too
    stopped = train(MODEL, cfg(head_epochs=1), data, tmp_path / "b", preset=TINY, anchors=ANCHORS, stop_after=2)
    assert stopped.epochs_done == 2
    resumed = load_checkpoint(train(MODEL, cfg(head_epochs=1), data, tmp_path / "b", preset=TINY,
                                    anchors=ANCHORS).checkpoint)["model"]
    assert all(torch.equal(resumed[k], after[k]) for k in after)
    schedule = WarmupCosine(torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=1.0), lr=1.0, min_lr=0.0,
                            warmup_steps=2, total_steps=10, restart_steps=4)
    assert schedule.lr_at(9) < 0.05 and schedule.lr_at(10) == 1.0 and schedule.lr_at(12) == pytest.approx(0.5)


def test_warmup_then_cosine_schedule():
    p = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.AdamW([{"params": [p], "lr_mult": 0.5}], lr=1.0)
    s = WarmupCosine(opt, lr=1.0, min_lr=0.1, warmup_steps=4, total_steps=12)
    lrs = [s.lr_at(i) for i in range(13)]
    assert lrs[:4] == pytest.approx([0.25, 0.5, 0.75, 1.0])
    assert lrs[4] == pytest.approx(1.0) and lrs[8] == pytest.approx(0.55) and lrs[12] == pytest.approx(0.1)
    assert opt.param_groups[0]["lr"] == pytest.approx(0.125)  # schedule x group multiplier
    s.step()
    assert opt.param_groups[0]["lr"] == pytest.approx(0.25)


def test_config_errors(tmp_path):
    with pytest.raises(UserError) as e:
        train(MODEL, cfg(), Samples(2), tmp_path, preset=TINY)  # 2 samples cannot give 4 anchors
    assert e.value.key == "model.head.params.num_anchors"
    with pytest.raises(ValueError):
        TrainConfig(lr=0)


def test_gfexp_train_command(tmp_path, capsys):
    exp = {"name": "smoke",
           "data": {"preset": "tiny", "train_scenes": 2, "val_scenes": 1, "test_scenes": 1,
                    "root": str(tmp_path / "data")},
           "model": MODEL.model_dump(mode="json") | {"head": {"name": "mlp", "params": {
               "dim": 32, "num_heads": 4, "ffn_dim": 64, "num_layers": 1, "mlp_hidden": 64}}},
           "train": {"epochs": 1, "batch_size": 4, "max_steps_per_epoch": 1}}
    path = tmp_path / "exp.yaml"
    path.write_text(yaml.safe_dump(exp))
    assert cli_main(["train", str(path), "--out", str(tmp_path / "run")]) == 0
    assert "trained 1 epochs (1 steps)" in capsys.readouterr().out
    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt")["step"] == 1
    # the folder holds its resolved config, so `gfexp eval DIR` evaluates it
    written = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())
    assert written == resolved_dict(load_experiment(path))
    assert cli_main(["eval", str(tmp_path / "run"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["scenes"] == 2
    # resuming that folder under another config would mix two configs in one set of weights
    path.write_text(yaml.safe_dump(dict(exp, train={**exp["train"], "batch_size": 2})))
    assert cli_main(["train", str(path), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "key 'train.batch_size': the folder holds a checkpoint trained with another config" in err
    assert yaml.safe_load((tmp_path / "run" / "config.yaml").read_text()) == written
    assert cli_main(["train", str(path), "--out", str(tmp_path / "run"), "--no-resume"]) == 0
    assert yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())["train"]["batch_size"] == 2
    path.write_text(yaml.safe_dump(exp))
    bad = dict(exp, train={"epochs": 1, "batch_sise": 4})
    path.write_text(yaml.safe_dump(bad))
    assert cli_main(["train", str(path)]) == 2
    assert "batch_sise" in capsys.readouterr().err


def test_validation_losses_are_logged_every_epoch_and_leave_training_unchanged(tmp_path):
    import json

    data, val = Samples(4), Samples(3)
    plain = train(MODEL, cfg(), data, tmp_path / "a", preset=TINY, anchors=ANCHORS)
    scored = train(MODEL, cfg(), data, tmp_path / "b", preset=TINY, anchors=ANCHORS, val_data=val)
    assert [h["total"] for h in scored.history] == [h["total"] for h in plain.history]
    log = [json.loads(x) for x in (tmp_path / "b" / "train_log.jsonl").read_text().splitlines()]
    assert len(log) == 2 and all(math.isfinite(x["val_total"]) and "val_trajectory_reg" in x for x in log)
    assert "val_total" not in plain.history[0]
