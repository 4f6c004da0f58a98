"""The scene filter (`data.filter`): NAVSIM's trivial-planner rule at generation time."""

import json

import numpy as np
import pytest

from gfexp.data.config import DataConfig
from gfexp.data.dataset import SampleDataset
from gfexp.data.filter import (NAVSIM_RULE, SceneFilter, constant_velocity_plan, default_filter, judge_scene,
                               resolve_filter)
from gfexp.data.sources.synthetic import GeneratorConfig, dataset_dir, ensure_dataset, generate
from gfexp.errors import UserError
from gfexp.data.records import LightState
from gfexp.world.scenarios import generate_episode
from tests.eval.scenes import agent, box_track, crossing, ego_log_along_x, straight_road

FILTERED = dict(preset="tiny", split="test", scenes=3, seed=0, filter=NAVSIM_RULE)


# ---- the rule on hand-built scenes --------------------------------------------------------------


def test_constant_velocity_plan_is_navsims():
    plan = constant_velocity_plan([3.0, 4.0])  # |v| = 5 m/s, held along the current heading
    np.testing.assert_allclose(plan[:, 0], 5.0 * 0.5 * np.arange(1, 9))
    assert plan.shape == (8, 3) and not plan[:, 1:].any()


def test_scene_constant_velocity_solves_is_dropped():
    # Empty straight road, the log cruises at 10 m/s: the constant-velocity plan is the log, PDMS 1.
    verdict = judge_scene([straight_road(speed=10.0)], NAVSIM_RULE)
    assert verdict.scores["constant_velocity"] == [pytest.approx(1.0)]
    assert not verdict.kept


def test_scene_constant_velocity_crashes_in_is_kept():
    # A car stands in the ego's lane 25 m ahead; at 10 m/s the constant-velocity plan (40 m in 4 s)
    # runs into it: an at-fault collision, NC = 0, PDMS 0. The logged expert brakes.
    rec = straight_road(speed=10.0, ego_log=ego_log_along_x(10.0, accel=-3.0),
                        agents=[agent(box_track(25.0, 0.0))])
    verdict = judge_scene([rec], NAVSIM_RULE)
    assert verdict.scores["constant_velocity"] == [0.0]
    assert verdict.kept


def test_static_ego_in_a_queue_is_dropped():
    # The ego stands behind a stopped car: constant velocity is standing still, the reference cannot
    # make 5 m either (EP = 1), so the trivial plan scores 1: NAVSIM's rule drops near-static egos.
    rec = straight_road(speed=0.0, agents=[agent(box_track(10.0, 0.0))])
    verdict = judge_scene([rec], NAVSIM_RULE)
    assert verdict.score > 0.8 and not verdict.kept


def test_metric_decides_red_light_scenes():
    # Constant velocity runs a red light the expert stops at: PDMS has no traffic-light term (1.0,
    # dropped), EPDMS has TLC (0.0, kept).
    rec = crossing(light=LightState.RED, stop_at=38.0)
    assert not judge_scene([rec], SceneFilter(metric="pdms")).kept
    verdict = judge_scene([rec], SceneFilter(metric="epdms"))
    assert verdict.scores["constant_velocity"] == [0.0] and verdict.kept


def test_threshold_is_strict_and_reduce_combines_tokens():
    free = straight_road(speed=10.0, token="a")
    blocked = straight_road(speed=10.0, token="b", prev_token="a", agents=[agent(box_track(25.0, 0.0))])
    assert judge_scene([free], SceneFilter(max_score=1.0)).kept  # dropped only *above* max_score
    assert not judge_scene([free, blocked], SceneFilter(reduce="any")).kept
    assert judge_scene([free, blocked], SceneFilter(reduce="all")).kept
    assert judge_scene([free, blocked], SceneFilter(reduce="mean")).kept  # mean 0.5


def test_standstill_planner_and_several_planners():
    free = straight_road(speed=10.0)
    verdict = judge_scene([free], SceneFilter(planner=["standstill"]))
    assert verdict.kept and verdict.score < 0.8  # standing on a free road gets no progress
    both = judge_scene([free], SceneFilter(planner=["constant_velocity", "standstill"]))
    assert not both.kept and set(both.scores) == {"constant_velocity", "standstill"}


# ---- generation ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def filtered_dir(tmp_path_factory):
    return generate(GeneratorConfig(**FILTERED), tmp_path_factory.mktemp("data"), jobs=2, quiet=True)


def _markers(folder):
    return {int(p.stem): json.loads(p.read_text()) for p in (folder / "scenes").glob("*.json")}


def test_filtered_split_has_the_requested_scenes_and_counts(filtered_dir):
    ds = SampleDataset(filtered_dir)
    info = ds.manifest["filter"]
    assert info["scenes_kept"] == 3 and len(ds) == 3 * 2
    assert info["scenes_tried"] == info["scenes_kept"] + info["scenes_dropped"]
    assert info["scenes_dropped"] > 0  # seed 0's first candidates include solved scenes
    assert sum(ds.manifest["scenario_counts"].values()) == 3
    assert sum(info["dropped_by_kind"].values()) == info["scenes_dropped"]
    assert info["rule"] == NAVSIM_RULE.model_dump(mode="json")
    for token in ds.tokens:  # every kept sample exists on disk with its record
        assert ds.record(token).token == token


def test_generation_drops_exactly_the_scenes_the_rule_drops(filtered_dir):
    ds = SampleDataset(filtered_dir)
    markers = _markers(filtered_dir)
    tried = ds.manifest["filter"]["scenes_tried"]
    kept = [i for i in range(tried) if markers[i]["kept"]]
    assert kept == ds.manifest["filter"]["scenes"]
    for i in range(tried):  # re-simulate every candidate and judge it again
        m = markers[i]
        records = generate_episode(m["kind"], m["seed"], samples=2)
        verdict = judge_scene(records, NAVSIM_RULE)
        assert verdict.kept == m["kept"]
        assert verdict.kept == (max(verdict.scores["constant_velocity"]) <= 0.8)
        if not m["kept"]:  # a dropped scene leaves a marker and nothing else
            assert m["tokens"] == []
            for rec in records:
                assert not (filtered_dir / "samples" / f"{rec.token}.npz").exists()
                assert not (filtered_dir / "records" / f"{rec.token}.npz").exists()
    assert [t for i in kept for t in markers[i]["tokens"]] == ds.tokens


def test_filtered_generation_resumes_and_is_worker_independent(filtered_dir, tmp_path):
    folder = generate(GeneratorConfig(**FILTERED), tmp_path, jobs=1, quiet=True)
    assert folder.name == filtered_dir.name
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["tokens"] == SampleDataset(filtered_dir).tokens  # jobs=1 and jobs=2 agree
    # simulate a kill: no manifest, the last kept scene's marker gone; a dropped marker stays
    (folder / "manifest.json").unlink()
    markers = _markers(folder)
    last_kept = manifest["filter"]["scenes"][-1]
    (folder / "scenes" / f"{last_kept:07d}.json").unlink()
    dropped = next(i for i, m in markers.items() if not m["kept"])
    stamp = (folder / "scenes" / f"{dropped:07d}.json").stat().st_mtime_ns
    assert generate(GeneratorConfig(**FILTERED), tmp_path, jobs=1, quiet=True) == folder
    assert (folder / "scenes" / f"{dropped:07d}.json").stat().st_mtime_ns == stamp  # not redone
    again = json.loads((folder / "manifest.json").read_text())
    assert again["tokens"] == manifest["tokens"] and again["filter"] == manifest["filter"]


def test_filter_none_keeps_every_scene(tmp_path):
    cfg = GeneratorConfig.from_data_config(DataConfig(filter="none", test_scenes=2), "test")
    assert cfg.filter is None and cfg.candidates == 2
    folder = generate(cfg, tmp_path, jobs=1, quiet=True)
    ds = SampleDataset(folder)
    assert len(ds) == 4 and ds.manifest["filter"] is None
    assert sorted(int(p.stem) for p in (folder / "scenes").glob("*.json")) == [0, 1]


def test_too_strict_a_filter_is_a_user_error_naming_the_key(tmp_path):
    # constant velocity solves give-way scenes (it drives on the priority road): nothing passes
    data = DataConfig(root=str(tmp_path), test_scenes=2, scenario_mix={"give_way": 1.0},
                      filter={"max_score": 0.5, "max_attempts_per_scene": 2})
    with pytest.raises(UserError, match=r"data\.filter\.max_score") as err:
        ensure_dataset(data, "test", jobs=1)
    assert "data.filter.max_attempts_per_scene" in str(err.value) and "data.filter: none" in str(err.value)


# ---- identity and defaults ---------------------------------------------------------------------------


def test_filter_is_part_of_the_dataset_id(tmp_path):
    base = GeneratorConfig(preset="tiny", split="test", scenes=3)
    names = {dataset_dir(c, tmp_path).name for c in (
        base, base.model_copy(update={"filter": NAVSIM_RULE}),
        base.model_copy(update={"filter": SceneFilter(max_score=0.7)}),
        base.model_copy(update={"filter": SceneFilter(metric="epdms")}))}
    assert len(names) == 4
    # "none" and the tiny default are the same dataset; so are the paper default and the rule spelt out
    same = lambda a, b: dataset_dir(a, tmp_path) == dataset_dir(b, tmp_path)
    assert same(base, GeneratorConfig(preset="tiny", split="test", scenes=3, filter="none"))
    assert same(GeneratorConfig(preset="paper", split="test", scenes=3),
                GeneratorConfig(preset="paper", split="test", scenes=3, filter="navsim"))
    assert same(GeneratorConfig.from_data_config(DataConfig(test_scenes=3), "test"), base)


def test_default_filter_depends_on_the_preset():
    assert default_filter("tiny") is None
    assert default_filter("small") == default_filter("paper") == NAVSIM_RULE
    assert resolve_filter(None, "paper") == NAVSIM_RULE
    assert resolve_filter(SceneFilter(name="none"), "paper") is None
    assert GeneratorConfig(preset="paper").filter == NAVSIM_RULE
    assert GeneratorConfig.from_data_config(DataConfig(preset="paper"), "train").filter == NAVSIM_RULE
    assert GeneratorConfig.from_data_config(DataConfig(preset="paper", filter="none"), "train").filter is None
    assert GeneratorConfig(preset="paper", filter=None).filter is None  # explicit: no filter
    with pytest.raises(UserError, match=r"data\.filter"):
        default_filter("huge")


@pytest.mark.parametrize("block, key, allowed", [
    ("strict", "data.filter.name", "allowed: none, navsim"),
    ({"metric": "ade"}, "data.filter.metric", "allowed: pdms, epdms"),
    ({"planner": "kalman"}, r"data.filter.planner[0]", "'constant_velocity' or 'standstill'"),
    ({"max_score": 2.0}, "data.filter.max_score", "less than or equal to 1"),
    ({"reduce": "median"}, "data.filter.reduce", "allowed: any, all, mean"),
    ({"threshold": 0.8}, "data.filter.threshold", "max_score"),
])
def test_bad_filter_config_names_the_key_and_allowed_values(block, key, allowed):
    from gfexp.config import load_experiment

    with pytest.raises(UserError) as err:
        load_experiment({"data": {"filter": block}}, file="exp.yaml", check_components=False)
    assert f"key '{key}'" in str(err.value) and allowed in str(err.value)
