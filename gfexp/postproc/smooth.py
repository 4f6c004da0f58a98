"""A cvxpy trajectory smoother: the post-processor `smooth`.

For a planned trajectory p_1..p_T (T = 8 poses, 0.5 s apart, ego frame) it solves the QP

    minimise   sum_t ||q_t - p_t||^2  +  w_acc sum_t ||Δ² q_t||^2  +  w_jerk sum_t ||Δ³ q_t||^2
    subject to |q_t - p_t| <= max_deviation (per axis),   q_0 = (0, 0),   q_{-1} = -v_0 Δt

where the finite differences run over the ego's current position q_0 = 0 and a virtual previous
point from the current velocity v_0 (from the status feature), so the smoothed plan starts where the
car is and as fast as it moves. Headings are re-derived from the smoothed path where it moves (else
kept). The problem is built once with cvxpy Parameters (DPP), so each call only re-solves.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import torch

from gfexp.data.contract import NUM_FUTURE_POSES, POSE_INTERVAL_S
from gfexp.errors import UserError
from gfexp.postproc.base import PostProcessor
from gfexp.registry import POSTPROC


def _difference(order: int, n: int) -> np.ndarray:
    """Matrix of the order-th forward difference over n points, shape [n - order, n]."""
    d = np.eye(n)
    for _ in range(order):
        d = d[1:] - d[:-1]
    return d


@POSTPROC.register("smooth")
class TrajectorySmoother(PostProcessor):
    def __init__(self, *, w_acc: float = 4.0, w_jerk: float = 8.0, max_deviation: float = 1.0,
                 min_heading_step: float = 0.2, solver: str = "CLARABEL"):
        if min(w_acc, w_jerk) < 0 or max_deviation <= 0:
            raise UserError("weights must be >= 0 and max_deviation > 0", key="postproc.params",
                            value=dict(w_acc=w_acc, w_jerk=w_jerk, max_deviation=max_deviation))
        if solver not in cp.installed_solvers():
            raise UserError("solver not installed", key="postproc.params.solver", value=solver,
                            allowed=cp.installed_solvers())
        self.solver, self.min_heading_step = solver, min_heading_step
        t = NUM_FUTURE_POSES
        self._ref = cp.Parameter((t, 2))  # planned positions
        self._prev = cp.Parameter(2)  # virtual point one step before the ego: -v0 * dt
        self._q = cp.Variable((t, 2))
        path = cp.vstack([self._prev[None, :], np.zeros((1, 2)), self._q])  # [t + 2, 2]
        d2, d3 = _difference(2, t + 2), _difference(3, t + 2)
        cost = cp.sum_squares(self._q - self._ref) + w_acc * cp.sum_squares(d2 @ path) \
            + w_jerk * cp.sum_squares(d3 @ path)
        bounds = [cp.abs(self._q - self._ref) <= max_deviation]
        self._problem = cp.Problem(cp.Minimize(cost), bounds)
        assert self._problem.is_dcp(dpp=True)

    def smooth_one(self, poses: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """Smooth one plan [T, 3] given the ego velocity (vx, vy) in its frame."""
        self._ref.value = poses[:, :2]
        self._prev.value = -np.asarray(velocity, dtype=np.float64) * POSE_INTERVAL_S
        self._problem.solve(solver=self.solver)
        if self._q.value is None:  # solver failure: keep the plan rather than invent one
            return poses.copy()
        xy = self._q.value
        steps = np.diff(np.vstack([np.zeros((1, 2)), xy]), axis=0)
        moving = np.linalg.norm(steps, axis=1) > self.min_heading_step
        heading = np.where(moving, np.arctan2(steps[:, 1], steps[:, 0]), poses[:, 2])
        return np.c_[xy, heading]

    def __call__(self, trajectory: torch.Tensor, status: torch.Tensor) -> torch.Tensor:
        plans = trajectory.detach().cpu().double().numpy()
        vel = status[:, 4:6].detach().cpu().double().numpy()
        out = np.stack([self.smooth_one(p, v) for p, v in zip(plans, vel)])
        return torch.as_tensor(out, dtype=trajectory.dtype, device=trajectory.device)
