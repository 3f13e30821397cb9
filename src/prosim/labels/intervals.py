"""Vectorised run-length operations on boolean step masks ``[N, T]`` (all rows at once).

A *run* is a maximal stretch of True steps ``s..e`` (inclusive). Its interval in seconds is
``[s * dt, e * dt]`` and its duration ``(e - s) * dt``.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-6


def runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runs of a ``[N, T]`` bool mask: ``(rows, starts, ends)`` int arrays, ends inclusive, in row order."""
    m = np.asarray(mask, dtype=bool)
    n, t = m.shape
    pad = np.zeros((n, t + 2), dtype=np.int8)
    pad[:, 1:-1] = m
    d = np.diff(pad, axis=1)
    rs, cs = np.nonzero(d == 1)
    _, ce = np.nonzero(d == -1)
    return rs, cs, ce - 1


def paint(rows: np.ndarray, starts: np.ndarray, ends: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Inverse of :func:`runs`: a ``[N, T]`` bool mask True on every ``rows[i], starts[i]..ends[i]``."""
    n, t = shape
    acc = np.zeros((n, t + 1), dtype=np.int32)
    np.add.at(acc, (rows, starts), 1)
    np.add.at(acc, (rows, ends + 1), -1)
    return np.cumsum(acc[:, :t], axis=1) > 0


def run_ids(mask: np.ndarray) -> np.ndarray:
    """``[N, T]`` int: a unique id > 0 for each run, 0 off runs."""
    m = np.asarray(mask, dtype=bool)
    start = m.copy()
    start[:, 1:] &= ~m[:, :-1]
    ids = np.cumsum(start.ravel()).reshape(m.shape)
    return np.where(m, ids, 0)


def runs_containing(mask: np.ndarray, events: np.ndarray) -> np.ndarray:
    """The runs of ``mask`` that contain at least one True of ``events`` (same shape)."""
    ids = run_ids(mask)
    hit = np.unique(ids[np.asarray(events, bool) & (ids > 0)])
    return np.isin(ids, hit) & (ids > 0)


def smooth(mask: np.ndarray, dt: float, merge_gap_s: float, min_duration_s: float) -> np.ndarray:
    """Merge runs separated by at most ``merge_gap_s`` (time from one run's end to the next's start),
    then drop runs shorter than ``min_duration_s``. ``mask`` ``[N, T]``."""
    m = np.asarray(mask, dtype=bool)
    r, s, e = runs(m)
    if r.size == 0:
        return m.copy()
    if merge_gap_s > 0 and r.size > 1:
        join = (r[1:] == r[:-1]) & ((s[1:] - e[:-1]) * dt <= merge_gap_s + _EPS)
        first = np.concatenate([[True], ~join])
        group = np.cumsum(first) - 1
        last = np.concatenate([first[1:], [True]])
        r, s, e = r[first], s[first], e[last]
        del group
    keep = (e - s) * dt >= min_duration_s - _EPS
    return paint(r[keep], s[keep], e[keep], m.shape)


def drop_short(mask: np.ndarray, dt: float, min_duration_s: float) -> np.ndarray:
    """Drop runs shorter than ``min_duration_s`` (no merging)."""
    return smooth(mask, dt, 0.0, min_duration_s)


def window_index(t: int, half: int, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centred window ends ``[A, T]`` for ``T = t`` steps: ``k - half`` and ``k + half`` clipped to each
    row's valid span ``[lo, hi]`` (``[A]``)."""
    k = np.arange(t)[None, :]
    a = np.clip(k - half, lo[:, None], hi[:, None])
    b = np.clip(k + half, lo[:, None], hi[:, None])
    return a, b
