import numpy as np
import pytest

from gfexp.data.records import CURRENT_INDEX, NUM_STEPS, Ego, poses_world_to_ego
from gfexp.errors import UserError
from gfexp.world.sim import World


def _route_plan(world: World, speed: float | None = None, offset: float = 0.0) -> np.ndarray:
    """Poses along the route ahead at constant speed (a simple route-following planner)."""
    rec = world.snapshot()
    ego = rec.ego_log[CURRENT_INDEX]
    route = world.setup.expert.path
    s = route.project(ego[None, :2])[0]
    v = ego[Ego.VX] if speed is None else speed
    poses = route.pose(s + np.arange(1, 9) * 0.5 * v)
    plan = poses_world_to_ego(poses, ego[:3])
    plan[:, 1] += offset * np.arange(1, 9) / 8
    return plan


def test_reset_gives_the_current_record_with_expert_history():
    w = World("free_driving", 3)
    rec = w.reset()
    assert rec.ego_log.shape == (NUM_STEPS, 9)
    assert np.isfinite(rec.ego_log[: CURRENT_INDEX + 1]).all() and np.isnan(rec.ego_log[CURRENT_INDEX + 1:]).all()
    assert np.isnan(rec.agent_boxes[:, CURRENT_INDEX + 1:]).all()
    # the history is the open-loop episode's history
    from gfexp.world.scenarios import generate_episode

    ref = generate_episode("free_driving", 3, samples=1)[0]
    np.testing.assert_allclose(rec.ego_log[: CURRENT_INDEX + 1], ref.ego_log[: CURRENT_INDEX + 1])


def test_following_the_route_makes_progress_without_incident():
    w = World("free_driving", 1)
    w.reset()
    total = 0.0
    for _ in range(8):
        info = w.step(_route_plan(w))
        assert not (info.collision or info.off_road or info.red_light)
        total = info.progress
    assert total == pytest.approx(8 * 0.5 * w.snapshot().ego_log[0, Ego.VX], rel=0.25)
    assert info.step == 40 and not info.done
    rec = w.snapshot()
    assert rec.token.endswith("cl40") and rec.prev_token.endswith("cl35")
    assert w.reset().prev_token is None


def test_driving_off_the_road_is_reported():
    w = World("free_driving", 2)
    w.reset()
    k = np.arange(1, 9)
    veer = np.stack([4.0 * k, -1.5 * k, np.full(8, -0.35)], axis=1)  # straight off to the right
    infos = [w.step(veer) for _ in range(6)]
    assert any(i.off_road for i in infos)


def test_running_the_red_light_is_reported():
    for seed in range(6):
        w = World("traffic_light", seed)
        w.reset()
        if not (w.setup.lights[w.setup.meta["light"], CURRENT_INDEX:CURRENT_INDEX + 80] != 0).all():
            continue  # this seed's light is green or yellow for a while
        infos = [w.step(_route_plan(w, speed=10.0)) for _ in range(8)]
        assert any(i.red_light for i in infos)
        return
    pytest.fail("no seed with a long red light")


def test_driving_into_the_blocked_lane_hits_the_cones_before_the_car():
    w = World("overtake", 0)
    w.reset()
    lane = w.setup.map.lanes[w.setup.meta["from_lane"]].centerline
    for _ in range(20):
        ego = w.snapshot().ego_log[CURRENT_INDEX]
        ahead = np.stack([ego[0] + np.arange(1, 9) * 5.0, np.full(8, lane[0, 1]), np.zeros(8)], axis=1)
        info = w.step(poses_world_to_ego(ahead, ego[:3]))
        if info.done:
            break
    assert info.collision and info.collision_type == "STATIC" and info.done
    b = w.setup.meta["blocker"]
    assert info.collided_agent in (b + 1, b + 2, b + 3)  # the cones placed behind the broken-down car


def test_traffic_reacts_to_a_stopped_ego():
    """Vehicles behind the ego brake for it instead of driving into it."""
    for seed in range(10):
        w = World("free_driving", seed)
        rec = w.reset()
        veh = w.setup.vehicles
        ego_lane = w.setup.route[0]
        behind = [j for j in range(len(veh)) if veh.paths[j].lane[0] == ego_lane
                  and w.setup.expert.s - 80 < veh.s[j] < w.setup.expert.s]
        if not behind:
            continue
        stop = np.zeros((8, 3))
        for _ in range(36):
            info = w.step(stop)
            assert not info.collision
        j = behind[0]
        assert veh.v[j] < 0.5 and w.setup.expert.path.project(veh.boxes()[j:j + 1, :2])[0] > 0
        gap = w.setup.expert.path.project(w.snapshot().ego_log[CURRENT_INDEX:CURRENT_INDEX + 1, :2])[0] - \
            w.setup.expert.path.project(veh.boxes()[j:j + 1, :2])[0]
        assert 3.0 < gap < 15.0  # queued right behind the ego
        del rec
        return
    pytest.fail("no seed with a follower")


def test_bad_plans_are_user_errors():
    w = World("merge", 0)
    with pytest.raises(UserError):
        w.step(np.zeros((8, 3)))
    w.reset()
    with pytest.raises(UserError) as e:
        w.step(np.zeros((8, 2)))
    assert e.value.key == "plan_ego"
    with pytest.raises(UserError) as e:
        w.step(np.zeros((8, 3)), steps=0)
    assert e.value.key == "steps"
