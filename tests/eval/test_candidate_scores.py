"""The scorer head's targets: K candidates scored in one call equal each scored alone, the offline
vocabulary cache is reused and invalidated by what its numbers depend on, online scoring gives the
cached numbers on the same trajectories, and the trainer logs the seconds targets cost per step."""

import csv
import math

import numpy as np
import pytest
import torch

from gfexp.configbase import Component
from gfexp.data.dataset import SampleDataset
from gfexp.data.sources.synthetic import GeneratorConfig, generate
from gfexp.eval import candidate_scores as cs
from gfexp.eval.candidate_scores import OfflineScores, OnlineScores, record_lookup, vocabulary_scores, with_headings
from gfexp.eval.config import ReferenceConfig, ScorerConfig
from gfexp.eval.pdm import CANDIDATE_COLUMNS, CANDIDATE_METRICS, epdms_formula, score_scene
from gfexp.models.config import PlannerConfig
from gfexp.models.heads.cascade import default_anchors


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Three tiny scenes, two tokens each, unfiltered (about 3 s to generate)."""
    root = tmp_path_factory.mktemp("data")
    return SampleDataset(generate(GeneratorConfig(preset="tiny", scenes=3, filter=None), root, jobs=1, quiet=True))


@pytest.fixture(scope="module")
def vocabulary():
    return with_headings(default_anchors(8).numpy()).astype(np.float32)


def test_headings_follow_the_path():
    t = np.arange(1, 9) * 0.5
    v, w = 6.0, 0.2  # a circular arc: the heading at t is w t exactly
    arc = np.stack([v / w * np.sin(w * t), v / w * (1 - np.cos(w * t))], -1)
    np.testing.assert_allclose(with_headings(arc)[:, 2], w * t, atol=1e-12)
    straight = np.stack([v * t, np.zeros_like(t)], -1)
    assert np.all(with_headings(straight)[:, 2] == 0.0)
    assert np.all(with_headings(np.zeros((8, 2)))[:, 2] == 0.0)  # standing: keeps the start heading
    np.testing.assert_allclose(with_headings(np.stack([arc, straight]))[0], with_headings(arc))


def test_candidates_in_one_call_equal_each_scored_alone(dataset, vocabulary):
    records = [dataset.record(t) for t in dataset.tokens[:2]]
    cfg = ScorerConfig()
    got = OnlineScores(dataset.record)(dataset.tokens[:2], np.broadcast_to(vocabulary, (2,) + vocabulary.shape))
    assert got.shape == (2, 8, len(CANDIDATE_COLUMNS))
    for s, record in enumerate(records):
        for k, plan in enumerate(vocabulary):
            row = score_scene(record, plan)  # EC = 1: no previous frame
            want = [getattr(row, m) for m in CANDIDATE_METRICS]
            np.testing.assert_allclose(got[s, k, :len(CANDIDATE_METRICS)], want, atol=1e-6)
            unfiltered = epdms_formula({**{m: getattr(row, m) for m in CANDIDATE_METRICS}, "ec": 1.0}, cfg)
            np.testing.assert_allclose(got[s, k, -2:], [unfiltered, row.pdms], atol=1e-6)
    assert len({tuple(r) for r in got.reshape(-1, got.shape[-1])}) > 3  # the vocabulary does differ


def test_offline_cache_is_reused_and_invalidated_by_the_scorer_config(dataset, vocabulary, monkeypatch):
    calls = []
    real = cs._score_vocabulary
    monkeypatch.setattr(cs, "_score_vocabulary", lambda *a: calls.append(1) or real(*a))
    first = vocabulary_scores(dataset, vocabulary)
    (path,) = (dataset.path / "scores").glob("*.npy")
    mtime = path.stat().st_mtime_ns
    again = vocabulary_scores(dataset, vocabulary)
    assert len(calls) == 1 and path.stat().st_mtime_ns == mtime  # read, not recomputed
    np.testing.assert_array_equal(first, again)
    assert first.shape == (len(dataset), 8, len(CANDIDATE_COLUMNS)) and first.dtype == np.float32

    stricter = ScorerConfig(ep_min_progress=50.0)  # EP is 1 below a 50 m normaliser: other numbers
    other = vocabulary_scores(dataset, vocabulary, config=stricter)
    assert len(calls) == 2 and len(list((dataset.path / "scores").glob("*.npy"))) == 2
    assert not np.array_equal(other[..., CANDIDATE_COLUMNS.index("ep")], first[..., CANDIDATE_COLUMNS.index("ep")])
    vocabulary_scores(dataset, vocabulary, config=stricter)
    assert len(calls) == 2 and path.stat().st_mtime_ns == mtime  # both stay cached

    monkeypatch.setattr(cs, "SCORER_VERSION", "gfexp-pdm-test")  # a scorer fix is a new key too
    vocabulary_scores(dataset, vocabulary)
    assert len(calls) == 3
    vocabulary_scores(dataset, vocabulary[:4])  # and another vocabulary
    assert len(calls) == 4


def test_a_damaged_cache_file_is_computed_again(dataset, vocabulary):
    voc = vocabulary[::-1].copy()
    good = vocabulary_scores(dataset, voc, config=ScorerConfig(lk_max_steps=30))
    newest = max((dataset.path / "scores").glob("*.npy"), key=lambda p: p.stat().st_mtime_ns)
    newest.write_bytes(newest.read_bytes()[:-64])
    np.testing.assert_array_equal(vocabulary_scores(dataset, voc, config=ScorerConfig(lk_max_steps=30)), good)


def test_online_targets_equal_the_offline_cache_on_the_same_trajectories(dataset, vocabulary):
    offline = OfflineScores([(dataset.tokens, vocabulary_scores(dataset, vocabulary))])
    online = OnlineScores(record_lookup([dataset]), config=ScorerConfig(), reference=ReferenceConfig())
    tokens = dataset.tokens[::-1]  # a batch in another order than the split
    cands = np.broadcast_to(vocabulary, (len(tokens),) + vocabulary.shape)
    np.testing.assert_array_equal(online(tokens, cands), offline(tokens, cands))
    assert online.last_seconds > 0


# ---- the trainer hook ------------------------------------------------------------------------


def scorer_model(proposals: str) -> PlannerConfig:
    from tests.models.test_planner import FUSION_PARAMS, SMALL_CNN

    head = {"dim": 16, "num_heads": 2, "ffn_dim": 32, "num_layers": 1, "num_proposals": 4, "proposals": proposals}
    return PlannerConfig(image_backbone=SMALL_CNN, lidar_backbone=SMALL_CNN,
                         fusion=Component(name="flatten", params=FUSION_PARAMS["flatten"]),
                         head=Component(name="scorer", params=head), map_head=False)


@pytest.mark.parametrize("proposals", ["vocabulary", "refined"])
def test_training_binds_targets_and_logs_their_seconds_per_step(dataset, proposals, tmp_path):
    from gfexp.train import train
    from gfexp.train_config import TrainConfig

    cfg = TrainConfig(epochs=1, batch_size=3, lr=1e-3, warmup_epochs=0, trackers=["csv"])
    torch.manual_seed(0)
    from gfexp.eval.config import EvalConfig

    ev = EvalConfig(scorer=ScorerConfig(lk_max_steps=25))  # the experiment's scorer gives the targets
    result = train(scorer_model(proposals), cfg, dataset, tmp_path / "run", device="cpu", scorer=ev)
    assert result.steps == 2 and math.isfinite(result.final_loss)
    rows = list(csv.DictReader(open(tmp_path / "run" / "scalars.csv")))
    seconds = [float(r["value"]) for r in rows if r["name"] == "train/score_targets_s"]
    assert len(seconds) == 2 and all(s >= 0 for s in seconds)
    names = {r["name"] for r in rows}
    assert {"train/score_nc", "train/imitation", "epoch/score_targets_s"} <= names
    assert ("train/trajectory_reg" in names) == (proposals == "refined")
    # a checkpoint plans on its own (the vocabulary is a buffer of the weights): the same plans
    from gfexp.data.contract import collate
    from gfexp.train import planner_from_checkpoint

    model = planner_from_checkpoint(result.checkpoint)
    feats, _ = collate([dataset[i] for i in range(3)])
    with torch.no_grad():
        plans = model(feats).trajectory
    assert plans.shape == (3, 8, 3)
    assert model.head.anchors.shape == (4, 8, 2)  # the train split's K-means with k = num_proposals
    if proposals == "vocabulary":  # the cache of the 4-trajectory K-means vocabulary, under that scorer
        assert all(any(torch.equal(p, v) for v in model.head.vocabulary) for p in plans)
        key = cs.cache_key(model.head.vocabulary.numpy(), dataset.tokens, ev.scorer, ev.reference)
        assert np.load(dataset.path / "scores" / f"{key}.npy").shape == (len(dataset), 4, len(CANDIDATE_COLUMNS))
