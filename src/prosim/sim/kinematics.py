"""Kinematic bicycle model (centre-of-gravity reference), numpy or torch, broadcasting over any shape.

State: position (x, y) of the box centre in metres (scene frame), heading (rad), speed (m/s).
Controls: longitudinal acceleration (m/s^2) and front-wheel steering angle (rad). With wheelbase
``L`` and the centre half-way between the axles (``l_r = L / 2``), the slip angle is
``beta = atan(tan(steer) / 2)`` and over one step ``dt``::

    x' = x + v cos(h + beta) dt        y' = y + v sin(h + beta) dt
    h' = h + (v / l_r) sin(beta) dt    v' = max(v + a dt, 0)          (forward driving only)

The env uses :func:`bicycle_step` to move the AV under test; :func:`bicycle_inverse` recovers the
speed and steering that explain two consecutive poses (for projecting free-form plans onto the model).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from prosim.errors import ConfigError

try:
    import torch
except ImportError:  # pragma: no cover
    torch = None  # type: ignore[assignment]

Array = Any  # np.ndarray | torch.Tensor


def _lib(x: Array) -> Any:
    return torch if torch is not None and isinstance(x, torch.Tensor) else np


@dataclass(frozen=True)
class BicycleLimits:
    """Control limits.

    Attributes:
        max_accel: m/s^2 (forward). max_decel: m/s^2 (braking, positive number).
        max_steer: rad, front-wheel angle. max_speed: m/s.
    """

    max_accel: float = 4.0
    max_decel: float = 8.0
    max_steer: float = 0.6
    max_speed: float = 40.0

    def __post_init__(self) -> None:
        for name in ("max_accel", "max_decel", "max_steer", "max_speed"):
            if not getattr(self, name) > 0:
                raise ConfigError(
                    f"expected a positive number, got {getattr(self, name)!r}", field=f"BicycleLimits.{name}"
                )


def bicycle_step(
    x: Array,
    y: Array,
    heading: Array,
    speed: Array,
    accel: Array,
    steer: Array,
    dt: float,
    wheelbase: Array,
    limits: BicycleLimits | None = None,
) -> tuple[Array, Array, Array, Array]:
    """One step of the kinematic bicycle model (equations in the module docstring).

    Args:
        x, y: metres; heading: rad; speed: m/s; accel: m/s^2; steer: rad; wheelbase: metres (e.g.
            0.6 x the vehicle length). All broadcast together. dt: seconds.
        limits: clip the controls and the speed (None: no clipping beyond ``speed >= 0``).

    Returns:
        ``(x, y, heading, speed)`` after ``dt``; heading wrapped to (-pi, pi].
    """
    lib = _lib(x)
    if limits is not None:
        accel = lib.clip(accel, -limits.max_decel, limits.max_accel)
        steer = lib.clip(steer, -limits.max_steer, limits.max_steer)
    lr = wheelbase / 2.0
    beta = lib.arctan(lib.tan(steer) / 2.0) if lib is np else torch.atan(torch.tan(steer) / 2.0)
    nx = x + speed * lib.cos(heading + beta) * dt
    ny = y + speed * lib.sin(heading + beta) * dt
    nh = heading + speed / lr * lib.sin(beta) * dt
    nh = (
        np.pi - lib.remainder(np.pi - nh, 2 * np.pi)
        if lib is torch
        else np.pi - np.mod(np.pi - nh, 2 * np.pi)
    )
    nv = speed + accel * dt
    nv = (
        lib.clip(nv, 0.0, limits.max_speed)
        if limits is not None
        else (lib.clip(nv, 0.0, None) if lib is np else nv.clamp_min(0.0))
    )
    return nx, ny, nh, nv


def bicycle_inverse(
    x0: Array, y0: Array, h0: Array, x1: Array, y1: Array, h1: Array, dt: float, wheelbase: Array
) -> tuple[Array, Array]:
    """The ``(speed, steer)`` with which :func:`bicycle_step` moves pose 0 to pose 1 in one step.

    ``speed`` (m/s) is the travelled distance / dt (the speed *during* the step, i.e. the ``speed``
    argument of :func:`bicycle_step`); ``steer`` (rad) follows from the heading change (exact when the
    motion is feasible for the model). Accelerations are differences of consecutive speeds / dt.
    """
    lib = _lib(x0)
    speed = lib.sqrt((x1 - x0) ** 2 + (y1 - y0) ** 2) / dt
    dh = h1 - h0
    dh = np.pi - (lib.remainder(np.pi - dh, 2 * np.pi) if lib is torch else np.mod(np.pi - dh, 2 * np.pi))
    lr = wheelbase / 2.0
    v_eff = lib.maximum(speed, 1e-3) if lib is np else speed.clamp_min(1e-3)
    sin_beta = lib.clip(dh * lr / (v_eff * dt), -0.999, 0.999)
    beta = lib.arcsin(sin_beta) if lib is np else torch.asin(sin_beta)
    steer = lib.arctan(2.0 * lib.tan(beta)) if lib is np else torch.atan(2.0 * torch.tan(beta))
    return speed, steer
