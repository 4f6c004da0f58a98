"""Shared vehicle model and trajectory tracker: NAVSIM's batch kinematic bicycle + LQR tracker.

Both the PDM scorer (eval/pdm.py) and the world's expert and closed loop drive the ego through this
module, so a planner's poses turn into driven states the same way everywhere. All functions are
batched over N trajectories (numpy, no Python loop over N); state rows use the `Ego` columns
(rear-axle reference point, world frame).

Notation (dims defined once):
    N  trajectories in the batch        S  simulated 10 Hz steps (40 for 4 s)
    T  planner poses (8 at 0.5 s)       H  tracker horizon (10 steps)
    M  = S displacements of the reference (the velocity / curvature fits have M unknowns)

Pipeline, as NAVSIM's `PDMSimulator` [docs/reference.md §3.1]:
    interpolate_plan   ego-frame plan -> world-frame 10 Hz reference poses [N, S+1, 3]
    LQRTracker.track   per step: one-step LQR commands (accel, steering rate) -> propagate
    propagate          kinematic bicycle with first-order actuator lags
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg import solveh_banded

from gfexp.data.contract import POSE_INTERVAL_S, SIM_DT_S
from gfexp.data.records import EGO_STATE_DIM, PACIFICA, Ego, VehicleParams, wrap_angle
from gfexp.errors import UserError

ACCEL_TIME_CONSTANT = 0.2  # s, first-order lag on longitudinal acceleration (NAVSIM)
STEER_TIME_CONSTANT = 0.05  # s, first-order lag on the steering angle (NAVSIM)
INITIAL_CURVATURE_PENALTY = 1e-10  # keeps the curvature fit well posed at zero speed (NAVSIM)
MIN_STEER_SPEED = 0.1  # m/s: below this `states_from_poses` reports zero steering (yaw/v is noise)


# ---- vehicle model -------------------------------------------------------------------------------


def propagate(
    states: np.ndarray,
    accel_cmd: np.ndarray,
    steer_rate_cmd: np.ndarray,
    dt: float = SIM_DT_S,
    vehicle: VehicleParams = PACIFICA,
    *,
    accel_tau: float = ACCEL_TIME_CONSTANT,
    steer_tau: float = STEER_TIME_CONSTANT,
) -> np.ndarray:
    """One explicit-Euler step of the kinematic bicycle (rear-axle reference), as NAVSIM.

    The commands pass through first-order lags: a' = a + dt/(dt+tau_a) (a_cmd - a) and
    delta' = delta + dt/(dt+tau_d) (delta + dt * rate_cmd - delta). Pose and heading integrate with
    the *current* speed and steering angle; speed with the lagged acceleration.

    Args:
        states: [N, 9] Ego rows.
        accel_cmd: [N] commanded longitudinal acceleration, m/s^2.
        steer_rate_cmd: [N] commanded steering rate, rad/s.
        dt: step, s.
        vehicle: wheel base and steering limit.

    Returns:
        [N, 9] next states. VY and AY are 0 (the kinematic model has no slip, NAVSIM keeps no lateral
        acceleration either; its centripetal part is VX * YAW_RATE).
    """
    x = states
    v, h, steer = x[:, Ego.VX], x[:, Ego.HEADING], x[:, Ego.STEER]
    accel = x[:, Ego.AX] + dt / (dt + accel_tau) * (accel_cmd - x[:, Ego.AX])
    steer_rate = (dt / (dt + steer_tau)) * steer_rate_cmd  # lagged (delta' - delta) / dt
    out = np.zeros_like(x)
    out[:, Ego.X] = x[:, Ego.X] + v * np.cos(h) * dt
    out[:, Ego.Y] = x[:, Ego.Y] + v * np.sin(h) * dt
    out[:, Ego.HEADING] = wrap_angle(h + v * np.tan(steer) / vehicle.wheel_base * dt)
    out[:, Ego.VX] = v + accel * dt
    out[:, Ego.AX] = accel
    out[:, Ego.STEER] = np.clip(steer + steer_rate * dt, -vehicle.max_steer, vehicle.max_steer)
    out[:, Ego.YAW_RATE] = out[:, Ego.VX] * np.tan(out[:, Ego.STEER]) / vehicle.wheel_base
    return out


# ---- reference profiles (NAVSIM batch_lqr_utils) -----------------------------------------------


def _integrator(m: int, dt: float) -> np.ndarray:
    """[M, M] L with profile = L @ [initial value, derivative_0 .. derivative_{M-2}]."""
    lower = np.tri(m) * dt
    lower[:, 0] = 1.0
    return lower


@lru_cache(maxsize=32)
def _velocity_fit_matrix(m: int, dt: float, jerk_penalty: float) -> np.ndarray:
    """[M, M] G with fitted velocity profile v = G @ p, p_k = displacement_k . heading_k.

    NAVSIM fits (v0, a_0..a_{M-2}) to xy displacements d_k ~ dt v_k u_k (u_k the unit heading)
    with a jerk penalty on a_{j+1} - a_j. Because |u_k| = 1, the normal matrix dt^2 L^T L + lambda
    R^T R does not depend on the poses, so the batched pinv of NAVSIM collapses to one constant
    matrix and the fit is a single matmul.
    """
    lower = _integrator(m, dt)
    diff = np.zeros((max(m - 2, 0), m))  # jerk rows: a_{j+1} - a_j over unknowns 1..M-1
    if m > 2:
        diff[:, 1:-1] -= np.eye(m - 2)
        diff[:, 2:] += np.eye(m - 2)
    normal = dt**2 * lower.T @ lower + jerk_penalty * diff.T @ diff
    return lower @ np.linalg.solve(normal, dt * lower.T)


def reference_profiles(
    poses: np.ndarray, dt: float, jerk_penalty: float, curvature_rate_penalty: float
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares velocity and curvature profiles of a pose sequence, as NAVSIM.

    Args:
        poses: [N, M+1, 3] reference poses at `dt`.

    Returns:
        (velocity [N, M], curvature [N, M]): values at the start of each displacement.
    """
    m = poses.shape[1] - 1
    d_xy = np.diff(poses[..., :2], axis=1)  # [N, M, 2]
    d_h = wrap_angle(np.diff(poses[..., 2], axis=1))  # [N, M]
    h = poses[:, :-1, 2]
    p = d_xy[..., 0] * np.cos(h) + d_xy[..., 1] * np.sin(h)
    velocity = p @ _velocity_fit_matrix(m, dt, jerk_penalty).T
    # Curvature fit: d_h_k ~ dt v_k kappa_k with kappa = L @ (kappa_0, kappa_rate_0..) and a ridge
    # on (kappa_0, rates). In the kappa variables the same problem is tridiagonal (a rate is a
    # difference of neighbours over dt), so it is solved exactly in O(M) instead of by NAVSIM's
    # batched [M, M] pinv.
    w = dt * velocity
    smooth = curvature_rate_penalty / dt**2
    diag = w**2 + 2 * smooth
    diag[:, 0] -= smooth  # the end rows have one neighbour
    diag[:, -1] -= smooth
    diag[:, 0] += INITIAL_CURVATURE_PENALTY
    return velocity, _solve_tridiagonal(diag, -smooth, w * d_h)


def _solve_tridiagonal(diag: np.ndarray, off: float, rhs: np.ndarray) -> np.ndarray:
    """Solve [N, M] SPD tridiagonal systems with a constant off-diagonal, as one banded system."""
    n, m = diag.shape
    bands = np.empty((2, n * m))  # upper form: bands[0, j] = A[j - 1, j]
    bands[0], bands[1] = off, diag.ravel()
    bands[0, ::m] = 0.0  # no coupling between consecutive trajectories
    return solveh_banded(bands, rhs.ravel(), check_finite=False).reshape(n, m)


# ---- tracker ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LQRTracker:
    """NAVSIM's BatchLQRTracker: decoupled one-step LQR on speed and on lateral error.

    Defaults are NAVSIM's tracker parameters [docs/reference.md §3.1]. Longitudinal: hold one
    acceleration over the horizon so v_H = v_0 + H dt a; minimise q (v_H - v_ref)^2 + r a^2.
    Lateral: state (lateral error e, heading error psi, steering delta) linearised along the reference,
        e' = e + v dt psi,  psi' = psi + v dt delta / L - v kappa dt,  delta' = delta + dt u,
    rolled out H steps with a constant steering rate u; minimise x_H^T Q x_H + r u^2. Near
    standstill (reference and current speed <= stopping_velocity) a P controller brakes instead.
    """

    q_longitudinal: float = 10.0
    r_longitudinal: float = 1.0
    q_lateral: tuple[float, float, float] = (1.0, 10.0, 0.0)
    r_lateral: float = 1.0
    horizon: int = 10  # steps
    dt: float = SIM_DT_S
    jerk_penalty: float = 1e-4
    curvature_rate_penalty: float = 1e-2
    stopping_gain: float = 0.5
    stopping_velocity: float = 0.2  # m/s
    vehicle: VehicleParams = PACIFICA

    def track(self, initial: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Closed-loop tracking of a 10 Hz reference from `initial`.

        Args:
            initial: [N, 9] Ego rows at t = 0.
            reference: [N, S+1, 3] world-frame (x, y, heading) at dt spacing; reference[:, 0] is the
                pose at t = 0.

        Returns:
            [N, S+1, 9] states, index 0 being `initial`.
        """
        initial = _check(initial, (EGO_STATE_DIM,), "initial")
        reference = _check(reference, (None, 3), "reference")
        if reference.shape[1] < 2 or len(reference) != len(initial):
            raise UserError("reference must be [N, S+1 >= 2, 3] with the N of initial",
                            key="reference", value=reference.shape)
        n, m = len(initial), reference.shape[1] - 1
        if n == 0:
            return np.empty((0, m + 1, EGO_STATE_DIM))
        velocity, curvature = reference_profiles(reference, self.dt, self.jerk_penalty,
                                                 self.curvature_rate_penalty)
        steps = np.arange(m)
        ref_velocity = velocity[:, np.minimum(steps + self.horizon, m - 1)]  # [N, S] at the lookahead
        # NAVSIM pads the curvature window past the end with the last value.
        window = curvature[:, np.minimum(steps[:, None] + np.arange(self.horizon), m - 1)]  # [N, S, H]
        states = np.empty((n, m + 1, EGO_STATE_DIM))
        states[:, 0] = initial
        for k in range(m):
            accel, steer_rate = self.commands(states[:, k], reference[:, k], ref_velocity[:, k], window[:, k])
            states[:, k + 1] = propagate(states[:, k], accel, steer_rate, self.dt, self.vehicle)
        return states

    def commands(self, state: np.ndarray, ref_pose: np.ndarray, ref_velocity: np.ndarray,
                 curvature: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Acceleration and steering-rate commands [N] for one step.

        Args:
            state: [N, 9] current states.
            ref_pose: [N, 3] reference pose at the current time.
            ref_velocity: [N] reference speed at the end of the horizon.
            curvature: [N, H] reference curvature over the horizon.
        """
        v0 = state[:, Ego.VX]
        b_lon = self.horizon * self.dt
        accel = -b_lon * self.q_longitudinal * (v0 - ref_velocity) / (
            b_lon * self.q_longitudinal * b_lon + self.r_longitudinal)
        steer_rate = self._lateral(state, ref_pose, v0, accel, curvature)
        stop = (ref_velocity <= self.stopping_velocity) & (v0 <= self.stopping_velocity)
        accel = np.where(stop, -self.stopping_gain * (v0 - ref_velocity), accel)
        return accel, np.where(stop, 0.0, steer_rate)

    def _lateral(self, state, ref_pose, v0, accel, curvature) -> np.ndarray:
        """Closed form of NAVSIM's H-step product of the lateral A, B, g matrices (same result)."""
        dt, wb, q = self.dt, self.vehicle.wheel_base, self.q_lateral
        c, s = np.cos(ref_pose[:, 2]), np.sin(ref_pose[:, 2])
        e0 = (state[:, Ego.Y] - ref_pose[:, 1]) * c - (state[:, Ego.X] - ref_pose[:, 0]) * s
        psi0 = wrap_angle(state[:, Ego.HEADING] - ref_pose[:, 2])
        delta0 = state[:, Ego.STEER]
        t = _horizon_times(self.horizon, dt)  # [H] j dt
        ds = (v0 * dt)[:, None] + np.multiply.outer(accel * dt, t)  # [N, H] v_j dt
        # psi_{k+1} = psi_k + ds_k (delta_k / L - kappa_k), delta_k = delta0 + k dt u; split into
        # the zero-input part and d/du, then e_H = e0 + sum_k ds_k psi_k.
        inc_free = ds * (delta0[:, None] / wb - curvature)
        inc_u = ds * (t / wb)
        cum_free, cum_u = inc_free.cumsum(1), inc_u.cumsum(1)
        e_free = e0 + psi0 * ds.sum(1) + (ds * (cum_free - inc_free)).sum(1)
        e_u = (ds * (cum_u - inc_u)).sum(1)
        psi_free, psi_u = wrap_angle(psi0 + cum_free[:, -1]), cum_u[:, -1]
        d_free, d_u = wrap_angle(delta0), self.horizon * dt
        num = q[0] * e_u * e_free + q[1] * psi_u * psi_free + q[2] * d_u * d_free
        den = q[0] * e_u**2 + q[1] * psi_u**2 + (q[2] * d_u**2 + self.r_lateral)
        return -num / den


@lru_cache(maxsize=8)
def _horizon_times(horizon: int, dt: float) -> np.ndarray:
    return np.arange(horizon) * dt


# ---- plans and logs -----------------------------------------------------------------------------


def interpolate_plan(initial: np.ndarray, plan_ego: np.ndarray, pose_dt: float = POSE_INTERVAL_S,
                     dt: float = SIM_DT_S) -> np.ndarray:
    """A planner's ego-frame poses as a world-frame reference at `dt`, as NAVSIM's InterpolatedTrajectory.

    Args:
        initial: [N, 9] Ego rows; the plan is in the frame of initial[:, :3].
        plan_ego: [N, T, 3] poses at pose_dt, 2 pose_dt, ... (the t = 0 pose is not in the plan).

    Returns:
        [N, T * pose_dt/dt + 1, 3] world poses, index 0 the initial pose; linear in x, y and in
        the unwrapped heading, so the plan poses are hit exactly every pose_dt/dt steps.
    """
    initial = _check(initial, (EGO_STATE_DIM,), "initial")
    plan_ego = _check(plan_ego, (None, 3), "plan_ego")
    if len(plan_ego) != len(initial):
        raise UserError("plan_ego must have the N of initial", key="plan_ego", value=plan_ego.shape)
    x0, y0, h0 = (initial[:, None, i] for i in range(3))
    c, s = np.cos(h0), np.sin(h0)
    px, py = plan_ego[..., 0], plan_ego[..., 1]
    knots = np.stack([
        np.concatenate([x0, x0 + c * px - s * py], axis=1),
        np.concatenate([y0, y0 + s * px + c * py], axis=1),
        np.unwrap(np.concatenate([h0, h0 + plan_ego[..., 2]], axis=1), axis=1),
    ], axis=-1)  # [N, T+1, 3]
    per = round(pose_dt / dt)
    frac = np.arange(per) / per  # [per]
    seg = knots[:, :-1, None] + frac[None, None, :, None] * np.diff(knots, axis=1)[:, :, None]
    out = np.concatenate([seg.reshape(len(knots), per * plan_ego.shape[1], 3), knots[:, -1:]], axis=1)
    out[..., 2] = wrap_angle(out[..., 2])
    return out


def simulate_plan(initial: np.ndarray, plan_ego: np.ndarray, tracker: LQRTracker | None = None) -> np.ndarray:
    """Drive the planner's poses: interpolate to 10 Hz and track them (what the scorer calls).

    Args:
        initial: [N, 9] Ego rows at t = 0.
        plan_ego: [N, T, 3] ego-frame poses at 0.5 s (T = 8: 4 s).
        tracker: defaults to NAVSIM's `LQRTracker()`.

    Returns:
        [N, 5 T + 1, 9] simulated states ([N, 41, 9] for T = 8), index 0 being `initial`.
    """
    tracker = tracker or LQRTracker()
    return tracker.track(initial, interpolate_plan(initial, plan_ego, dt=tracker.dt))


def states_from_poses(poses: np.ndarray, dt: float = SIM_DT_S, vehicle: VehicleParams = PACIFICA) -> np.ndarray:
    """Full Ego rows from a smooth pose log, by central finite differences (one-sided at the ends).

    Args:
        poses: [N, S+1, 3] world (x, y, heading) at dt.

    Returns:
        [N, S+1, 9]: body-frame velocity and acceleration (world derivatives rotated into the
        body, so AY holds the centripetal part), yaw rate, and the bicycle steering angle
        atan(L yaw_rate / VX), 0 where |VX| < MIN_STEER_SPEED, clipped to the steering limit.
    """
    poses = _check(poses, (None, 3), "poses")
    if poses.shape[1] < 2:
        raise UserError("poses need at least 2 time steps", key="poses", value=poses.shape)
    heading = np.unwrap(poses[..., 2], axis=1)
    vel = np.gradient(poses[..., :2], dt, axis=1)
    acc = np.gradient(vel, dt, axis=1)
    c, s = np.cos(heading), np.sin(heading)
    out = np.zeros(poses.shape[:2] + (EGO_STATE_DIM,))
    out[..., :2] = poses[..., :2]
    out[..., Ego.HEADING] = wrap_angle(heading)
    out[..., Ego.VX] = c * vel[..., 0] + s * vel[..., 1]
    out[..., Ego.VY] = -s * vel[..., 0] + c * vel[..., 1]
    out[..., Ego.AX] = c * acc[..., 0] + s * acc[..., 1]
    out[..., Ego.AY] = -s * acc[..., 0] + c * acc[..., 1]
    out[..., Ego.YAW_RATE] = np.gradient(heading, dt, axis=1)
    vx = out[..., Ego.VX]
    moving = np.abs(vx) >= MIN_STEER_SPEED
    steer = np.arctan(vehicle.wheel_base * out[..., Ego.YAW_RATE] / np.where(moving, vx, 1.0))
    out[..., Ego.STEER] = np.where(moving, np.clip(steer, -vehicle.max_steer, vehicle.max_steer), 0.0)
    return out


def _check(array, tail: tuple, key: str) -> np.ndarray:
    """`array` as float64 of shape [N, (D,) *tail] (None in tail = any size), else UserError."""
    a = np.asarray(array, dtype=np.float64)
    ok = a.ndim == 1 + len(tail) and all(t is None or a.shape[1 + i] == t for i, t in enumerate(tail))
    if not ok:
        want = "[N, " + ", ".join("*" if t is None else str(t) for t in tail) + "]"
        raise UserError(f"expected shape {want}", key=key, value=a.shape)
    if not np.isfinite(a).all():
        raise UserError("contains NaN or inf", key=key)
    return a
