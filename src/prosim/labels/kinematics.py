"""Windowed kinematics of many tracks at once (no per-agent loops).

All functions take ``position [A, T, 2]`` metres, ``heading [A, T]`` radians, ``valid [A, T]`` and the
step ``dt`` seconds, and return ``[A, T]`` arrays. Windows are centred on each step and clipped to each
agent's first/last valid step; a step whose window ends are invalid is itself marked invalid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prosim.labels.intervals import window_index
from prosim.labels.thresholds import TagThresholds


@dataclass(frozen=True)
class Kinematics:
    """Per-step kinematics ``[A, T]``.

    Attributes:
        valid: the step and its windows are valid.
        velocity: ``[A, T, 2]`` m/s, scene frame, same window as ``speed``.
        speed: m/s, displacement over ``speed_window_s`` divided by its duration.
        accel: m/s², speed change over ``accel_window_s`` divided by its duration.
        yaw: unwrapped heading, rad (continuous across invalid steps).
        yaw_rate: rad/s over ``yaw_window_s``, positive = turning left (counter-clockwise).
        moving: ``speed >= stop_speed_mps`` and valid.
    """

    valid: np.ndarray
    speed: np.ndarray
    velocity: np.ndarray
    accel: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray
    moving: np.ndarray


def _span(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = valid.shape[1]
    any_valid = valid.any(axis=1)
    lo = np.where(any_valid, valid.argmax(axis=1), 0)
    hi = np.where(any_valid, t - 1 - valid[:, ::-1].argmax(axis=1), 0)
    return lo, hi


def _ffill(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Forward-fill (then back-fill) invalid steps along axis 1."""
    t = values.shape[1]
    idx = np.where(valid, np.arange(t)[None, :], 0)
    np.maximum.accumulate(idx, axis=1, out=idx)
    lo, _ = _span(valid)
    idx = np.where(np.arange(t)[None, :] < lo[:, None], lo[:, None], idx)
    return np.take_along_axis(values, idx, axis=1)


def _window_ok(val: np.ndarray, dt: float, th: TagThresholds, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    hs = max(1, th.steps(th.speed_window_s, dt) // 2)
    a, b = window_index(val.shape[1], hs, lo, hi)
    return np.take_along_axis(val, a, axis=1) & np.take_along_axis(val, b, axis=1) & (b > a) & val


def _windowed_rate(
    values: np.ndarray, valid: np.ndarray, half: int, dt: float, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    a, b = window_index(values.shape[1], half, lo, hi)
    va = np.take_along_axis(values, a, axis=1)
    vb = np.take_along_axis(values, b, axis=1)
    ok = np.take_along_axis(valid, a, axis=1) & np.take_along_axis(valid, b, axis=1) & (b > a)
    span = np.maximum(b - a, 1) * dt
    return np.where(ok, (vb - va) / span, 0.0), ok


def compute_kinematics(
    position: np.ndarray, heading: np.ndarray, valid: np.ndarray, dt: float, th: TagThresholds
) -> Kinematics:
    """Speed, acceleration and yaw rate of every agent at every step (see :class:`Kinematics`)."""
    val = np.asarray(valid, dtype=bool)
    lo, hi = _span(val)
    velocity = windowed_velocity(position, val, dt, th)
    ok_s = _window_ok(val, dt, th, lo, hi)
    speed = np.linalg.norm(velocity, axis=-1)
    ha = max(1, th.steps(th.accel_window_s, dt) // 2)
    accel, ok_a = _windowed_rate(speed, ok_s, ha, dt, lo, hi)
    yaw = np.unwrap(_ffill(np.asarray(heading, dtype=np.float64), val), axis=1)
    hy = max(1, th.steps(th.yaw_window_s, dt) // 2)
    yaw_rate, ok_y = _windowed_rate(yaw, val, hy, dt, lo, hi)
    ok = ok_s & ok_a & ok_y
    moving = ok_s & (speed >= th.stop_speed_mps)
    return Kinematics(
        valid=ok_s,
        speed=speed,
        velocity=velocity,
        accel=np.where(ok, accel, 0.0),
        yaw=yaw,
        yaw_rate=np.where(ok, yaw_rate, 0.0),
        moving=moving,
    )


def windowed_velocity(position: np.ndarray, valid: np.ndarray, dt: float, th: TagThresholds) -> np.ndarray:
    """``[A, T, 2]`` velocity (m/s) from the displacement over ``speed_window_s`` (0 where invalid)."""
    pos = np.asarray(position, dtype=np.float64)[..., :2]
    val = np.asarray(valid, dtype=bool)
    lo, hi = _span(val)
    pos_f = np.stack([_ffill(pos[..., 0], val), _ffill(pos[..., 1], val)], axis=-1)
    hs = max(1, th.steps(th.speed_window_s, dt) // 2)
    a, b = window_index(pos.shape[1], hs, lo, hi)
    pa = np.take_along_axis(pos_f, a[..., None], axis=1)
    pb = np.take_along_axis(pos_f, b[..., None], axis=1)
    ok = np.take_along_axis(val, a, axis=1) & np.take_along_axis(val, b, axis=1) & (b > a) & val
    return np.where(ok[..., None], (pb - pa) / (np.maximum(b - a, 1) * dt)[..., None], 0.0)


def ffill(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Forward-fill invalid steps of ``[A, T]`` ``values`` with the last valid value (back-fill before
    the first valid one)."""
    return _ffill(values, valid)


def windowed_rate(values: np.ndarray, valid: np.ndarray, window_s: float, dt: float) -> np.ndarray:
    """``[A, T]`` rate of change of ``values`` (per second) over a centred window of ``window_s``
    seconds, clipped to each row's valid span; 0 where the window ends are invalid."""
    val = np.asarray(valid, dtype=bool)
    lo, hi = _span(val)
    half = max(1, round(window_s / dt) // 2)
    rate, _ = _windowed_rate(np.asarray(values, dtype=np.float64), val, half, dt, lo, hi)
    return rate
