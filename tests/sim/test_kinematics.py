"""The kinematic bicycle model."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from prosim.errors import ConfigError
from prosim.sim.kinematics import BicycleLimits, bicycle_inverse, bicycle_step


def test_straight_and_braking():
    x, y, h, v = bicycle_step(0.0, 0.0, 0.0, 10.0, -2.0, 0.0, 0.1, 2.7)
    assert (x, y, h) == pytest.approx((1.0, 0.0, 0.0)) and v == pytest.approx(9.8)
    _, _, _, v = bicycle_step(0.0, 0.0, 0.0, 0.1, -8.0, 0.0, 0.1, 2.7)
    assert v == 0.0  # no reversing


def test_constant_steer_drives_a_circle():
    wheelbase, steer, speed, dt = 2.8, 0.3, 5.0, 0.01
    beta = np.arctan(np.tan(steer) / 2)
    radius = (wheelbase / 2) / np.sin(beta)
    state = (np.zeros(1), np.zeros(1), np.zeros(1), np.full(1, speed))
    pts = []
    for _ in range(2000):
        state = bicycle_step(*state, np.zeros(1), np.full(1, steer), dt, wheelbase)
        pts.append((state[0][0], state[1][0]))
    pts = np.array(pts)
    centre = np.array([-radius * np.sin(beta), radius * np.cos(beta)])
    np.testing.assert_allclose(np.linalg.norm(pts - centre, axis=1), radius, rtol=1e-2)


def test_inverse_recovers_controls_numpy_and_torch():
    rng = np.random.default_rng(0)
    n = 50
    x, y, h = rng.normal(size=n), rng.normal(size=n), rng.uniform(-3, 3, n)
    v, a, s = rng.uniform(2, 20, n), rng.uniform(-3, 3, n), rng.uniform(-0.4, 0.4, n)
    wb = np.full(n, 2.8)
    x1, y1, h1, _ = bicycle_step(x, y, h, v, a, s, 0.1, wb)
    v_hat, s_hat = bicycle_inverse(x, y, h, x1, y1, h1, 0.1, wb)
    np.testing.assert_allclose(s_hat, s, atol=1e-6)
    np.testing.assert_allclose(v_hat, v, rtol=1e-9)
    tx = [torch.tensor(z) for z in (x, y, h, v, a, s, wb)]
    out = bicycle_step(*tx[:6], 0.1, tx[6], BicycleLimits())
    assert all(isinstance(o, torch.Tensor) for o in out)
    np.testing.assert_allclose(out[0].numpy(), x1, atol=1e-9)
    _, s_t = bicycle_inverse(tx[0], tx[1], tx[2], out[0], out[1], out[2], 0.1, tx[6])
    np.testing.assert_allclose(s_t.numpy(), s, atol=1e-6)


def test_limits_clip_and_validate():
    _, _, h, v = bicycle_step(0.0, 0.0, 0.0, 39.9, 50.0, 2.0, 0.1, 2.7, BicycleLimits())
    assert v == pytest.approx(40.0)
    ref = bicycle_step(0.0, 0.0, 0.0, 39.9, 4.0, 0.6, 0.1, 2.7)
    assert h == pytest.approx(ref[2])
    with pytest.raises(ConfigError, match="max_steer"):
        BicycleLimits(max_steer=0.0)
