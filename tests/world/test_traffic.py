import numpy as np
import pytest

from gfexp.data.records import LightState
from gfexp.world.traffic import (
    DS,
    Discs,
    IDMParams,
    Path,
    Pedestrians,
    Vehicles,
    box_discs,
    idm,
    lane_change,
    light_schedule,
)

G, Y, R = LightState.GREEN, LightState.YELLOW, LightState.RED


def _straight(y=0.0, length=200.0):
    x = np.linspace(0.0, length, 21)
    return Path.from_points(np.stack([x, np.full_like(x, y)], axis=1))


def _fleet(paths, s, v, stops=None):
    n = len(paths)
    return Vehicles(paths=paths, s=np.array(s, float), v=np.array(v, float), v0=np.full(n, 12.0),
                    length=np.full(n, 4.5), width=np.full(n, 1.9), stops=stops or [[] for _ in paths])


NO_LIGHTS = np.zeros(0, np.int8)


def _run(fleet, steps, others=None, lights=NO_LIGHTS):
    for _ in range(steps):
        discs = Discs.concat([fleet.discs()] + ([others] if others is not None else []))
        fleet.step(discs, 0, lights)


def test_path_resamples_projects_and_measures_lateral_offsets():
    p = _straight()
    assert p.length == pytest.approx(200.0) and np.allclose(np.diff(p.xy[:, 0]), DS)
    pts = np.array([[10.3, 1.0], [55.55, -2.0]])
    s = p.project(pts)
    np.testing.assert_allclose(s, [10.3, 55.55], atol=1e-9)
    np.testing.assert_allclose(p.lateral(pts, s), [1.0, -2.0], atol=1e-9)
    np.testing.assert_allclose(p.pose(np.array([12.25]))[0], [12.25, 0.0, 0.0], atol=1e-12)


def test_idm_is_zero_at_equilibrium_and_brakes_when_the_gap_is_short():
    p = IDMParams()
    v = 10.0
    s_eq = (p.s0 + v * p.headway) / np.sqrt(1 - (v / 12.0) ** 4)
    assert idm(v, 12.0, s_eq, 0.0, p) == pytest.approx(0.0, abs=1e-9)
    assert idm(v, 12.0, 5.0, 0.0, p) < -p.b
    assert idm(0.0, 12.0, np.inf, 0.0, p) == pytest.approx(p.a_max)


def test_vehicle_stops_behind_a_standing_obstacle_without_touching_it():
    fleet = _fleet([_straight()], [20.0], [12.0])
    obstacle = box_discs(np.array([[90.0, 0.0, 0.0, 4.5, 1.9]]), np.zeros((1, 2)))
    _run(fleet, 150, obstacle)
    front = fleet.s[0] + 2.25
    assert fleet.v[0] < 0.05
    assert 90.0 - 2.25 - front == pytest.approx(IDMParams().s0, abs=1.0)


def test_follower_keeps_a_safe_gap_to_a_braking_leader():
    fleet = _fleet([_straight(), _straight()], [60.0, 30.0], [10.0, 10.0])
    gaps = []
    for k in range(140):
        if k == 10:
            fleet.v0 = np.array([0.0, 12.0])  # the leader stops
        _run(fleet, 1)
        gaps.append(fleet.s[0] - fleet.s[1] - 4.5)
    assert min(gaps) > 1.0 and fleet.v[1] < 0.5


def test_vehicle_in_the_next_lane_is_not_a_leader():
    fleet = _fleet([_straight(0.0), _straight(3.5)], [30.0, 40.0], [10.0, 5.0])
    _run(fleet, 20)
    assert fleet.v[0] > 10.0  # it accelerates towards v0 beside the slow car


def test_red_light_stops_the_vehicle_before_the_stop_line_and_green_releases_it():
    p = _straight()
    fleet = _fleet([p], [20.0], [10.0], stops=[[(80.0, 0)]])
    for _ in range(120):
        _run(fleet, 1, lights=np.array([R], np.int8))
        assert fleet.s[0] + 2.25 < 80.0
    assert fleet.v[0] < 0.1
    _run(fleet, 40, lights=np.array([G], np.int8))
    assert fleet.s[0] + 2.25 > 80.0


def test_lane_change_moves_from_one_lane_to_the_other_smoothly():
    a, b = _straight(0.0), _straight(3.5)
    p = lane_change(a, b, 50.0, 30.0)
    assert p.xy[0, 1] == pytest.approx(0.0) and p.xy[-1, 1] == pytest.approx(3.5)
    assert p.xy[45, 1] == pytest.approx(0.0, abs=1e-9) and p.xy[85, 1] == pytest.approx(3.5, abs=1e-9)
    assert np.abs(p.curvature).max() < 0.05
    assert p.length == pytest.approx(200.0, abs=1.0)


def test_light_schedule_cycles_through_phases():
    phases = [(2.0, (G, R)), (1.0, (Y, R)), (1.0, (R, G))]
    s = light_schedule(phases, 2, 50)
    assert s.shape == (2, 50) and s.dtype == np.int8
    assert (s[:, 0] == [G, R]).all() and (s[:, 25] == [Y, R]).all() and (s[:, 35] == [R, G]).all()
    assert (s[:, 40] == [G, R]).all()  # the cycle repeats after 4 s
    assert (light_schedule(phases, 2, 5, start=3.5)[:, 0] == [R, G]).all()


def test_pedestrian_waits_at_the_kerb_while_a_vehicle_approaches():
    cross = np.array([[50.0, -8.0], [50.0, 8.0]])
    peds = Pedestrians(paths=[Path.from_points(cross)], s=np.array([0.0]), speed=np.array([1.5]),
                       start_step=np.array([0]), kerb=np.array([3.0]), waits=np.array([True]))
    car = np.array([[30.0, 0.0, 0.0, 4.5, 1.9]])
    for k in range(30):
        peds.step(k, car, np.array([[10.0, 0.0]]))
    assert peds.s[0] < 3.0 and peds.v[0] == 0.0
    for k in range(30, 60):
        peds.step(k, car + [[200.0, 0, 0, 0, 0]], np.array([[10.0, 0.0]]))  # the car has gone
    assert peds.s[0] > 3.0

