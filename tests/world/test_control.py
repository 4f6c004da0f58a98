"""Vehicle model and LQR tracker: tracking accuracy, actuator lags, batching, interpolation, fits."""

import numpy as np
import pytest

from gfexp.data.records import EGO_STATE_DIM, PACIFICA, Ego, wrap_angle
from gfexp.errors import UserError
from gfexp.world.control import (
    LQRTracker,
    interpolate_plan,
    propagate,
    reference_profiles,
    simulate_plan,
    states_from_poses,
)

DT = 0.1
T41 = np.arange(41) * DT


def _state(**cols) -> np.ndarray:
    s = np.zeros((1, EGO_STATE_DIM))
    for name, value in cols.items():
        s[0, Ego[name]] = value
    return s


def _arc(radius: float, speed: float, t: np.ndarray) -> np.ndarray:
    """[1, len(t), 3] poses on a left circle through the origin, heading +x at t = 0."""
    w = speed / radius
    return np.stack([radius * np.sin(w * t), radius * (1 - np.cos(w * t)), w * t], -1)[None]


def _lateral_error(states: np.ndarray, ref: np.ndarray) -> np.ndarray:
    d = states[..., :2] - ref[..., :2]
    return -d[..., 0] * np.sin(ref[..., 2]) + d[..., 1] * np.cos(ref[..., 2])


def _random_plans(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    init = np.zeros((n, EGO_STATE_DIM))
    init[:, :3] = rng.normal(size=(n, 3)) * [20, 20, 2]
    init[:, Ego.VX] = rng.uniform(0, 12, n)
    init[:, Ego.STEER] = rng.uniform(-0.05, 0.05, n)
    s = rng.uniform(0, 12, (n, 1)) * np.arange(1, 9) * 0.5  # arc length of each pose
    k = rng.uniform(-0.08, 0.08, (n, 1))
    plan = np.stack([s * np.cos(k * s / 2), s * np.sin(k * s / 2), k * s], -1)
    return init, plan


def test_straight_reference_is_tracked_after_settling():
    ref = np.stack([10 * T41, 0 * T41, 0 * T41], -1)[None]
    states = LQRTracker().track(_state(VX=10.0, Y=0.2), ref)  # starts 0.2 m to the left
    err = np.linalg.norm(states[0, :, :2] - ref[0, :, :2], axis=-1)
    assert err[0] == pytest.approx(0.2)
    assert err[20:].max() < 0.1
    assert err[-1] < 0.05
    np.testing.assert_allclose(states[0, :, Ego.VX], 10.0, atol=1e-6)


def test_constant_curvature_arc_has_small_lateral_error():
    radius, speed = 30.0, 8.0
    ref = _arc(radius, speed, T41)
    init = _state(VX=speed, STEER=np.arctan(PACIFICA.wheel_base / radius), YAW_RATE=speed / radius)
    states = LQRTracker().track(init, ref)
    assert np.abs(_lateral_error(states, ref)).max() < 0.2
    np.testing.assert_allclose(states[0, -1, Ego.HEADING], ref[0, -1, 2], atol=0.02)
    np.testing.assert_allclose(states[0, 10:, Ego.STEER], np.arctan(PACIFICA.wheel_base / radius), atol=0.01)


def test_stationary_reference_from_rest_stays_put():
    ref = np.zeros((1, 41, 3))
    ref[..., :2] = [5.0, -3.0]
    ref[..., 2] = 0.7
    init = _state(X=5.0, Y=-3.0, HEADING=0.7)
    states = LQRTracker().track(init, ref)
    assert np.abs(states[0, :, :2] - [5.0, -3.0]).max() < 0.05
    assert np.abs(states[0, :, Ego.VX]).max() < 0.05


def test_accelerates_from_rest_to_reference_speed():
    ref = np.stack([5 * T41, 0 * T41, 0 * T41], -1)[None]
    states = LQRTracker().track(_state(), ref)
    assert states[0, -1, Ego.VX] == pytest.approx(5.0, abs=0.3)
    assert np.all(np.diff(states[0, :, Ego.X]) >= -1e-9)  # never rolls back


def test_acceleration_lag_time_constant():
    dt, tau = 0.001, 0.2
    s = _state()
    for _ in range(round(tau / dt)):
        s = propagate(s, np.ones(1), np.zeros(1), dt)
    assert s[0, Ego.AX] == pytest.approx(1 - np.exp(-1), abs=0.01)  # 63% of the step after one tau
    # the discrete NAVSIM form at 10 Hz: a_1 = dt / (dt + tau)
    assert propagate(_state(), np.ones(1), np.zeros(1), 0.1)[0, Ego.AX] == pytest.approx(1 / 3)


def test_steering_lag_time_constant():
    dt, tau, target = 0.0005, 0.05, 0.3
    s = _state()
    for _ in range(round(tau / dt)):
        rate = (target - s[:, Ego.STEER]) / dt  # ideal angle = target: a step input
        s = propagate(s, np.zeros(1), rate, dt)
    assert s[0, Ego.STEER] == pytest.approx(target * (1 - np.exp(-1)), abs=0.005)


def test_bicycle_kinematics_of_one_step():
    s = _state(X=1.0, Y=2.0, HEADING=0.5, VX=4.0, STEER=0.2, AX=1.0)
    out = propagate(s, np.ones(1), np.zeros(1), 0.1)[0]
    assert out[Ego.X] == pytest.approx(1.0 + 0.4 * np.cos(0.5))
    assert out[Ego.Y] == pytest.approx(2.0 + 0.4 * np.sin(0.5))
    assert out[Ego.HEADING] == pytest.approx(0.5 + 0.4 * np.tan(0.2) / PACIFICA.wheel_base)
    assert out[Ego.VX] == pytest.approx(4.1)
    assert out[Ego.YAW_RATE] == pytest.approx(4.1 * np.tan(0.2) / PACIFICA.wheel_base)


def test_max_steer_is_respected():
    s = np.repeat(_state(VX=5.0), 2, axis=0)
    for _ in range(30):
        s = propagate(s, np.zeros(2), np.array([50.0, -50.0]))
    np.testing.assert_allclose(s[:, Ego.STEER], [np.pi / 3, -np.pi / 3])
    # a plan turning far tighter than the car can
    plan = np.stack([np.zeros(8), np.zeros(8), np.arange(1, 9) * 0.8], -1)[None]
    states = simulate_plan(_state(VX=3.0), plan)
    assert np.abs(states[..., Ego.STEER]).max() <= np.pi / 3 + 1e-12


def test_batched_equals_one_by_one():
    init, plan = _random_plans(6)
    batched = simulate_plan(init, plan)
    assert batched.shape == (6, 41, EGO_STATE_DIM)
    for i in range(6):
        np.testing.assert_allclose(batched[i], simulate_plan(init[i:i + 1], plan[i:i + 1])[0], atol=1e-12)
    assert simulate_plan(np.zeros((0, EGO_STATE_DIM)), np.zeros((0, 8, 3))).shape == (0, 41, EGO_STATE_DIM)


def test_interpolate_plan_hits_plan_poses_and_unwraps_heading():
    init, plan = _random_plans(4, seed=1)
    init[0, Ego.HEADING] = np.pi - 0.05  # the plan turns left across +-pi
    plan[0, :, 2] = np.arange(1, 9) * 0.1
    ref = interpolate_plan(init, plan)
    assert ref.shape == (4, 41, 3)
    np.testing.assert_allclose(ref[:, 0], init[:, :3])
    c, s = np.cos(init[:, 2:3]), np.sin(init[:, 2:3])
    world_x = init[:, :1] + c * plan[..., 0] - s * plan[..., 1]
    world_y = init[:, 1:2] + s * plan[..., 0] + c * plan[..., 1]
    np.testing.assert_allclose(ref[:, 5::5, 0], world_x, atol=1e-9)
    np.testing.assert_allclose(ref[:, 5::5, 1], world_y, atol=1e-9)
    np.testing.assert_allclose(wrap_angle(ref[:, 5::5, 2] - init[:, 2:3] - plan[..., 2]), 0, atol=1e-9)
    steps = np.diff(np.unwrap(ref[0, :, 2]))
    np.testing.assert_allclose(steps, steps[0], atol=1e-9)  # 0.02 rad per step, no flip at pi
    assert steps[0] == pytest.approx(0.02)


def test_velocity_and_curvature_fits_match_the_dense_least_squares():
    rng = np.random.default_rng(3)
    poses = np.cumsum(rng.normal(size=(3, 13, 3)) * [0.6, 0.6, 0.03], axis=1)
    velocity, curvature = reference_profiles(poses, DT, 1e-4, 1e-2)
    m = 12
    lower = np.tri(m) * DT
    lower[:, 0] = 1
    for b in range(3):  # NAVSIM's formulation: unknowns (v0, a..) and (kappa0, kappa_rate..)
        d, h = np.diff(poses[b], axis=0), poses[b, :-1, 2]
        u = np.stack([np.cos(h), np.sin(h)], -1)
        a_mat = (DT * u[:, :, None] * lower[:, None, :]).reshape(2 * m, m)
        jerk = np.diff(np.eye(m)[1:], axis=0)
        x = np.linalg.solve(a_mat.T @ a_mat + 1e-4 * jerk.T @ jerk, a_mat.T @ d[:, :2].reshape(-1))
        np.testing.assert_allclose(velocity[b], lower @ x, atol=1e-8)
        c_mat = DT * velocity[b][:, None] * lower
        q = np.diag([1e-10] + [1e-2] * (m - 1))
        y = np.linalg.solve(c_mat.T @ c_mat + q, c_mat.T @ wrap_angle(d[:, 2]))
        np.testing.assert_allclose(curvature[b], lower @ y, rtol=1e-6, atol=1e-8)


def test_lateral_command_matches_navsim_matrix_rollout():
    tracker = LQRTracker()
    rng = np.random.default_rng(4)
    n, hor, dt, wb = 5, tracker.horizon, tracker.dt, PACIFICA.wheel_base
    state = np.zeros((n, EGO_STATE_DIM))
    state[:, :3] = rng.normal(size=(n, 3)) * [0.5, 0.5, 0.1]
    state[:, Ego.VX] = rng.uniform(1, 10, n)
    state[:, Ego.STEER] = rng.uniform(-0.1, 0.1, n)
    ref_pose, ref_v, curv = np.zeros((n, 3)), rng.uniform(1, 10, n), rng.uniform(-0.05, 0.05, (n, hor))
    accel, rate = tracker.commands(state, ref_pose, ref_v, curv)
    for i in range(n):  # product of the per-step affine systems, as NAVSIM builds it
        a_m, b_m, g = np.eye(3), np.zeros(3), np.zeros(3)
        for k in range(hor):
            v = state[i, Ego.VX] + accel[i] * dt * k
            step = np.eye(3)
            step[0, 1], step[1, 2] = v * dt, v * dt / wb
            a_m, b_m = step @ a_m, step @ b_m + [0, 0, dt]
            g = step @ g + [0, -v * curv[i, k] * dt, 0]
        x0 = np.array([state[i, Ego.Y], state[i, Ego.HEADING], state[i, Ego.STEER]])
        err = a_m @ x0 + g
        q = np.diag(tracker.q_lateral)
        expected = -(b_m @ q @ err) / (b_m @ q @ b_m + tracker.r_lateral)
        assert rate[i] == pytest.approx(expected, rel=1e-9)


def test_states_from_poses_on_an_arc():
    radius, speed = 20.0, 6.0
    states = states_from_poses(_arc(radius, speed, T41))
    inner = states[0, 1:-1]
    np.testing.assert_allclose(inner[:, Ego.VX], speed, rtol=1e-3)
    np.testing.assert_allclose(inner[:, Ego.VY], 0, atol=1e-9)
    np.testing.assert_allclose(inner[:, Ego.YAW_RATE], speed / radius, rtol=1e-9)
    np.testing.assert_allclose(inner[2:-2, Ego.AY], speed**2 / radius, rtol=1e-2)
    np.testing.assert_allclose(inner[:, Ego.STEER], np.arctan(PACIFICA.wheel_base / radius), rtol=1e-3)


def test_states_from_poses_recovers_simulated_speed_and_steering():
    init, plan = _random_plans(5, seed=2)
    sim = simulate_plan(init, plan)
    rebuilt = states_from_poses(sim[..., :3])
    # central differences of explicit-Euler poses sit half a step off: |error| <= |a| dt / 2 + eps
    tol = 0.5 * DT * np.abs(sim[:, 1:-1, Ego.AX]).max() + 0.02
    assert np.abs(rebuilt[:, 1:-1, Ego.VX] - sim[:, 1:-1, Ego.VX]).max() < tol
    moving = sim[:, 1:-1, Ego.VX] > 2.0
    assert np.abs(rebuilt[:, 1:-1, Ego.STEER] - sim[:, 1:-1, Ego.STEER])[moving].max() < 0.03


def test_states_from_poses_at_rest_has_no_steering():
    poses = np.zeros((2, 11, 3))
    poses[1, :, 2] = np.linspace(0, 0.01, 11)  # heading jitter without motion
    states = states_from_poses(poses)
    np.testing.assert_allclose(states[..., Ego.STEER], 0)
    np.testing.assert_allclose(states[..., Ego.VX], 0)


def test_bad_shapes_raise_user_errors():
    init, plan = _random_plans(2)
    with pytest.raises(UserError, match="plan_ego"):
        simulate_plan(init, plan[..., :2])
    with pytest.raises(UserError, match="plan_ego"):
        simulate_plan(init, plan[:1])
    with pytest.raises(UserError, match="initial"):
        LQRTracker().track(init[:, :3], interpolate_plan(init, plan))
    plan[0, 0, 0] = np.nan
    with pytest.raises(UserError, match="NaN"):
        simulate_plan(init, plan)
