"""Comfort sub-metrics: C (NAVSIM v1.1), HC (history comfort) and EC (two-frame extended comfort).

Signals follow NAVSIM's `pdm_comfort_metrics.py`: accelerations are the states' body-frame values
smoothed by a Savitzky-Golay filter (window 8, order 2); jerks are S-G first derivatives (window 15,
order 2) of the acceleration magnitude and of the longitudinal acceleration; yaw rate and yaw
acceleration are S-G first / second derivatives (window 5, order 2 / 3) of the unwrapped heading.
v1.1 takes accelerations at the rear axle, v2 at the box centre (`at_center=True`):
a_x,c = a_x - r psi_dot^2, a_y,c = a_y + r psi_ddot, r = rear axle to centre.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.signal import savgol_filter

from gfexp.data.records import PACIFICA, Ego
from gfexp.eval.config import ScorerConfig


@dataclass
class ComfortSignals:
    """Per-step signals, each [N, T]."""

    lon_accel: np.ndarray
    lat_accel: np.ndarray
    accel: np.ndarray  # magnitude
    jerk: np.ndarray  # derivative of the acceleration magnitude
    lon_jerk: np.ndarray
    yaw_rate: np.ndarray
    yaw_accel: np.ndarray


@lru_cache(maxsize=64)
def _sg_matrix(length: int, window: int, poly: int, deriv: int, dt: float) -> np.ndarray:
    """[T, T] linear operator equal to scipy's `savgol_filter(..., mode="interp")` on length-T series.

    The filter is linear, so filtering the identity once gives its matrix; applying it is one
    matmul per signal instead of scipy's per-call edge polynomial fits.
    """
    window = min(window, length)
    if window <= poly:  # too short to fit: finite differences
        m = np.eye(length)
        for _ in range(deriv):
            m = np.gradient(m, dt, axis=0)
        return m
    return savgol_filter(np.eye(length), window, poly, deriv=deriv, delta=dt, axis=0, mode="interp")


def _sg(x: np.ndarray, window: int, poly: int, deriv: int, dt: float) -> np.ndarray:
    """Savitzky-Golay along the last axis of x [N, T]."""
    return x @ _sg_matrix(x.shape[-1], window, poly, deriv, float(dt)).T


def comfort_signals(states: np.ndarray, cfg: ScorerConfig, *, at_center: bool) -> ComfortSignals:
    """Signals of state sequences [N, T, 9] sampled every `cfg.dt`."""
    dt = cfg.dt
    yaw = np.unwrap(states[..., Ego.HEADING], axis=-1)
    yaw_rate = _sg(yaw, cfg.yaw_window, 2, 1, dt)
    yaw_accel = _sg(yaw, cfg.yaw_window, 3, 2, dt)
    ax, ay = states[..., Ego.AX], states[..., Ego.AY]
    if at_center:
        r = PACIFICA.rear_axle_to_center
        ax = ax - r * yaw_rate**2
        ay = ay + r * yaw_accel
    lon = _sg(ax, cfg.accel_window, cfg.accel_poly, 0, dt)
    lat = _sg(ay, cfg.accel_window, cfg.accel_poly, 0, dt)
    mag = np.hypot(ax, ay)
    return ComfortSignals(
        lon_accel=lon, lat_accel=lat, accel=mag,
        jerk=_sg(mag, cfg.jerk_window, cfg.jerk_poly, 1, dt),
        lon_jerk=_sg(ax, cfg.jerk_window, cfg.jerk_poly, 1, dt),
        yaw_rate=yaw_rate, yaw_accel=yaw_accel,
    )


def within_bounds(sig: ComfortSignals, cfg: ScorerConfig) -> np.ndarray:
    """[N] bool: all six comfort bounds hold at every step."""
    ok = (sig.lon_accel > cfg.min_lon_accel) & (sig.lon_accel < cfg.max_lon_accel)
    ok &= np.abs(sig.lat_accel) < cfg.max_abs_lat_accel
    ok &= np.abs(sig.jerk) < cfg.max_abs_jerk
    ok &= np.abs(sig.lon_jerk) < cfg.max_abs_lon_jerk
    ok &= np.abs(sig.yaw_accel) < cfg.max_abs_yaw_accel
    ok &= np.abs(sig.yaw_rate) < cfg.max_abs_yaw_rate
    return ok.all(-1)


def comfort(states: np.ndarray, cfg: ScorerConfig) -> np.ndarray:
    """C [N] in {0, 1} over the simulated states [N, 41, 9] (v1.1: rear-axle accelerations)."""
    return within_bounds(comfort_signals(states, cfg, at_center=False), cfg).astype(float)


def history_comfort(history: np.ndarray, states: np.ndarray, cfg: ScorerConfig) -> np.ndarray:
    """HC [N] in {0, 1}: the logged past [H, 9] prepended to each simulated sequence [N, T, 9].

    The simulation starts at the current state, which is also the last history row only if
    `history` excludes t = 0; pass `ego_log[:CURRENT_INDEX]`.
    """
    past = np.broadcast_to(history, (states.shape[0],) + history.shape)
    full = np.concatenate([past, states], axis=1)
    return within_bounds(comfort_signals(full, cfg, at_center=True), cfg).astype(float)


def two_frame_comfort(current: np.ndarray, previous: np.ndarray, cfg: ScorerConfig) -> np.ndarray:
    """EC [N] in {0, 1}: consistency of this frame's plan with the plan of 0.5 s earlier.

    Args:
        current: [N, T, 9] simulated states starting now.
        previous: [N, T, 9] simulated states of the frame `ec_shift_steps` steps earlier; its step
            `shift + i` is the same time as the current step `i`.
    """
    s = cfg.ec_shift_steps
    a = comfort_signals(current, cfg, at_center=True)
    b = comfort_signals(previous, cfg, at_center=True)
    n = current.shape[1] - s

    def rms(x, y):
        return np.sqrt(np.mean((x[:, :n] - y[:, s:s + n]) ** 2, axis=-1))

    ok = rms(a.accel, b.accel) <= cfg.ec_max_accel_rms
    ok &= rms(a.jerk, b.jerk) <= cfg.ec_max_jerk_rms
    ok &= rms(a.yaw_rate, b.yaw_rate) <= cfg.ec_max_yaw_rate_rms
    ok &= rms(a.yaw_accel, b.yaw_accel) <= cfg.ec_max_yaw_accel_rms
    return ok.astype(float)
