"""A scene record's geometry in the ego frame (`gfexp.viz.scene`), which the rerun recording and the
report's BEV panels both draw: agents present at t = 0 only, boxes, lanes, drivable area and holes."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from gfexp.data.records import CURRENT_INDEX, PACIFICA, AgentType
from gfexp.viz.scene import ego_scene
from tests.eval.scenes import _record, agent, box_track, ego_log_along_x, straight_road


def test_agents_lanes_and_the_drivable_area_move_into_the_ego_frame():
    ahead = agent(box_track(30.0, 3.5, heading=np.pi, length=4.0, width=2.0))
    gone = box_track(50.0, 0.0)
    gone[CURRENT_INDEX] = np.nan  # absent at t = 0: not drawn
    walker = agent(box_track(25.0, -2.0, length=0.5, width=0.5), AgentType.PEDESTRIAN)
    record = straight_road(agents=[ahead, agent(gone), walker], ego_log=ego_log_along_x(10.0, x0=20.0))
    scene = ego_scene(record)
    assert scene.kinds == [AgentType.VEHICLE, AgentType.PEDESTRIAN]
    # the oncoming car, 10 m ahead and one lane left, facing the ego: corners front-left,
    # front-right, rear-right, rear-left of the car itself, so its left is on the ego's right
    assert scene.boxes[0] == pytest.approx(np.array([[8.0, 2.5], [8.0, 4.5], [12.0, 4.5], [12.0, 2.5]]))
    assert scene.boxes[1].mean(0) == pytest.approx([5.0, -2.0])
    assert scene.lanes[0][0] == pytest.approx([-80.0, 0.0])  # lane 1 starts at world x = -60
    (ring,) = scene.drivable
    assert ring[:, 0].min() == pytest.approx(-80.0) and ring[:, 0].max() == pytest.approx(180.0)
    assert scene.holes == [] and scene.layers["crosswalks"] == []
    # the ego's own box: ahead of its rear axle by the Pacifica's overhangs
    assert scene.ego[:, 0].max() == pytest.approx(PACIFICA.rear_axle_to_center + PACIFICA.length / 2)
    assert scene.ego[:, 1].max() == pytest.approx(PACIFICA.width / 2)


def test_a_drivable_area_with_a_hole_and_several_parts():
    base = straight_road()
    road = shapely.box(-60, -2, 200, 6).difference(shapely.box(10, 0, 20, 4))  # a median island
    extra = shapely.box(300, 0, 310, 10)
    record = _record(list(base.map.lanes.values()), shapely.union_all([road, extra]), ego_log=base.ego_log)
    scene = ego_scene(record)
    assert len(scene.drivable) == 2 and len(scene.holes) == 1
    assert scene.holes[0].min(0) == pytest.approx([10.0, 0.0]) and scene.holes[0].max(0) == pytest.approx([20.0, 4.0])
    assert len(scene.boxes) == 0 and scene.boxes.shape == (0, 4, 2)
