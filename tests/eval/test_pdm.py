"""PDMS / EPDMS: hand-built cases that each hit the intended sub-metric, formulas, bad input."""

import numpy as np
import pytest

from gfexp.data.records import AgentType, LightState
from gfexp.errors import UserError
from gfexp.eval import comfort
from gfexp.eval.config import ReferenceConfig, ScorerConfig
from gfexp.eval.pdm import (
    HUMAN,
    aggregate,
    ep_v2,
    ep_v11,
    epdms_formula,
    human_plan,
    pdms_formula,
    score_scene,
    score_split,
    simulate_scenes,
)
from tests.eval import scenes as S

T = S.POSE_T
NO_FILTER = ScorerConfig(human_filter=False)
CRUISE = S.plan_along(10.0 * T)  # straight on at the log's 10 m/s


def _assert_clean(row, *except_):
    """Every multiplier sub-metric is 1 except the named ones."""
    for name in ("nc", "dac", "ddc", "tlc"):
        if name not in except_:
            assert getattr(row, name) == 1.0, name


def test_expert_log_scores_full_marks():
    rec = S.straight_road()
    row = score_scene(rec, human_plan(rec), config=NO_FILTER)
    for name in ("nc", "dac", "ddc", "tlc", "ttc", "c", "lk", "hc", "ec"):
        assert getattr(row, name) == 1.0, name
    assert row.ep > 0.99 and row.epdms > 0.99 and row.pdms > 0.99
    assert row.progress == pytest.approx(40.0, abs=0.5)


def test_leaving_the_road_fails_dac():
    rec = S.straight_road()
    row = score_scene(rec, S.plan_along(10 * T, -np.clip(T - 0.5, 0, 2) * 1.5), config=NO_FILTER)
    assert row.dac == 0.0 and row.pdms == 0.0 and row.epdms == 0.0
    _assert_clean(row, "dac")


def test_driving_into_a_stopped_vehicle_fails_nc():
    rec = S.straight_road(agents=[S.agent(S.box_track(25.0, 0.0))])
    row = score_scene(rec, CRUISE, config=NO_FILTER)
    assert row.nc == 0.0 and row.epdms == 0.0
    _assert_clean(row, "nc")


def test_driving_into_a_static_object_halves_nc():
    cone = S.agent(S.box_track(25.0, 0.0, length=1.0, width=1.0), AgentType.STATIC)
    row = score_scene(S.straight_road(agents=[cone]), CRUISE, config=NO_FILTER)
    assert row.nc == 0.5
    _assert_clean(row, "nc")


def test_rear_end_by_a_faster_agent_is_not_at_fault():
    x = -12.0 + 15.0 * S.T_S  # catches up from behind at 15 m/s, hitting the ego's rear
    row = score_scene(S.straight_road(agents=[S.agent(S.box_track(x, 0.0))]), CRUISE, config=NO_FILTER)
    assert row.nc == 1.0


def test_red_light_runner_fails_tlc_and_the_stopping_expert_passes():
    rec = S.crossing(light=LightState.RED, stop_at=39.5)
    assert score_scene(rec, human_plan(rec), config=NO_FILTER).tlc == 1.0
    row = score_scene(rec, CRUISE, config=NO_FILTER)
    assert row.tlc == 0.0 and row.epdms == 0.0
    _assert_clean(row, "tlc")
    green = S.crossing(light=LightState.GREEN)
    assert score_scene(green, CRUISE, config=NO_FILTER).tlc == 1.0


def test_driving_against_traffic_fails_ddc():
    rec = S.straight_road(ego_log=S.ego_log_along_x(10.0, y=S.W))  # already in the oncoming lane
    row = score_scene(rec, CRUISE, config=NO_FILTER)  # plans are in the ego frame: stay in that lane
    assert row.ddc == 0.0 and row.epdms == 0.0
    _assert_clean(row, "ddc")


def test_weaving_off_the_centreline_fails_lk_only():
    row = score_scene(S.straight_road(), S.plan_along(10 * T, 0.8), config=NO_FILTER)
    assert row.lk == 0.0
    _assert_clean(row)
    assert row.ttc == 1.0 and row.c == 1.0
    assert row.epdms == pytest.approx((5 * row.ep + 5 + 0 + 2 + 2) / 16)


def test_harsh_braking_fails_comfort():
    row = score_scene(S.straight_road(), S.plan_along(np.r_[4.0, 6.0, 7.0, 7.5, 7.6, 7.6, 7.6, 7.6]),
                      config=NO_FILTER)
    assert row.c == 0.0 and row.hc == 0.0
    _assert_clean(row)
    assert row.ttc == 1.0


def test_standing_still_where_progress_was_possible_has_no_ep():
    rec = S.straight_road(speed=0.0)
    row = score_scene(rec, np.zeros((8, 3)), config=NO_FILTER)
    assert row.ep < 0.05 and row.ep_pdms < 0.05
    _assert_clean(row)


def test_human_filter_forgives_what_the_human_also_does():
    rec = S.straight_road(agents=[S.agent(S.box_track(25.0, 0.0))])  # the log drives through it
    on = score_scene(rec, CRUISE)
    off = score_scene(rec, CRUISE, config=NO_FILTER)
    assert on.nc == off.nc == 0.0  # columns stay honest
    assert "nc" in on.filtered and off.filtered == ""
    assert off.epdms == 0.0 and on.epdms > 0.5
    assert on.human_epdms == 0.0


def test_two_frame_comfort_uses_the_previous_token():
    prev = S.straight_road(token="a", ego_log=S.ego_log_along_x(10.0, x0=-5.0))
    cur = S.straight_road(token="b", prev_token="a")
    brake = S.plan_along(np.r_[4.0, 6.0, 7.0, 7.5, 7.6, 7.6, 7.6, 7.6])
    rows = score_split([prev, cur], np.stack([CRUISE, CRUISE]), config=NO_FILTER)
    assert [r.has_prev for r in rows] == [False, True]
    assert rows[1].ec == 1.0
    rows = score_split([prev, cur], np.stack([CRUISE, brake]), config=NO_FILTER)
    assert rows[1].ec == 0.0 and rows[0].ec == 1.0
    agg = aggregate(rows)
    assert agg["scenes"] == 2 and agg["scenes_with_prev"] == 1
    assert agg["ec"] == pytest.approx(0.5)
    assert agg["epdms"] == pytest.approx(np.mean([r.epdms for r in rows]))


def test_extended_comfort_is_never_filtered_by_the_human():
    # The log cruises at 10 m/s in frame a and brakes hard from frame b on: the human's own two
    # plans disagree (its EC is 0), and so do the agent's. NAVSIM adds EC after the human filter.
    prev = S.straight_road(token="a", ego_log=S.ego_log_along_x(10.0, x0=-5.0))
    cur = S.straight_road(token="b", prev_token="a", ego_log=S.ego_log_along_x(10.0, accel=-4.0))
    brake = S.plan_along(np.r_[4.0, 6.0, 7.0, 7.5, 7.6, 7.6, 7.6, 7.6])
    on, off = (score_split([prev, cur], np.stack([CRUISE, brake]), config=ScorerConfig(human_filter=f))[1]
               for f in (True, False))
    sims = simulate_scenes([cur, prev], np.stack([brake, CRUISE]), ScorerConfig(), ReferenceConfig())
    human_ec = comfort.two_frame_comfort(sims[0].states[[HUMAN]], sims[1].states[[HUMAN]], ScorerConfig())
    assert human_ec[0] == 0.0  # the case is what it says: the human fails EC too
    assert on.ec == off.ec == 0.0
    assert "ec" not in on.filtered.split(";")
    scored = {k: 1.0 if k in on.filtered.split(";") else getattr(on, k)
              for k in ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec")}
    assert on.epdms == pytest.approx(epdms_formula(scored, ScorerConfig()))
    assert on.epdms < epdms_formula(dict(scored, ec=1.0), ScorerConfig()) - 0.1  # EC still counts


# ---- formulas against worked examples -------------------------------------------------------


def test_pdms_formula_worked_example():
    m = {"nc": 1.0, "dac": 1.0, "ttc": 0.0, "ep_pdms": 0.6, "c": 1.0}
    assert pdms_formula(m, ScorerConfig()) == pytest.approx((0 + 3.0 + 2) / 12)
    assert pdms_formula(dict(m, nc=0.5), ScorerConfig()) == pytest.approx(0.5 * 5 / 12)


def test_epdms_formula_worked_example():
    m = {"nc": 1.0, "dac": 1.0, "ddc": 0.5, "tlc": 1.0, "ep": 0.8, "ttc": 1.0, "lk": 0.0, "hc": 1.0, "ec": 1.0}
    assert epdms_formula(m, ScorerConfig()) == pytest.approx(0.5 * (4 + 5 + 0 + 2 + 2) / 16)


def test_ep_rules_worked_example():
    cfg = ScorerConfig()
    raw, mult = np.array([20.0, 20.0, 3.0, 0.0]), np.array([1.0, 0.0, 1.0, 0.0])
    # reference 40 m: v1.1 masks the agent's own progress, v2 does not
    assert ep_v11(raw, mult, 40.0, 1.0, cfg).tolist() == [0.5, 0.0, 3 / 40, 0.0]
    assert ep_v2(raw, mult, 40.0, 1.0, cfg).tolist() == [0.5, 0.5, 3 / 40, 0.0]
    # normaliser under 5 m: EP = 1 (v1.1: 0 where masked out)
    assert ep_v11(np.array([3.0, 3.0]), np.array([1.0, 0.0]), 4.0, 1.0, cfg).tolist() == [1.0, 0.0]
    assert ep_v2(np.array([3.0, 3.0]), np.array([1.0, 0.0]), 4.0, 1.0, cfg).tolist() == [1.0, 1.0]
    # the planner beating the reference sets the normaliser
    assert ep_v2(np.array([50.0]), np.array([1.0]), 40.0, 1.0, cfg).tolist() == [1.0]


# ---- malformed plans ------------------------------------------------------------------------


@pytest.mark.parametrize("plan, text", [
    (np.full((8, 3), np.nan), "NaN"),
    (np.zeros((8, 2)), "shape"),
    (np.zeros((4, 3)), "8 poses"),
    (np.zeros(24), "shape"),
])
def test_malformed_plans_are_user_errors(plan, text):
    with pytest.raises(UserError, match=text) as exc:
        score_scene(S.straight_road(), plan)
    assert exc.value.key == "trajectory"


def test_plan_count_mismatch_is_a_user_error():
    with pytest.raises(UserError, match="2 plans for 1 scenes"):
        score_split([S.straight_road()], np.zeros((2, 8, 3)))


def test_lane_keeping_run_length_skips_intersections():
    from types import SimpleNamespace

    from gfexp.eval.pdm import _lk

    cfg = ScorerConfig()
    dev = np.zeros((4, 41))
    dev[0, 5:24] = 1.0  # 19 steps off: passes
    dev[1, 5:25] = 1.0  # 20 steps off: fails
    dev[2, 5:15] = dev[2, 20:30] = 1.0  # 10 + 10 off with an intersection between: still one run
    dev[3, 5:15] = dev[3, 16:26] = 1.0  # 10 + 10 off with one on-centre step between: reset
    inter = np.zeros((4, 41), bool)
    inter[2, 15:20] = True
    areas = SimpleNamespace(lane_deviation=dev, in_intersection=inter)
    assert _lk(areas, cfg).tolist() == [1.0, 0.0, 0.0, 1.0]


def test_driving_direction_thresholds_worked_example():
    from types import SimpleNamespace

    from gfexp.data.records import CURRENT_INDEX
    from gfexp.eval.pdm import _ddc

    cfg = ScorerConfig()
    states = np.repeat(S.ego_log_along_x(10.0)[None, CURRENT_INDEX:], 4, 0)  # 1 m per step
    oncoming = np.zeros((4, 41), bool)
    oncoming[1, 10:13] = True  # 3 displacements against traffic: 3 m in 1 s -> 0.5
    oncoming[2, 10:17] = True  # 7 m -> 0
    oncoming[3, 10:30] = True  # 20 m, but inside an intersection: ignored (v2)
    inter = np.zeros((4, 41), bool)
    inter[3] = True
    areas = SimpleNamespace(oncoming=oncoming, in_intersection=inter)
    np.testing.assert_allclose(_ddc(None, states, areas, cfg), [1.0, 0.5, 0.0, 1.0], atol=0)
