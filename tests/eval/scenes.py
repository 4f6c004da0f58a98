"""Hand-built scene records for the scorer tests: a straight two-way road and a signalised crossing.

Road: lane 1 eastbound along y = 0, lane 2 westbound along y = 3.5 (3.5 m lanes), x in [-60, 200].
The logged ego drives lane 1 at `speed` with its rear axle at x = 0 at t = 0. The crossing adds a
light-governed connector (x in [40, 56]) inside an intersection square, with a north-south road.
"""

from __future__ import annotations

import numpy as np
import shapely

from gfexp.world.control import states_from_poses
from gfexp.data.records import (CURRENT_INDEX, NUM_STEPS, AgentType, Lane, LightState, MapRecord,
                                 SceneRecord, TrafficLight)

W = 3.5  # lane width
X0, X1 = -60.0, 200.0
T_S = (np.arange(NUM_STEPS) - CURRENT_INDEX) * 0.1  # seconds, 0 at the current frame


def _line(x0, x1, y, n=None):
    n = n or int(abs(x1 - x0)) + 1
    return np.stack([np.linspace(x0, x1, n), np.full(n, y)], -1)


def ego_log_along_x(speed: float, *, y: float = 0.0, accel: float = 0.0, x0: float = 0.0) -> np.ndarray:
    """States [56, 9] of the ego on y = const, x(0) = x0, speed v(t) = speed + accel t (stops at 0)."""
    v = np.maximum(speed + accel * T_S, 0.0)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.1)])
    x += x0 - x[CURRENT_INDEX]
    poses = np.stack([x, np.full_like(x, y), np.zeros_like(x)], -1)
    return states_from_poses(poses[None])[0]


def box_track(x, y, heading=0.0, length=4.5, width=1.9) -> np.ndarray:
    """Agent boxes [56, 5] from scalars or arrays over the 56 steps."""
    f = lambda v: np.broadcast_to(np.asarray(v, float), (NUM_STEPS,))
    return np.stack([f(x), f(y), f(heading), f(length), f(width)], -1)


def _record(lanes, drivable, *, ego_log, agents=(), intersections=(), lights=(), light_states=None,
            route=(1,), token="scene", scenario="hand_built", prev_token=None) -> SceneRecord:
    boxes = np.stack([a["boxes"] for a in agents]) if agents else np.zeros((0, NUM_STEPS, 5))
    vel = np.stack([np.gradient(a["boxes"][:, :2], 0.1, axis=0) for a in agents]) if agents \
        else np.zeros((0, NUM_STEPS, 2))
    return SceneRecord(
        token=token, scenario=scenario, seed=0,
        map=MapRecord(lanes={l.id: l for l in lanes}, drivable=drivable,
                      intersections=list(intersections), lights=list(lights)),
        agent_ids=np.arange(len(agents), dtype=np.int64),
        agent_types=np.array([a["type"] for a in agents], dtype=np.int64),
        agent_boxes=boxes, agent_velocity=vel,
        light_states=light_states if light_states is not None else np.zeros((len(lights), NUM_STEPS), np.int8),
        ego_log=ego_log, route=tuple(route), command=1, prev_token=prev_token,
    )


def agent(boxes, kind=AgentType.VEHICLE) -> dict:
    return {"boxes": boxes, "type": int(kind)}


def straight_road(*, speed=10.0, accel=0.0, agents=(), ego_log=None, token="straight",
                  prev_token=None, speed_limit=10.0) -> SceneRecord:
    """Two-way straight road; the ego drives lane 1 eastbound (speed limit = the log's speed)."""
    lanes = [
        Lane(1, _line(X0, X1, 0.0), W, speed_limit),
        Lane(2, _line(X1, X0, W), W, speed_limit),
    ]
    drivable = shapely.box(X0, -W / 2, X1, 1.5 * W)
    log = ego_log if ego_log is not None else ego_log_along_x(speed, accel=accel)
    return _record(lanes, drivable, ego_log=log, agents=agents, token=token, prev_token=prev_token)


def crossing(*, light=LightState.RED, speed=10.0, stop_at=None, token="crossing") -> SceneRecord:
    """Straight eastbound approach (lane 1), connector 3 through a square intersection, exit lane 4.

    The light (id 0) governs connector 3 and holds `light` over the whole scene. `stop_at` makes the
    logged ego brake to stand with its front at that x (default: drive through at `speed`).
    """
    a, b = 40.0, 56.0
    lanes = [
        Lane(1, _line(X0, a, 0.0), W, 15.0, successors=(3,)),
        Lane(3, _line(a, b, 0.0, 17), W, 15.0, predecessors=(1,), successors=(4,),
             in_intersection=True, light_id=0),
        Lane(4, _line(b, X1, 0.0), W, 15.0, predecessors=(3,)),
        Lane(5, _line(X1, X0, W), W, 15.0),
        Lane(6, np.stack([np.full(61, 48.0), np.linspace(-60, 60, 61)], -1), W, 15.0),
    ]
    square = shapely.box(a, -W / 2 - 4, b, 1.5 * W + 4)
    drivable = shapely.union_all([shapely.box(X0, -W / 2, X1, 1.5 * W), square,
                                  shapely.box(48 - W / 2, -60, 48 + W / 2, 60)])
    lights = [TrafficLight(0, np.array([[a, -W / 2], [a, W / 2]]), (3,))]
    states = np.full((1, NUM_STEPS), int(light), np.int8)
    log = ego_log_along_x(speed) if stop_at is None else _stopping_log(speed, stop_at)
    return _record(lanes, drivable, ego_log=log, intersections=[square], lights=lights,
                   light_states=states, route=(1, 3, 4), token=token)


def _stopping_log(speed: float, stop_front_x: float) -> np.ndarray:
    """Constant deceleration from `speed` at t = 0 to a stop with the front bumper at stop_front_x."""
    front = 1.461 + 5.176 / 2
    dist = stop_front_x - front
    decel = speed**2 / (2 * dist)
    v = np.where(T_S < 0, speed, np.maximum(speed - decel * np.maximum(T_S, 0), 0.0))
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.1)])
    x -= x[CURRENT_INDEX]
    poses = np.stack([x, np.zeros_like(x), np.zeros_like(x)], -1)
    return states_from_poses(poses[None])[0]


def plan_along(x: np.ndarray, y: np.ndarray | float = 0.0) -> np.ndarray:
    """An 8-pose plan [8, 3] from x (and y) at t = 0.5 .. 4 s, heading from the path direction."""
    y = np.broadcast_to(np.asarray(y, float), x.shape)
    px, py = np.r_[0.0, x], np.r_[0.0, y]
    h = np.arctan2(np.diff(py), np.maximum(np.diff(px), 1e-6))
    return np.stack([x, y, h], -1)


POSE_T = np.arange(1, 9) * 0.5
