"""Coordinate frames: scene (global) <-> agent-local <-> polyline-local.

The only place that transforms between frames; labels, batching, model and metrics all use it.
Every function accepts numpy arrays or torch tensors (the result has the input's type) and
broadcasts over leading dimensions.

A *pose* is a position ``[..., 2]`` (metres) plus a heading ``[...]`` (radians, counter-clockwise
from +x). ``to_local(p, origin, heading)`` expresses scene-frame points in the frame whose origin is
``origin`` and whose +x axis points along ``heading``: ``Rot(p - origin, -heading)``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

try:  # torch is a core dependency, but keep scene/ importable without it
    import torch
except ImportError:  # pragma: no cover
    torch = None  # type: ignore[assignment]

Array = Any  # np.ndarray | torch.Tensor


def _is_torch(x: Array) -> bool:
    return torch is not None and isinstance(x, torch.Tensor)


def _cos_sin(heading: Array) -> tuple[Array, Array]:
    if _is_torch(heading):
        return torch.cos(heading), torch.sin(heading)
    return np.cos(heading), np.sin(heading)


def _stack(parts: list[Array], like: Array) -> Array:
    return torch.stack(parts, dim=-1) if _is_torch(like) else np.stack(parts, axis=-1)


def wrap(angle: Array) -> Array:
    """Wrap radians to (-pi, pi]."""
    if _is_torch(angle):
        return math.pi - torch.remainder(math.pi - angle, 2 * math.pi)
    return np.pi - np.mod(np.pi - np.asarray(angle), 2 * np.pi)


def rotate(vec: Array, angle: Array) -> Array:
    """Rotate 2-D vectors ``[..., 2]`` counter-clockwise by ``angle`` ``[...]``."""
    c, s = _cos_sin(angle)
    x, y = vec[..., 0], vec[..., 1]
    return _stack([c * x - s * y, s * x + c * y], vec)


def to_local(points: Array, origin: Array, heading: Array) -> Array:
    """Scene-frame points ``[..., 2]`` -> the frame at pose (``origin`` ``[..., 2]``, ``heading``)."""
    return rotate(points - origin, -heading)


def to_global(points: Array, origin: Array, heading: Array) -> Array:
    """Inverse of :func:`to_local`: local points ``[..., 2]`` -> scene frame."""
    return rotate(points, heading) + origin


def relative_pose(pos_i: Array, head_i: Array, pos_j: Array, head_j: Array) -> Array:
    """Pose of j in i's frame, ``[..., 3]`` = (Rot(p_j - p_i, -h_i), wrap(h_j - h_i)).

    This is the paper's ``r_ij`` (Appendix A.1, eq. for ``p_ma[i,j]`` and ``h_ma[i,j]``).
    """
    d = to_local(pos_j, pos_i, head_i)
    dh = wrap(head_j - head_i)
    if _is_torch(d):
        return torch.cat([d, dh.unsqueeze(-1)], dim=-1)
    return np.concatenate([d, np.asarray(dh)[..., None]], axis=-1)


def polyline_pose(points: Array, mask: Array) -> tuple[Array, Array]:
    """Centre and tangent heading of polylines.

    Args:
        points: ``[..., N, 2]`` scene-frame vertices.
        mask: ``[..., N]`` bool, True for real vertices (at least one per polyline, else centre 0).

    Returns:
        centre ``[..., 2]`` (mean of the valid vertices) and heading ``[...]`` (direction from the
        first to the last valid vertex; 0 for a single point).
    """
    if _is_torch(points):
        m = mask.to(points.dtype).unsqueeze(-1)
        count = m.sum(-2).clamp_min(1.0)
        centre = (points * m).sum(-2) / count
        n = mask.shape[-1]
        idx = torch.arange(n, device=points.device).expand_as(mask)
        first = torch.where(mask, idx, n).amin(-1).clamp_max(n - 1)
        last = torch.where(mask, idx, -1).amax(-1).clamp_min(0)
        p0 = torch.take_along_dim(points, first[..., None, None].expand(*first.shape, 1, 2), dim=-2)[
            ..., 0, :
        ]
        p1 = torch.take_along_dim(points, last[..., None, None].expand(*last.shape, 1, 2), dim=-2)[..., 0, :]
        d = p1 - p0
        return centre, torch.atan2(d[..., 1], d[..., 0])
    pts = np.asarray(points)
    ok = np.asarray(mask, dtype=bool)
    w = ok[..., None].astype(pts.dtype)
    mid = (pts * w).sum(-2) / np.maximum(w.sum(-2), 1.0)
    n = ok.shape[-1]
    cols = np.broadcast_to(np.arange(n), ok.shape)
    lo = np.minimum(np.where(ok, cols, n).min(-1), n - 1)
    hi = np.maximum(np.where(ok, cols, -1).max(-1), 0)
    q0 = np.take_along_axis(pts, lo[..., None, None], axis=-2)[..., 0, :]
    q1 = np.take_along_axis(pts, hi[..., None, None], axis=-2)[..., 0, :]
    dq = q1 - q0
    return mid, np.arctan2(dq[..., 1], dq[..., 0])
