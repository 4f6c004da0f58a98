import numpy as np
import pytest
import torch

from gfexp.errors import UserError
from gfexp.postproc import build_postproc
from gfexp.postproc.smooth import TrajectorySmoother, _difference


def _plan(noise: float, seed: int = 0) -> np.ndarray:
    t = np.arange(1, 9) * 0.5
    rng = np.random.default_rng(seed)
    xy = np.c_[5.0 * t, np.zeros_like(t)] + rng.normal(scale=noise, size=(8, 2))
    return np.c_[xy, np.zeros(8)]


def test_difference_matrices():
    np.testing.assert_array_equal(_difference(2, 4), [[1, -2, 1, 0], [0, 1, -2, 1]])
    assert _difference(3, 10).shape == (7, 10)


def test_a_smooth_plan_at_the_current_speed_is_kept():
    sm = TrajectorySmoother()
    plan = _plan(0.0)
    out = sm.smooth_one(plan, np.array([5.0, 0.0]))
    np.testing.assert_allclose(out, plan, atol=1e-4)


def test_noise_is_reduced_within_the_deviation_bound():
    sm = TrajectorySmoother(max_deviation=0.5)
    clean, noisy = _plan(0.0), _plan(0.3, seed=1)
    out = sm.smooth_one(noisy, np.array([5.0, 0.0]))
    jerk = lambda p: np.abs(np.diff(np.vstack([[-2.5, 0], [0, 0], p[:, :2]]), 3, axis=0)).sum()
    assert jerk(out) < 0.5 * jerk(noisy)
    assert np.abs(out[:, :2] - noisy[:, :2]).max() <= 0.5 + 1e-6
    assert np.abs(out[:, :2] - clean[:, :2]).mean() < np.abs(noisy[:, :2] - clean[:, :2]).mean()


def test_registered_and_batched_call():
    sm = build_postproc("smooth", {"w_jerk": 2.0})
    plans = torch.tensor(np.stack([_plan(0.2, s) for s in range(3)]), dtype=torch.float32)
    status = torch.zeros(3, 8)
    status[:, 4] = 5.0
    out = sm(plans, status)
    assert out.shape == (3, 8, 3) and out.dtype == torch.float32
    assert build_postproc(None) is None


def test_bad_name_and_params_name_the_key():
    with pytest.raises(UserError, match="eval.postproc"):
        build_postproc("sharpen")
    with pytest.raises(UserError, match="postproc.params"):
        build_postproc("smooth", {"max_deviation": -1})
    with pytest.raises(UserError, match="postproc.params"):
        build_postproc("smooth", {"strength": 3})
