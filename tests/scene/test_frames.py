"""Frame transforms are inverse of each other and agree between numpy and torch."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from prosim.scene import frames

finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(finite, finite, st.floats(-10, 10), finite, finite)
def test_local_global_round_trip(px, py, h, ox, oy):
    p = np.array([px, py])
    o = np.array([ox, oy])
    back = frames.to_global(frames.to_local(p, o, h), o, h)
    assert np.allclose(back, p, atol=1e-6)


def test_relative_pose_known_case():
    r = frames.relative_pose(np.array([1.0, 1.0]), np.pi / 2, np.array([1.0, 3.0]), np.pi)
    assert np.allclose(r, [2.0, 0.0, np.pi / 2])


def test_numpy_and_torch_agree():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(4, 7, 2))
    mask = rng.random((4, 7)) > 0.3
    mask[:, 0] = True
    c_np, h_np = frames.polyline_pose(pts, mask)
    c_t, h_t = frames.polyline_pose(torch.tensor(pts), torch.tensor(mask))
    assert np.allclose(c_np, c_t.numpy()) and np.allclose(h_np, h_t.numpy())
    ang = rng.normal(size=(4,)) * 10
    assert np.allclose(frames.wrap(ang), frames.wrap(torch.tensor(ang)).numpy())
