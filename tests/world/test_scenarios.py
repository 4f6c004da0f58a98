import numpy as np
import pytest
import shapely

from gfexp.data.records import (
    CURRENT_INDEX,
    EGO_STATE_DIM,
    NUM_STEPS,
    AgentType,
    Ego,
    LightState,
    SceneRecord,
    wrap_angle,
)
from gfexp.errors import UserError
from gfexp.registry import SCENARIO
from gfexp.world.expert import FRONT_M
from gfexp.world.scenarios import KINDS, WorldConfig, generate_episode, sample_kinds
from gfexp.world.traffic import Path

_ARRAYS = ("agent_ids", "agent_types", "agent_boxes", "agent_velocity", "light_states", "ego_log")


def _heading_change(rec) -> float:
    h = np.unwrap(rec.ego_log[:, Ego.HEADING])
    return float(np.degrees(h[-1] - h[0]))


def test_every_kind_is_registered():
    assert SCENARIO.names() == sorted(KINDS)


def test_records_are_complete_and_tokens_chain():
    recs = generate_episode("free_driving", 5, samples=3)
    assert [r.token for r in recs] == ["free_driving-000005-0", "free_driving-000005-1", "free_driving-000005-2"]
    assert [r.prev_token for r in recs] == [None, "free_driving-000005-0", "free_driving-000005-1"]
    for r in recs:
        a = len(r.agent_ids)
        assert r.agent_boxes.shape == (a, NUM_STEPS, 5) and r.agent_velocity.shape == (a, NUM_STEPS, 2)
        assert r.ego_log.shape == (NUM_STEPS, EGO_STATE_DIM) and np.isfinite(r.ego_log).all()
        assert r.light_states.shape == (len(r.map.lights), NUM_STEPS)
        assert all(lane in r.map.lanes for lane in r.route) and 0 <= r.command <= 2
        assert set(np.unique(r.agent_types)) <= {AgentType.VEHICLE, AgentType.PEDESTRIAN, AgentType.STATIC}
    # token 1 is token 0 shifted by 5 steps (0.5 s)
    np.testing.assert_array_equal(recs[1].ego_log[:-5], recs[0].ego_log[5:])
    np.testing.assert_array_equal(recs[1].agent_boxes[:, :-5], recs[0].agent_boxes[:, 5:])


def test_same_seed_gives_identical_records_and_another_seed_does_not():
    for kind in ("give_way", "merge"):
        a, b = generate_episode(kind, 11), generate_episode(kind, 11)
        for ra, rb in zip(a, b):
            for name in _ARRAYS:
                x, y = getattr(ra, name), getattr(rb, name)
                assert x.tobytes() == y.tobytes(), name
            assert ra.map.drivable.equals_exact(rb.map.drivable, 0) and ra.meta == rb.meta
        c = generate_episode(kind, 12)
        assert c[0].ego_log.tobytes() != a[0].ego_log.tobytes()


def test_generated_record_round_trips_through_disk(tmp_path):
    rec = generate_episode("traffic_light", 2, samples=1)[0]
    rec.save(tmp_path / "r.npz")
    back = SceneRecord.load(tmp_path / "r.npz")
    np.testing.assert_array_equal(back.agent_boxes, rec.agent_boxes)
    assert back.meta == rec.meta and back.route == rec.route and len(back.map.lights) == 4


def test_the_route_extends_80_m_behind_and_ahead_of_the_ego_on_the_drivable_area():
    for kind in KINDS:
        rec = generate_episode(kind, 1, samples=2)[-1]
        route = Path.from_lanes(rec.map, rec.route)
        s = route.project(rec.ego_pose[None, :2])[0]
        assert s >= 80.0 and route.length - s >= 80.0, kind
        near = route.xy[int(s - 80): int(s + 80)]
        assert rec.map.drivable.buffer(1e-6).contains(shapely.MultiPoint(near)), kind


# ---- each kind produces its situation -----------------------------------------------------------


@pytest.mark.parametrize("kind", ["emergency_cut_in", "emergency_pedestrian"])
def test_emergency_the_expert_brakes_hard_after_the_event(kind):
    for seed in range(4):
        rec = generate_episode(kind, seed, samples=1)[0]
        k = rec.meta["brake_step"]
        assert rec.meta["emergency"] and CURRENT_INDEX <= k < NUM_STEPS
        ax = rec.ego_log[:, Ego.AX]
        assert ax[: k - 10].min() > -1.0  # calm until 1 s before the event (the expert looks 1 s ahead)
        assert ax[k:].min() < -4.0


def test_traffic_light_expert_never_crosses_the_stop_line_on_red_and_stops():
    stopped = 0
    for seed in range(6):
        rec = generate_episode("traffic_light", seed, samples=1)[0]
        route = Path.from_lanes(rec.map, rec.route)
        front = route.project(rec.ego_log[:, :2]) + FRONT_M
        red = rec.light_states[rec.meta["light"]] == LightState.RED
        crossing = (front[:-1] < rec.meta["stop_s"]) & (front[1:] >= rec.meta["stop_s"])
        assert not (crossing & red[1:]).any()
        if red[CURRENT_INDEX:].all():
            assert front.max() < rec.meta["stop_s"]
            assert rec.ego_log[-1, Ego.VX] < 3.0
            stopped += 1
    assert stopped >= 2


def test_give_way_expert_yields_to_the_priority_vehicle():
    for seed in range(4):
        rec = generate_episode("give_way", seed, samples=1)[0]
        j = rec.meta["priority_agent"] - 1
        ego_x = rec.ego_log[:, Ego.X] + FRONT_M
        other_y = rec.agent_boxes[j, :, 1]
        # the priority car (driving south through x ~ 0) passes the junction centre before the ego's front gets there
        passed = np.nonzero(other_y < 0.0)[0]
        assert len(passed) and (ego_x[: passed[0]] < -3.0).all()
        v = rec.ego_log[:, Ego.VX]
        assert v.min() < v[0] - 1.0  # it slows down to let the priority car through first


def test_overtake_expert_changes_lane_around_the_blocker():
    for seed in range(3):
        rec = generate_episode("overtake", seed, samples=1)[0]
        src = rec.map.lanes[rec.meta["from_lane"]].centerline
        dst = rec.map.lanes[rec.meta["to_lane"]].centerline
        y = rec.ego_log[:, Ego.Y]
        assert abs(y[0] - src[0, 1]) < 0.05 and abs(y[-1] - dst[0, 1]) < 0.1
        blocker = rec.agent_boxes[rec.meta["blocker"] - 1]
        assert abs(blocker[0, 1] - src[0, 1]) < 0.05 and rec.agent_types[rec.meta["blocker"] - 1] == AgentType.VEHICLE


def test_merge_lane_joins_and_the_expert_ends_in_the_main_lane():
    for seed in range(3):
        rec = generate_episode("merge", seed, samples=1)[0]
        after = rec.map.lanes[rec.meta["merged_lane"]]
        assert set(after.predecessors) == {rec.meta["ramp_lane"], rec.meta["main_lane"]}
        assert rec.route == (rec.meta["ramp_lane"], rec.meta["merged_lane"])
        main_y = after.centerline[0, 1]
        assert abs(rec.ego_log[0, Ego.Y] - main_y) > 3.0 and abs(rec.ego_log[-1, Ego.Y] - main_y) < 0.5


def test_protected_turn_turns_by_about_90_degrees_with_the_matching_command():
    for seed in range(4):
        rec = generate_episode("turn_protected", seed, samples=1)[0]
        dh = _heading_change(rec)
        sign = 1 if rec.meta["turn"] == "left" else -1
        assert 55 < sign * dh < 100
        assert rec.command == (0 if sign > 0 else 2)
        # conflicting arms are red while the ego's (west, light 2) is green
        assert (rec.light_states[2, :CURRENT_INDEX] == LightState.GREEN).all()
        assert (np.delete(rec.light_states, 2, axis=0)[:, :CURRENT_INDEX] == LightState.RED).all()


def test_unprotected_turn_has_oncoming_traffic_and_the_expert_waits_for_it():
    for seed in range(4):
        rec = generate_episode("turn_unprotected", seed, samples=1)[0]
        j = rec.meta["oncoming_agent"] - 1
        h = rec.agent_boxes[j, :, 2]
        ok = np.isfinite(h)
        assert np.abs(wrap_angle(h[ok] - np.pi)).max() < 0.1  # driving west, towards the ego
        assert np.nanmin(np.abs(rec.agent_boxes[j, :, 0])) < 2.0  # through the junction centre
        assert rec.command == 0 and rec.ego_log[:, Ego.VX].min() < 4.0
        # the oncoming car crosses x = 0 while the ego's front is still outside the junction
        k = int(np.nanargmin(np.abs(rec.agent_boxes[j, :, 0])))
        assert rec.ego_log[k, Ego.X] + FRONT_M < -5.0


# ---- configuration errors ------------------------------------------------------------------------


def test_unknown_kind_names_the_key_and_the_kinds():
    with pytest.raises(UserError) as e:
        generate_episode("free_drive", 0)
    assert e.value.key == "scenario" and e.value.allowed == sorted(KINDS)
    assert "did you mean 'free_driving'" in str(e.value)


@pytest.mark.parametrize("bad,key", [({"lanes": 0}, "world.lanes"), ({"lane_width": -3.5}, "world.lane_width"),
                                     ({"traffic_density": -1}, "world.traffic_density"),
                                     ({"lane": 2}, "world.lane")])
def test_impossible_world_values_name_their_key(bad, key):
    with pytest.raises(UserError) as e:
        generate_episode("free_driving", 0, world=bad)
    assert e.value.key == key
    if key == "world.lane":
        assert "lanes" in e.value.allowed


def test_bad_sample_count_is_rejected():
    with pytest.raises(UserError) as e:
        generate_episode("merge", 0, samples=0)
    assert e.value.key == "samples"


def test_world_config_knobs_change_the_map():
    rec = generate_episode("free_driving", 3, samples=1, world=WorldConfig(lanes=3, lane_width=3.0))[0]
    assert len(rec.map.lanes) == 6 and all(lane.width == 3.0 for lane in rec.map.lanes.values())
    empty = generate_episode("free_driving", 3, samples=1,
                             world={"traffic_density": 0, "pedestrian_density": 0, "parked_density": 0})[0]
    assert (empty.agent_types == AgentType.STATIC).all()  # only the shoulder cones are left


def test_sample_kinds_follows_the_mix():
    kinds = sample_kinds({"merge": 3.0, "give_way": 1.0}, 400, seed=0)
    assert set(kinds) == {"merge", "give_way"} and 250 < kinds.count("merge") < 350
    assert sample_kinds({}, 900, seed=1).count("overtake") in range(60, 141)
    assert sample_kinds({"merge": 1.0}, 5, 0) == ["merge"] * 5
    assert sample_kinds({"merge": 1, "give_way": 1}, 20, 4) == sample_kinds({"merge": 1, "give_way": 1}, 20, 4)


@pytest.mark.parametrize("mix,key", [({"mergee": 1.0}, "scenario_mix.mergee"), ({"merge": -1.0}, "scenario_mix.merge"),
                                     ({"merge": 0.0, "give_way": 0.0}, "scenario_mix")])
def test_bad_mix_names_the_key(mix, key):
    with pytest.raises(UserError) as e:
        sample_kinds(mix, 3, 0)
    assert e.value.key == key
    if key.endswith("mergee"):
        assert e.value.allowed == sorted(KINDS)


@pytest.mark.parametrize("kind", ["merge", "emergency_cut_in"])
def test_static_density_puts_cones_and_barriers_on_the_shoulders_of_any_kind(kind):
    def statics(world):
        rec = generate_episode(kind, 5, samples=1, world=world)[0]
        return rec, rec.agent_boxes[rec.agent_types == AgentType.STATIC][:, 0]

    _, none = statics(None)
    rec, boxes = statics({"static_density": 4.0})
    assert len(none) == 0 and len(boxes) >= 2  # these kinds placed none before the switch
    assert {tuple(b) for b in np.round(boxes[:, 3:], 1)} <= {(0.4, 0.4), (2.0, 0.6)}
    lanes = [shapely.LineString(lane.centerline) for lane in rec.map.lanes.values()]
    widths = [lane.width for lane in rec.map.lanes.values()]
    for x, y, *_ in boxes:  # beside the lanes, never on one: no planner has to steer around them
        assert all(shapely.Point(x, y).distance(line) > w / 2 for line, w in zip(lanes, widths))
    parked = rec.agent_boxes[(rec.agent_types == AgentType.VEHICLE) & (np.abs(rec.agent_velocity[:, 0]).sum(-1) == 0)]
    for car in parked[:, 0]:
        assert np.hypot(*(boxes[:, :2] - car[:2]).T).min() >= 4.0
