"""Comfort signals and bounds against constructed state sequences."""

import numpy as np
from scipy.signal import savgol_filter

from gfexp.eval.comfort import _sg, comfort, comfort_signals, history_comfort, two_frame_comfort
from gfexp.eval.config import ScorerConfig
from gfexp.data.records import CURRENT_INDEX
from tests.eval import scenes as S

CFG = ScorerConfig()


def test_savgol_matrix_equals_scipy():
    x = np.random.default_rng(0).normal(size=(3, 41))
    for window, poly, deriv in [(8, 2, 0), (15, 2, 1), (5, 3, 2)]:
        ref = savgol_filter(x, window, poly, deriv=deriv, delta=0.1, axis=-1, mode="interp")
        np.testing.assert_allclose(_sg(x, window, poly, deriv, 0.1), ref, atol=1e-9)


def test_constant_deceleration_signals_and_the_lon_accel_bound():
    gentle = S.ego_log_along_x(15.0, accel=-2.0)[None, CURRENT_INDEX:]  # still moving after 4 s
    sig = comfort_signals(gentle, CFG, at_center=False)
    np.testing.assert_allclose(sig.lon_accel[:, 2:-8], -2.0, atol=1e-6)  # the log ends one-sided
    np.testing.assert_allclose(sig.lon_jerk[:, 8:-10], 0.0, atol=1e-6)
    assert comfort(gentle, CFG).tolist() == [1.0]
    harsh = S.ego_log_along_x(25.0, accel=-4.5)[None, CURRENT_INDEX:]
    assert comfort(harsh, CFG).tolist() == [0.0]


def test_history_comfort_sees_the_past():
    log = S.ego_log_along_x(10.0)
    future = log[None, CURRENT_INDEX:]
    assert history_comfort(log[:CURRENT_INDEX], future, CFG).tolist() == [1.0]
    braked = S.ego_log_along_x(20.0, accel=-6.0)  # the past brakes at -6 m/s^2
    assert history_comfort(braked[:CURRENT_INDEX], future, CFG).tolist() == [0.0]


def test_two_frame_comfort_compares_the_overlap():
    log = S.ego_log_along_x(10.0)
    cur = log[None, CURRENT_INDEX:]
    prev = np.concatenate([log[None, CURRENT_INDEX - 5:], np.repeat(log[None, -1:], 5, 1)], axis=1)
    assert two_frame_comfort(cur, prev, CFG).tolist() == [1.0]  # same motion, shifted 0.5 s
    other = S.ego_log_along_x(10.0, accel=-3.0)[None, CURRENT_INDEX:]
    assert two_frame_comfort(other, prev, CFG).tolist() == [0.0]
