import numpy as np
import pytest
import shapely

from gfexp.data.records import wrap_angle
from gfexp.world.intersections import add_intersection, turn_of
from gfexp.world.map import (
    MapBuilder,
    RoadSpec,
    add_merge,
    add_road,
    bezier,
    reference_line,
    smoothstep,
)


def _heading(line):
    d = line[-1] - line[-2]
    return float(np.arctan2(d[1], d[0]))


def test_reference_arc_turns_by_curvature_times_length_and_stays_on_its_circle():
    ref = reference_line(np.zeros(2), 0.0, [(100.0, 1 / 50)])
    assert ref[-1, 2] == pytest.approx(2.0, abs=1e-9)
    r = np.linalg.norm(ref[:, :2] - np.array([0.0, 50.0]), axis=1)
    np.testing.assert_allclose(r, 50.0, atol=0.05)


def test_straight_road_lanes_are_one_width_apart_and_inside_the_drivable_area():
    b = MapBuilder()
    road = add_road(b, reference_line(np.zeros(2), 0.0, [(120.0, 0.0)]), RoadSpec(lanes_forward=3, lanes_backward=2,
                                                                                 lane_width=3.2))
    m = b.build()
    assert len(road.forward) == 3 and len(road.backward) == 2 and len(m.lanes) == 5
    ys = [m.lanes[i].centerline[0, 1] for i in road.forward]
    np.testing.assert_allclose(np.diff(ys), -3.2)
    assert m.lanes[road.forward[0]].right == road.forward[1] and m.lanes[road.forward[1]].left == road.forward[0]
    back = m.lanes[road.backward[0]].centerline
    assert back[0, 0] > back[-1, 0]  # backward lanes run the other way
    for lane in m.lanes.values():
        assert m.drivable.contains(shapely.LineString(lane.centerline))
    # walkways lie beside the road, not on it; the road is 5 lanes + 2 shoulders wide
    for w in m.walkways:
        assert w.intersection(m.drivable).area < 1e-6
    assert m.drivable.area == pytest.approx(120 * (5 * 3.2 + 2 * 2.5), rel=1e-3)


def test_curved_road_lanes_stay_parallel():
    b = MapBuilder()
    road = add_road(b, reference_line(np.zeros(2), 0.0, [(50, 0.0), (80, 1 / 100), (50, 0.0)]), RoadSpec())
    m = b.build()
    outer = shapely.LineString(m.lanes[road.forward[1]].centerline)
    pts = shapely.points(m.lanes[road.forward[0]].centerline[5:-5])
    np.testing.assert_allclose(shapely.distance(pts, outer), 3.5, atol=0.02)


def test_four_way_intersection_connectors_turn_and_are_governed_by_lights():
    b = MapBuilder()
    spec = RoadSpec()
    it = add_intersection(b, spec, ("east", "north", "west", "south"), arm_length=100.0)
    m = b.build()
    assert len(m.lights) == 4 and len(m.crosswalks) == 4 and len(m.intersections) == 1
    assert len(it.connectors) == 12
    for (src, dst), cons in it.connectors.items():
        turn = turn_of(src, dst)
        for lin, con, lout in cons:
            lane = m.lanes[con]
            assert lane.in_intersection and lane.light_id == it.lights[src]
            assert con in m.lanes[lin].successors and lout in lane.successors and con in m.lanes[lout].predecessors
            dh = float(wrap_angle(_heading(lane.centerline) - _heading(m.lanes[lin].centerline)))
            expected = {"straight": 0.0, "left": np.pi / 2, "right": -np.pi / 2}[turn]
            assert dh == pytest.approx(expected, abs=0.05)
            assert m.drivable.buffer(1e-6).contains(shapely.LineString(lane.centerline))
            assert con in m.lights[it.lights[src]].lane_ids
    assert turn_of("west", "north") == "left" and turn_of("west", "south") == "right"
    for cw in m.crosswalks:
        assert cw.within(m.drivable.buffer(1e-6))


def test_three_way_intersection_has_six_movements_and_no_lights_when_unsignalised():
    b = MapBuilder()
    it = add_intersection(b, RoadSpec(lanes_forward=1, lanes_backward=1), ("north", "west", "south"),
                          arm_length=100.0, signalised=False)
    m = b.build()
    assert len(it.connectors) == 6 and m.lights == [] and it.lights == {}
    assert all(m.lanes[c].light_id is None for cs in it.connectors.values() for _, c, _ in cs)


def test_merge_lane_joins_the_outer_lane_smoothly():
    b = MapBuilder()
    ml = add_merge(b, RoadSpec(), length_before=120.0, length_after=80.0, taper=40.0)
    m = b.build()
    after = m.lanes[ml.after]
    assert set(after.predecessors) == {ml.before, ml.ramp}
    ramp = m.lanes[ml.ramp].centerline
    np.testing.assert_allclose(ramp[-1], after.centerline[0], atol=1e-9)
    assert ramp[0, 1] == pytest.approx(after.centerline[0, 1] - 3.5)  # one lane further right before the taper
    assert m.drivable.buffer(1e-6).contains(shapely.LineString(ramp))
    assert smoothstep(np.array([0.0, 0.5, 1.0])).tolist() == [0.0, 0.5, 1.0]


def test_bezier_ends_on_its_end_points_with_their_headings():
    line = bezier((0.0, 0.0), 0.0, (10.0, 10.0), np.pi / 2)
    np.testing.assert_allclose(line[0], [0, 0])
    np.testing.assert_allclose(line[-1], [10, 10])
    assert _heading(line) == pytest.approx(np.pi / 2, abs=0.05)
