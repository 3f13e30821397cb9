"""Lane assignment of many agents at many steps: nearest lane centreline with heading agreement.

The lanes of a :class:`~prosim.scene.RoadMap` are resampled to at most ``lane_point_spacing_m`` and put
in a KD-tree; each agent step takes the nearest resampled point (among the ``k`` nearest) whose lane
direction agrees with the agent heading within ``lane_heading_tol_rad`` and lies within
``lane_max_dist_m``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prosim.labels.thresholds import TagThresholds
from prosim.scene import MapFeatureKind, MapRelation, RoadMap, wrap_angle

_K_NEAREST = 8


@dataclass(frozen=True)
class LaneIndex:
    """Resampled lane points of a map.

    Attributes:
        points: ``[Q, 2]`` metres, scene frame.
        direction: ``[Q]`` lane direction at each point, rad.
        lane: ``[Q]`` feature index (into the RoadMap) of each point's lane.
        num_features: number of map features (for edge keys).
        neighbor_keys: sorted ``src * F + dst`` keys of LEFT_NEIGHBOR (``left``) / RIGHT_NEIGHBOR
            (``right``) / ENTRY-or-EXIT (``succ``, both directions) edges.
    """

    points: np.ndarray
    direction: np.ndarray
    lane: np.ndarray
    num_features: int
    left: np.ndarray
    right: np.ndarray
    succ: np.ndarray
    tree: object | None

    @property
    def empty(self) -> bool:
        return self.points.shape[0] == 0

    @classmethod
    def build(cls, road_map: RoadMap | None, th: TagThresholds) -> LaneIndex:
        if road_map is None or road_map.num_features == 0:
            return cls._empty(0 if road_map is None else road_map.num_features)
        lanes = road_map.indices_of(MapFeatureKind.LANE)
        if lanes.size == 0:
            return cls._empty(road_map.num_features)
        off = road_map.point_offsets
        pts = road_map.points[:, :2].astype(np.float64)
        counts = off[lanes + 1] - off[lanes]
        lanes = lanes[counts >= 2]
        if lanes.size == 0:
            return cls._empty(road_map.num_features)
        # segments of all lanes at once: point i -> i+1 when both belong to the same lane feature
        feat_of_point = np.repeat(np.arange(road_map.num_features), np.diff(off))
        is_lane = np.zeros(road_map.num_features, dtype=bool)
        is_lane[lanes] = True
        i = np.arange(max(pts.shape[0] - 1, 0))
        same = (
            (feat_of_point[:-1] == feat_of_point[1:]) & is_lane[feat_of_point[:-1]]
            if i.size
            else i.astype(bool)
        )
        seg_start = i[same]
        seg_lane = feat_of_point[seg_start]
        p0 = pts[seg_start]
        p1 = pts[seg_start + 1]
        vec = p1 - p0
        length = np.linalg.norm(vec, axis=1)
        good = length > 1e-6
        p0, vec, length, seg_lane = p0[good], vec[good], length[good], seg_lane[good]
        n_sub = np.maximum(1, np.ceil(length / th.lane_point_spacing_m).astype(np.int64))
        seg_of = np.repeat(np.arange(length.size), n_sub)
        first = np.cumsum(n_sub) - n_sub
        frac = (np.arange(seg_of.size) - first[seg_of]) / n_sub[seg_of]
        points = p0[seg_of] + vec[seg_of] * frac[:, None]
        # also add each lane's final point
        ends = off[lanes + 1] - 1
        points = np.concatenate([points, pts[ends]])
        direction = np.concatenate(
            [np.arctan2(vec[seg_of, 1], vec[seg_of, 0]), _last_direction(pts, off, lanes)]
        )
        lane = np.concatenate([seg_lane[seg_of], lanes]).astype(np.int64)
        from scipy.spatial import cKDTree

        f = road_map.num_features
        e = road_map.edges.astype(np.int64)
        rel = road_map.edge_relations

        def keys(mask: np.ndarray, both: bool = False) -> np.ndarray:
            k = e[mask, 0] * f + e[mask, 1]
            if both:
                k = np.concatenate([k, e[mask, 1] * f + e[mask, 0]])
            return np.unique(k)

        return cls(
            points=points,
            direction=direction,
            lane=lane,
            num_features=f,
            left=keys(rel == MapRelation.LEFT_NEIGHBOR),
            right=keys(rel == MapRelation.RIGHT_NEIGHBOR),
            succ=keys((rel == MapRelation.ENTRY) | (rel == MapRelation.EXIT), both=True),
            tree=cKDTree(points),
        )

    @classmethod
    def _empty(cls, f: int) -> LaneIndex:
        z = np.zeros(0, np.int64)
        return cls(np.zeros((0, 2)), np.zeros(0), z, f, z, z, z, None)

    def has_edge(self, keys: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
        """Whether ``(src, dst)`` (arrays of feature indices) is in the sorted edge-key array ``keys``."""
        if keys.size == 0:
            return np.zeros(np.shape(src), dtype=bool)
        q = np.asarray(src, np.int64) * self.num_features + np.asarray(dst, np.int64)
        i = np.clip(np.searchsorted(keys, q), 0, keys.size - 1)
        return keys[i] == q


def _last_direction(pts: np.ndarray, off: np.ndarray, lanes: np.ndarray) -> np.ndarray:
    a = pts[off[lanes + 1] - 2]
    b = pts[off[lanes + 1] - 1]
    return np.arctan2(b[:, 1] - a[:, 1], b[:, 0] - a[:, 0])


@dataclass(frozen=True)
class LaneAssignment:
    """Per agent step ``[A, T]``: ``lane`` feature index (-1 = none), ``offset`` signed distance from
    the centreline (m, positive = left of the lane direction), ``direction`` lane direction (rad)."""

    lane: np.ndarray
    offset: np.ndarray
    direction: np.ndarray


def assign_lanes(
    index: LaneIndex, position: np.ndarray, heading: np.ndarray, valid: np.ndarray, th: TagThresholds
) -> LaneAssignment:
    """Nearest agreeing lane of every valid agent step (see module doc)."""
    a, t = valid.shape
    lane = np.full((a, t), -1, dtype=np.int64)
    offset = np.zeros((a, t))
    direction = np.zeros((a, t))
    if index.empty or not valid.any():
        return LaneAssignment(lane, offset, direction)
    q = np.asarray(position, np.float64)[..., :2][valid]
    h = np.asarray(heading, np.float64)[valid]
    k = min(_K_NEAREST, index.points.shape[0])
    dist, idx = index.tree.query(q, k=k, distance_upper_bound=th.lane_max_dist_m + th.lane_point_spacing_m)
    dist = dist.reshape(q.shape[0], k)
    idx = idx.reshape(q.shape[0], k)
    found = idx < index.points.shape[0]
    idx_c = np.where(found, idx, 0)
    d_dir = index.direction[idx_c]
    agree = found & (np.abs(wrap_angle(h[:, None] - d_dir)) <= th.lane_heading_tol_rad)
    rel = q[:, None, :] - index.points[idx_c]
    lat = -np.sin(d_dir) * rel[..., 0] + np.cos(d_dir) * rel[..., 1]
    ok = agree & (np.abs(lat) <= th.lane_max_dist_m)
    score = np.where(ok, dist, np.inf)
    best = score.argmin(axis=1)
    has = np.isfinite(score[np.arange(q.shape[0]), best])
    pick = idx_c[np.arange(q.shape[0]), best]
    lane[valid] = np.where(has, index.lane[pick], -1)
    offset[valid] = np.where(has, lat[np.arange(q.shape[0]), best], 0.0)
    direction[valid] = np.where(has, index.direction[pick], 0.0)
    return LaneAssignment(lane, offset, direction)
