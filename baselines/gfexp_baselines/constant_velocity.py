"""`constant_velocity`: the ego's velocity, estimated by a Kalman filter over its past poses,
extrapolated for 4 s.

What it reads (documented because the record also holds the future): only the ego's own logged
past, `gfexp.eval.planners.ego_history(record, history_step)` — by default NAVSIM's four 2 Hz
history frames (t = -1.5, -1.0, -0.5, 0 s; rear-axle positions moved into the current ego frame),
the ego poses NAVSIM's `AgentInput` carries. Not the status vector, not the future, no agents.
(NAVSIM's own ConstantVelocityAgent reads only the current frame's velocity from the ego status
and drives straight ahead at that speed; filtering the past poses instead is the Kalman-filter
variant this baseline asks for, and reduces to it on a straight constant-speed history.)

Filter (`filterpy.kalman.KalmanFilter`): state (x, vx, y, vy) in the current ego frame, constant
velocity transition over dt = history_step x 0.1 s, process noise `Q_discrete_white_noise` (a
piecewise white-noise acceleration of variance `process_noise`), position measurements with
standard deviation `measurement_noise`. It starts from the first two frames (two-point
differencing: position of the second, velocity of the difference, and their covariance), then
predicts and updates on each later frame. The plan is the filter's own prediction at 0.5 s steps:
poses x_hat + v_hat t, heading along v_hat (0 below `min_heading_speed`). On an exactly straight,
constant-speed history every residual is zero, so the plan is exactly (v t, 0, 0).
"""

from __future__ import annotations

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from pydantic import Field

from gfexp.configbase import Strict, cite
from gfexp.data.contract import NUM_FUTURE_POSES, POSE_INTERVAL_S, SIM_DT_S
from gfexp.data.records import HISTORY_STEPS, STEPS_PER_POSE
from gfexp.eval.planners import BasePlanner, ego_history


class ConstantVelocityParams(Strict):
    # log steps (0.1 s) between measurements: 5 = NAVSIM's 2 Hz history frames (4 over 1.5 s),
    # 1 = every logged state (16)
    history_step: int = Field(STEPS_PER_POSE, ge=1, le=HISTORY_STEPS, json_schema_extra=cite(
        "NAVSIM: the agent input's 2 Hz history frames, 4 over 1.5 s"))
    process_noise: float = Field(1.0, gt=0, json_schema_extra=cite(
        "gfexp guess: variance of the white-noise acceleration, (m/s^2)^2 (filterpy Q_discrete_white_noise)"))
    measurement_noise: float = Field(0.1, gt=0, json_schema_extra=cite(
        "gfexp guess: std of a measured position, m"))
    min_heading_speed: float = Field(0.5, ge=0, json_schema_extra=cite(
        "gfexp guess: m/s below which the heading stays 0"))


def _transition(dt: float) -> np.ndarray:
    block = np.array([[1.0, dt], [0.0, 1.0]])
    return np.kron(np.eye(2), block)  # state order (x, vx, y, vy)


class ConstantVelocity(BasePlanner):
    Params = ConstantVelocityParams
    uses_records = True  # for the ego's past poses only (see the module docstring)

    def filter(self, positions: np.ndarray) -> KalmanFilter:
        """A Kalman filter run over past positions [K >= 2, 2] (oldest first, 0.1 s x step apart)."""
        p = self.params
        dt = p.history_step * SIM_DT_S
        r2 = p.measurement_noise ** 2
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.F = _transition(dt)
        kf.H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
        kf.R = np.eye(2) * r2
        kf.Q = Q_discrete_white_noise(dim=2, dt=dt, var=p.process_noise, block_size=2)
        v0 = (positions[1] - positions[0]) / dt  # two-point initialisation
        kf.x = np.array([[positions[1, 0]], [v0[0]], [positions[1, 1]], [v0[1]]])
        kf.P = np.kron(np.eye(2), np.array([[r2, r2 / dt], [r2 / dt, 2 * r2 / dt ** 2]]))
        for z in positions[2:]:
            kf.predict()
            kf.update(z)
        return kf

    def plan_one(self, positions: np.ndarray) -> np.ndarray:
        kf = self.filter(positions)
        kf.F = _transition(POSE_INTERVAL_S)
        kf.Q = Q_discrete_white_noise(dim=2, dt=POSE_INTERVAL_S, var=self.params.process_noise, block_size=2)
        x, vx, y, vy = kf.x[:, 0]
        heading = float(np.arctan2(vy, vx)) if np.hypot(vx, vy) >= self.params.min_heading_speed else 0.0
        out = np.empty((NUM_FUTURE_POSES, 3))
        for k in range(NUM_FUTURE_POSES):
            kf.predict()
            out[k] = (kf.x[0, 0], kf.x[2, 0], heading)
        return out

    def plan(self, features, records) -> np.ndarray:
        return np.stack([self.plan_one(ego_history(r, self.params.history_step)[:, :2]) for r in records])
