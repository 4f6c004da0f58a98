"""Closed-loop world: a planner drives the ego, the traffic reacts.

    world = World("give_way", seed=3)
    record = world.reset()                  # t = 0, with 1.5 s of (expert) history
    while True:
        info = world.step(plan_ego)         # plan_ego [8, 3]: poses at 0.5 s in the ego frame
        if info.done:
            break
        record = world.snapshot()

Each `step` tracks the plan with `control.simulate_plan` (LQR on the kinematic bicycle model,
NAVSIM's parameters: the scorer drives plans the same way) for `steps` 10 Hz steps. Traffic
vehicles treat the ego as any other agent in their corridor (a leader when it is in their way,
also 0.5 s and 1 s ahead at constant velocity); crossing pedestrians wait while it approaches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from gfexp.data.records import (
    CURRENT_INDEX,
    EGO_STATE_DIM,
    NUM_STEPS,
    AgentType,
    Ego,
    LightState,
    SceneRecord,
    box_corners,
    ego_box,
    wrap_angle,
)
from gfexp.errors import UserError
from gfexp.world import control
from gfexp.world.episode import (
    Setup,
    Trace,
    advance,
    agent_boxes,
    cut_records,
    static_discs,
    traffic_step,
)
from gfexp.world.expert import FRONT_M
from gfexp.world.scenarios import WorldConfig, build_setup
from gfexp.world.traffic import box_discs

MAX_STEPS = 300  # 30 s: an episode ends after this many closed-loop steps
GOAL_MARGIN_M = 15.0  # done when the ego is this close to the end of its route


@dataclass
class StepInfo:
    """What happened during one `World.step` (over all of its 10 Hz steps)."""

    collision: bool
    collision_type: str | None  # AgentType name of the first agent hit ("VEHICLE", ...), or None
    collided_agent: int | None  # its agent id
    off_road: bool  # a corner of the ego box left the drivable area
    red_light: bool  # the front bumper crossed a stop line while its light was red
    progress: float  # metres along the route since reset
    done: bool  # collision, route end reached or MAX_STEPS
    step: int  # closed-loop steps since reset


class World:
    """A scenario run closed loop. `kind` and `seed` as for `scenarios.generate_episode`."""

    def __init__(self, kind: str, seed: int, world: WorldConfig | dict | None = None,
                 max_steps: int = MAX_STEPS):
        """`max_steps`: closed-loop 10 Hz steps before `done` (the light schedule covers them)."""
        if not isinstance(max_steps, int) or max_steps < 1:
            raise UserError("max_steps must be a positive int", key="max_steps", value=max_steps)
        self.kind, self.seed, self.world, self.max_steps = kind, seed, world, max_steps
        self.setup: Setup | None = None

    # ---- public API ----------------------------------------------------------------------------

    def reset(self) -> SceneRecord:
        """Build the scenario and drive the expert for the history; returns the t = 0 record."""
        self.setup = build_setup(self.kind, self.seed, samples=1, world=self.world,
                                 n_steps=CURRENT_INDEX + self.max_steps + NUM_STEPS)
        self._static = static_discs(self.setup)
        self._boxes, self._vel, self._ego = [], [], []
        ex = self.setup.expert
        for t in range(CURRENT_INDEX + 1):
            st = ex.state().copy()
            st[Ego.HEADING] = float(wrap_angle(st[Ego.HEADING]))
            self._record(st)
            if t < CURRENT_INDEX:
                advance(self.setup, t, self._static)
        self.t = CURRENT_INDEX
        self._route = ex.path
        self._s0 = self._route_s(self._ego[-1])
        self._front_prev = self._s0 + FRONT_M
        self._closed = 0
        self._done = False
        return self.snapshot()

    def step(self, plan_ego: np.ndarray, steps: int = 5) -> StepInfo:
        """Track `plan_ego` [8, 3] (ego frame, 0.5 s apart) for `steps` 10 Hz steps."""
        if self.setup is None:
            raise UserError("World.step called before reset", key="world")
        plan = np.asarray(plan_ego, np.float64)
        if plan.ndim != 2 or plan.shape[1] != 3 or not np.isfinite(plan).all():
            raise UserError("plan_ego must be a finite [T, 3] array", key="plan_ego", value=plan.shape)
        if not 1 <= steps <= 5 * len(plan):
            raise UserError("steps out of range", key="steps", value=steps, allowed=[f"1..{5 * len(plan)}"])
        driven = control.simulate_plan(self._ego[-1][None], plan[None])[0]
        info = {"collision": False, "collision_type": None, "collided_agent": None, "off_road": False, "red_light": False}
        for k in range(1, steps + 1):
            self._advance_traffic()
            self._ego_next(driven[k])
            self._check(info)
            if info["collision"]:
                break
        s = self._route_s(self._ego[-1])
        done = (info["collision"] or s >= self._route.length - GOAL_MARGIN_M or self._closed >= self.max_steps)
        self._done = bool(done)
        return StepInfo(progress=float(s - self._s0), done=self._done, step=self._closed, **info)

    def snapshot(self) -> SceneRecord:
        """The scene at the current time: history from the log, future unknown (NaN, lights known)."""
        s = self.setup
        n_hist = CURRENT_INDEX + 1
        boxes = np.full((s.num_agents, NUM_STEPS, 5), np.nan)
        vel = np.full((s.num_agents, NUM_STEPS, 2), np.nan)
        ego = np.full((NUM_STEPS, EGO_STATE_DIM), np.nan)
        past = slice(max(len(self._ego) - n_hist, 0), len(self._ego))
        k = len(self._ego[past])
        boxes[:, n_hist - k: n_hist] = np.stack(self._boxes[past], axis=1)
        vel[:, n_hist - k: n_hist] = np.stack(self._vel[past], axis=1)
        ego[n_hist - k: n_hist] = np.stack(self._ego[past])
        start = self.t - CURRENT_INDEX
        trace = Trace(ego, boxes, vel, np.zeros(NUM_STEPS))
        view = _shifted(s, start)
        rec = cut_records(view, trace, 1)[0]
        rec.command = _command(self._route, self._route_s(self._ego[-1]), float(self._ego[-1][Ego.VX]))
        rec.token = self._token(self._closed)
        # the snapshot 0.5 s earlier (two-frame comfort), if the loop was there
        rec.prev_token = self._token(self._closed - 5) if self._closed >= 5 else None
        rec.meta = dict(rec.meta, closed_loop_step=self._closed)
        return rec

    @property
    def ego(self) -> np.ndarray:
        """The current ego state row (`Ego` columns, world frame)."""
        return self._ego[-1].copy()

    @property
    def route(self):
        """The route path (the expert's `traffic.Path`) and the ego's arc length on it at t = 0."""
        return self._route, self._s0

    # ---- internals ----------------------------------------------------------------------------

    def _token(self, step: int) -> str:
        return f"{self.kind}-{self.seed:06d}-cl{step}"

    def _record(self, ego_state: np.ndarray) -> None:
        b, v = agent_boxes(self.setup)
        self._boxes.append(b)
        self._vel.append(v)
        self._ego.append(np.asarray(ego_state, np.float64).copy())
        keep = CURRENT_INDEX + 1
        if len(self._ego) > keep:  # only the history window is needed
            self._boxes, self._vel, self._ego = self._boxes[-keep:], self._vel[-keep:], self._ego[-keep:]

    def _advance_traffic(self) -> None:
        ego = self._ego[-1]
        h = ego[Ego.HEADING]
        u = np.array([np.cos(h), np.sin(h)])
        vel = (ego[Ego.VX] * u)[None]
        box = ego_box(ego[None])
        future = [np.concatenate([box[:, :2] + vel * t, box[:, 2:3]], axis=1) for t in (0.5, 1.0)]
        ego_discs = box_discs(box, vel, future)
        traffic_step(self.setup, self.t, ego_discs, box, vel, static=self._static)

    def _ego_next(self, state: np.ndarray) -> None:
        self.t += 1
        self._closed += 1
        self._record(state)

    def _route_s(self, state: np.ndarray) -> float:
        return float(self._route.project(state[None, :2])[0])

    def _check(self, info: dict) -> None:
        ego = self._ego[-1]
        corners = box_corners(ego_box(ego[None]))[0]
        m = self.setup.map
        if not shapely.contains_xy(m.drivable, corners[:, 0], corners[:, 1]).all():
            info["off_road"] = True
        boxes = self._boxes[-1]
        live = np.isfinite(boxes[:, 0])
        if live.any():
            polys = shapely.polygons(box_corners(boxes[live]))
            hit = shapely.intersects(shapely.Polygon(corners), polys)
            if hit.any():
                idx = int(np.nonzero(live)[0][np.argmax(hit)])
                info.update(collision=True, collided_agent=idx + 1,
                            collision_type=AgentType(int(self.setup.agent_types()[idx])).name)
        s_front = self._route_s(ego) + FRONT_M
        lights = self.setup.lights[:, min(self.t, self.setup.lights.shape[1] - 1)]
        for s_stop, light in self.setup.expert.stops:
            if self._front_prev < s_stop <= s_front and lights[light] == LightState.RED:
                info["red_light"] = True
        self._front_prev = max(self._front_prev, s_front)


def _shifted(setup: Setup, start: int) -> Setup:
    """A view of the setup whose light schedule starts at `start` (for `cut_records`)."""
    lights = setup.lights[:, start: start + NUM_STEPS]
    if lights.shape[1] < NUM_STEPS:
        pad = np.repeat(lights[:, -1:] if lights.shape[1] else np.zeros((len(setup.lights), 1), np.int8),
                        NUM_STEPS - lights.shape[1], axis=1)
        lights = np.concatenate([lights, pad], axis=1)
    return Setup(setup.kind, setup.seed, setup.map, setup.route, setup.expert, setup.vehicles,
                 setup.pedestrians, setup.statics, setup.static_types, lights.astype(np.int8), setup.meta)


def _command(route, s: float, v: float) -> int:
    from gfexp.world.episode import driving_command

    return driving_command(route, s, v)
