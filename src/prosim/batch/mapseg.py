"""Split map polylines into fixed-length, evenly resampled segments (vectorised numpy).

Every polyline-type map feature becomes one or more segments of ``P`` points spaced
``spacing`` metres apart along the polyline (arc length):

* lanes, road lines and road edges: the ordered polyline;
* crosswalks, speed bumps and driveways: the polygon as a closed ring (the first point repeated
  at the end);
* stop signs (and any one-point or zero-length feature): a one-point segment.

A feature of arc length ``L`` is resampled at ``0, d, 2d, ..., L`` (``d`` = spacing, the last
point kept exactly), giving ``n = floor(L/d) + 1`` (+1 if ``L`` is not a multiple of ``d``) points.
Segment ``j`` holds samples ``j*(P-1) ... j*(P-1) + P-1``, so consecutive segments share an end
point; the last segment of a feature is padded (point mask False). No Python loop runs per point
or per feature.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prosim.batch.tokens import map_token_types
from prosim.scene.scene import RoadMap
from prosim.scene.types import MapFeatureKind

_CLOSED_KINDS = (int(MapFeatureKind.CROSSWALK), int(MapFeatureKind.SPEED_BUMP), int(MapFeatureKind.DRIVEWAY))
_POINT_KINDS = (int(MapFeatureKind.STOP_SIGN),)
_EPS = 1e-6


@dataclass(frozen=True)
class MapSegments:
    """Segments of one map, all features (before the nearest-``S`` cap).

    Attributes:
        points: ``[N, P, 2]`` float32 x, y in metres (scene frame); padded points are 0.
        point_mask: ``[N, P]`` bool, True for real points (at least the first of each segment).
        feature_index: ``[N]`` int64 index of the source feature in :class:`RoadMap`.
        segment_index: ``[N]`` int64 position of the segment along its feature (0, 1, ...).
        token_type: ``[N]`` int64 :class:`prosim.batch.MapTokenType`.
    """

    points: np.ndarray
    point_mask: np.ndarray
    feature_index: np.ndarray
    segment_index: np.ndarray
    token_type: np.ndarray

    @property
    def num_segments(self) -> int:
        return int(self.points.shape[0])

    def take(self, index: np.ndarray) -> MapSegments:
        return MapSegments(
            self.points[index],
            self.point_mask[index],
            self.feature_index[index],
            self.segment_index[index],
            self.token_type[index],
        )

    def distance_to(self, xy: np.ndarray) -> np.ndarray:
        """``[N]`` distance in metres from point ``xy`` ``[2]`` to the nearest real point of each segment."""
        d = np.linalg.norm(self.points - np.asarray(xy, dtype=np.float32)[None, None, :], axis=-1)
        return np.where(self.point_mask, d, np.inf).min(axis=1) if self.num_segments else np.zeros(0)


def _ragged_arange(counts: np.ndarray) -> np.ndarray:
    """``concatenate([arange(c) for c in counts])`` without a Python loop."""
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    starts = np.cumsum(counts) - counts
    return np.arange(total, dtype=np.int64) - np.repeat(starts, counts)


def segment_map(road_map: RoadMap, points_per_segment: int = 20, spacing: float = 1.0) -> MapSegments:
    """Resample every feature of ``road_map`` and cut it into segments (see module docstring).

    Args:
        road_map: the scene's map (scene frame).
        points_per_segment: ``P`` >= 2.
        spacing: metres between resampled points, > 0.

    Returns:
        :class:`MapSegments` ordered by feature, then along the feature.
    """
    p = int(points_per_segment)
    f = road_map.num_features
    if f == 0:
        return MapSegments(
            np.zeros((0, p, 2), np.float32),
            np.zeros((0, p), bool),
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
        )
    kinds = road_map.kinds.astype(np.int64)
    offsets = road_map.point_offsets
    counts = np.diff(offsets)
    xy = road_map.points[:, :2].astype(np.float64)

    # 1. gather each feature's vertices, closing polygon rings and reducing stop signs to one point
    closed = np.isin(kinds, _CLOSED_KINDS) & (counts >= 3)
    as_point = np.isin(kinds, _POINT_KINDS) & (counts >= 1)
    new_counts = np.where(as_point, 1, counts + closed)
    keep = new_counts > 0  # features without points produce no segment
    k = _ragged_arange(new_counts)
    feat_of = np.repeat(np.arange(f), new_counts)
    src = offsets[:-1][feat_of] + np.where(k < counts[feat_of], k, 0)
    v = xy[src]  # [V, 2] vertices, feature-contiguous
    v_start = np.cumsum(new_counts) - new_counts  # first vertex of each feature in v
    if v.shape[0] == 0:
        return segment_map(RoadMap.empty(), p, spacing)

    # 2. arc length along each feature, features separated in one global, non-decreasing key
    step = np.zeros(v.shape[0])
    if v.shape[0] > 1:
        step[1:] = np.linalg.norm(np.diff(v, axis=0), axis=1)
        step[v_start[keep]] = 0.0  # no length across feature boundaries
    cum = np.cumsum(step)
    base = cum[np.minimum(v_start, max(v.shape[0] - 1, 0))]
    length = np.where(keep, cum[np.maximum(v_start + new_counts - 1, 0)] - base, 0.0)  # [F]
    gap = np.cumsum(np.where(keep, 1.0, 0.0))  # offset features by 1 more each: disjoint key ranges
    key = cum + np.repeat(gap, new_counts)  # per vertex, strictly increasing between features
    key_base = base + gap

    # 3. sample positions: 0, d, ..., L per feature (one sample for degenerate features)
    n_regular = np.floor(length / spacing + _EPS).astype(np.int64) + 1
    tail = (length - (n_regular - 1) * spacing) > _EPS * max(spacing, 1.0)
    n_samples = np.where(keep, n_regular + tail, 0)
    j = _ragged_arange(n_samples)
    sf = np.repeat(np.arange(f), n_samples)
    s = np.minimum(j * spacing, length[sf])
    q = key_base[sf] + s
    lo = v_start[sf]
    hi = v_start[sf] + new_counts[sf] - 1
    i0 = np.searchsorted(key, q, side="right") - 1
    i0 = np.clip(i0, lo, np.maximum(hi - 1, lo))
    i1 = np.minimum(i0 + 1, hi)
    denom = key[i1] - key[i0]
    t = np.where(denom > 0, (q - key[i0]) / np.where(denom > 0, denom, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)[:, None]
    samples = v[i0] * (1.0 - t) + v[i1] * t  # [Nsamples, 2]
    sample_start = np.cumsum(n_samples) - n_samples

    # 4. cut into segments of P points sharing end points
    stride = p - 1
    n_seg = np.where(n_samples > 1, (n_samples - 2) // stride + 1, n_samples)  # 0 or 1 for n <= 1
    seg_j = _ragged_arange(n_seg)
    seg_f = np.repeat(np.arange(f), n_seg)
    local = seg_j[:, None] * stride + np.arange(p)[None, :]  # [N, P] sample index inside the feature
    mask = local < n_samples[seg_f][:, None]
    flat = sample_start[seg_f][:, None] + np.where(mask, local, 0)
    pts = np.where(mask[..., None], samples[flat], 0.0).astype(np.float32)
    return MapSegments(
        points=pts,
        point_mask=mask,
        feature_index=seg_f.astype(np.int64),
        segment_index=seg_j.astype(np.int64),
        token_type=map_token_types(kinds[seg_f], road_map.subtypes[seg_f]),
    )


def nearest_segments(segments: MapSegments, xy: np.ndarray, max_segments: int) -> MapSegments:
    """The ``max_segments`` segments nearest to ``xy`` (ties by order), kept in their original order."""
    if segments.num_segments <= max_segments:
        return segments
    d = segments.distance_to(xy)
    chosen = np.argsort(d, kind="stable")[:max_segments]
    return segments.take(np.sort(chosen))
