"""The `scorer` head: it learns which proposal is safe from its input, runs on every fusion backend at
the tiny preset, and refuses sub-scores the scorer cannot give per proposal."""

import numpy as np
import pytest
import torch

from gfexp.cli import main as cli
from gfexp.configbase import Component
from gfexp.data.contract import NUM_FUTURE_POSES, Preset, STATUS_DIM, Targets, collate, random_sample
from gfexp.errors import UserError
from gfexp.eval.candidate_scores import ScoreSource
from gfexp.eval.pdm import CANDIDATE_COLUMNS
from gfexp.models.config import PlannerConfig
from gfexp.models.heads.scorer import ScorerHead, ScorerHeadParams
from gfexp.models.planner import build_planner
from gfexp.models.repr import ReprSpec, SceneRepr
from gfexp.registry import HEAD
from tests.models.test_cascade_learning import toy_anchors, train_on
from tests.models.test_planner import FUSION_PARAMS, SMALL_CNN

TOKENS, WIDTH = 16, 16
SMALL = {"dim": 32, "num_heads": 4, "ffn_dim": 64, "num_layers": 1}
COL = {c: i for i, c in enumerate(CANDIDATE_COLUMNS)}


class TableScores(ScoreSource):
    """Targets a test wrote for each token (the toy has no scene records)."""

    def __init__(self):
        self.table: dict[str, np.ndarray] = {}

    def targets(self, tokens, candidates):
        return np.stack([self.table[t] for t in tokens])


def toy_batch(source: TableScores, k: int, b: int, g: torch.Generator, start: int):
    """Exactly one of the k proposals is safe, chosen by the input (a command one-hot and a speed
    bucket in the status): every other one collides (NC 0), and those after it also leave the road
    (DAC 0). The expert drives a random proposal, so imitation alone cannot find the safe one: the
    sub-scores must."""
    safe = torch.randint(0, k, (b,), generator=g)
    status = torch.zeros(b, STATUS_DIM)
    status[torch.arange(b), safe % 3] = 1.0
    status[:, 4] = 3.0 * (safe // 3).float() + 0.2 * torch.randn(b, generator=g)
    tokens = [str(start + i) for i in range(b)]
    for i, t in enumerate(tokens):
        y = np.ones((k, len(CANDIDATE_COLUMNS)), np.float32)
        unsafe = np.arange(k) != int(safe[i])
        y[unsafe, COL["nc"]] = 0.0
        y[np.arange(k) > int(safe[i]), COL["dac"]] = 0.0
        y[unsafe, COL["epdms"]] = y[unsafe, COL["pdms"]] = 0.0
        y[:, COL["ep"]] = torch.rand(k, generator=g).numpy()  # progress says nothing about safety
        source.table[t] = y
    expert = toy_anchors()[torch.randint(0, k, (b,), generator=g)]
    gt = torch.cat([expert, torch.zeros(b, NUM_FUTURE_POSES, 1)], -1)
    targets = Targets(trajectory=gt, bev_semantic=torch.zeros(b, 1, 1, dtype=torch.long),
                      agents=torch.zeros(b, 1, 5), agents_mask=torch.zeros(b, 1, dtype=torch.bool), token=tokens)
    positions = torch.linspace(-30, 30, TOKENS)[None, :, None].expand(b, -1, 2)
    return SceneRepr(tokens=torch.zeros(b, TOKENS, WIDTH), positions=positions, status=status), targets, safe


def fit_safe_toy(steps: int = 400, **knobs) -> float:
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    anchors = toy_anchors()  # 12 trajectories: 4 speeds x 3 turns
    head = ScorerHead(ReprSpec(dim=WIDTH, num_tokens=TOKENS), anchors=anchors, **SMALL, **knobs)
    head.score_source = source = TableScores()
    train_on(head, lambda step: toy_batch(source, len(anchors), 16, g, start=16 * step), steps)
    with torch.no_grad():
        repr_, _, safe = toy_batch(source, len(anchors), 256, g, start=10**6)
        out = head(repr_)
    picked = out.scores.argmax(-1)
    assert torch.equal(out.trajectory, out.candidates[torch.arange(256), picked])  # inference drives the pick
    return float((picked == safe).float().mean())


@pytest.mark.parametrize("selection", ["epdms", "learned"])
def test_scorer_picks_the_safe_proposal_from_its_input(selection):
    assert fit_safe_toy(selection=selection) >= 0.95  # chance is 1/12


def test_imitation_alone_does_not_find_the_safe_proposal():
    """The control: with the score terms off the pick follows the (random) expert, near chance."""
    assert fit_safe_toy(score_weight=0.0, selection_imitation=1.0) < 0.3


# ---- every backend at the tiny preset ------------------------------------------------------------

TINY = Preset.get("tiny")


class RandomScores(ScoreSource):
    def targets(self, tokens, candidates):
        rng = np.random.default_rng(0)
        return rng.integers(0, 2, candidates.shape[:2] + (len(CANDIDATE_COLUMNS),)).astype(np.float32)


@pytest.mark.parametrize("proposals", ["vocabulary", "refined"])
@pytest.mark.parametrize("fusion", ["flatten", "bev", "gaussian"])
def test_scorer_head_on_every_backend(fusion, proposals):
    feats, targs = collate([random_sample(TINY, seed=i) for i in range(2)])
    torch.manual_seed(0)
    cfg = PlannerConfig(image_backbone=SMALL_CNN, lidar_backbone=SMALL_CNN,
                        fusion=Component(name=fusion, params=FUSION_PARAMS[fusion]),
                        head=Component(name="scorer", params={**SMALL, "num_proposals": 6, "proposals": proposals}),
                        map_params={"hidden": 8})
    planner = build_planner(cfg, TINY)
    planner.head.score_source = RandomScores()
    out = planner(feats)
    assert out.trajectory.shape == (2, 8, 3) and out.candidates.shape == (2, 6, 8, 3)
    assert out.scores.shape == (2, 6)
    assert set(out.sub_scores) == set(ScorerHeadParams().sub_scores) | {"imitation"}
    assert all(v.shape == (2, 6) for v in out.sub_scores.values())
    losses = planner.loss(out, targs)
    assert {"score_nc", "score_hc", "imitation"} <= set(losses)
    assert ("trajectory_reg" in losses) == (proposals == "refined")
    losses["total"].backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in planner.fusion.parameters())
    if proposals == "vocabulary":  # the vocabulary is what the offline targets were computed on
        assert torch.equal(out.candidates[0], planner.head.vocabulary)
    assert planner.head.step_scalars()["score_targets_s"] >= 0.0


# ---- config --------------------------------------------------------------------------------------


def test_sub_scores_outside_the_per_proposal_ones_name_the_key_and_the_choices():
    with pytest.raises(UserError) as err:
        HEAD.get("scorer").from_config({"sub_scores": ["nc", "ec"]}, ReprSpec(dim=8, num_tokens=4))
    text = str(err.value)
    assert "model.head.params.sub_scores" in text and "'ec'" in text and "nc, dac, ddc" in text
    with pytest.raises(UserError, match="proposals"):
        HEAD.get("scorer").from_config({"proposals": "learned"}, ReprSpec(dim=8, num_tokens=4))


def test_unbound_head_says_where_targets_come_from():
    head = ScorerHead(ReprSpec(dim=WIDTH, num_tokens=TOKENS), anchors=toy_anchors(), **SMALL)
    repr_, targets, _ = toy_batch(TableScores(), 12, 2, torch.Generator().manual_seed(0), 0)
    with pytest.raises(UserError, match="bind_data"):
        head.loss(head(repr_), targets)


def test_trainer_clusters_num_proposals_anchors():
    assert HEAD.get("scorer").anchor_count({"num_proposals": 32}) == 32
    assert HEAD.get("scorer").anchor_count({}) == 64
    assert HEAD.get("cascade").anchor_count({}) == 20 and HEAD.get("mlp").anchor_count({}) is None


def test_too_few_samples_for_the_vocabulary_names_num_proposals(tmp_path):
    from gfexp.train import train
    from gfexp.train_config import TrainConfig
    from tests.eval.test_candidate_scores import scorer_model

    data = [random_sample(TINY, seed=i) for i in range(3)]
    with pytest.raises(UserError, match="model.head.params.num_proposals"):
        train(scorer_model("vocabulary"), TrainConfig(epochs=1), data, tmp_path, preset=TINY, device="cpu")


def test_plugins_params_lists_every_field_with_its_source(capsys):
    assert cli(["plugins", "--params", "scorer"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("scorer (head")
    rows = {line.split()[0]: line for line in lines[2:-1]}
    assert set(ScorerHeadParams.model_fields) <= set(rows)
    assert "gaussianfusion_model.py@a6a3c89" in rows["num_proposals"] and "Hydra-MDP" in rows["imitation_temperature"]
