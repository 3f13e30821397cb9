"""Helpers for loaders: build a :class:`Scene` from source-frame arrays.

Loaders read float64 coordinates in the source's global frame; :func:`make_scene` recentres them on
the SDC at ``current_index`` (stored as ``frame.origin``), zeroes invalid steps, wraps headings and
validates, so every adapter produces scenes the same way.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from prosim.errors import SceneValidationError
from prosim.scene.scene import Agents, RoadMap, Scene, SceneFrame, SceneSource, SignalStates
from prosim.scene.types import MapFeatureKind, MapRelation

#: Scene-frame coordinates beyond this (metres from the SDC) are not a driving scene; they also lose
#: sub-metre precision in float32.
MAX_SCENE_EXTENT_M = 1.0e7


def _check_float32_range(values: np.ndarray, name: str) -> None:
    """Refuse coordinates that float32 cannot hold meaningfully (instead of overflowing to inf)."""
    finite = np.isfinite(values)
    big = finite & (np.abs(values) > MAX_SCENE_EXTENT_M)
    if big.any():
        idx = tuple(int(i) for i in np.argwhere(big)[0])
        raise SceneValidationError(
            f"coordinate {values[idx]:.6g} m from the scene origin; expected |value| <= {MAX_SCENE_EXTENT_M:g} m",
            field=f"{name}[{', '.join(map(str, idx))}]",
        )


class MapBuilder:
    """Accumulates map features in source coordinates, then produces a :class:`RoadMap`.

    Connectivity is given by source feature ids and resolved to indices in :meth:`build`;
    references to ids that are not in the map are dropped (counted in ``dropped_references``).
    """

    def __init__(self) -> None:
        self._ids: list[int] = []
        self._kinds: list[int] = []
        self._subtypes: list[int] = []
        self._points: list[np.ndarray] = []
        self._speed: list[float] = []
        self._edges: list[tuple[int, int, int]] = []  # (src id, dst id, relation)
        self.dropped_references = 0

    def add(
        self,
        feature_id: int,
        kind: MapFeatureKind,
        points: np.ndarray,
        subtype: int = 0,
        speed_limit: float = float("nan"),
    ) -> int:
        """Add a feature with ``points`` ``[n, 2|3]`` (source frame). Returns its index."""
        pts = np.asarray(points, dtype=np.float64).reshape(
            -1, np.asarray(points).shape[-1] if np.size(points) else 3
        )
        if pts.shape[1] == 2:
            pts = np.concatenate([pts, np.zeros((pts.shape[0], 1))], axis=1)
        self._ids.append(int(feature_id))
        self._kinds.append(int(kind))
        self._subtypes.append(int(subtype))
        self._points.append(pts[:, :3])
        self._speed.append(float(speed_limit))
        return len(self._ids) - 1

    def connect(self, src_id: int, dst_id: int, relation: MapRelation) -> None:
        self._edges.append((int(src_id), int(dst_id), int(relation)))

    def build(self, origin: np.ndarray) -> RoadMap:
        f = len(self._ids)
        counts = np.array([p.shape[0] for p in self._points], dtype=np.int64)
        offsets = np.zeros(f + 1, np.int64)
        np.cumsum(counts, out=offsets[1:])
        points = (np.concatenate(self._points, axis=0) - origin) if f else np.zeros((0, 3))
        _check_float32_range(points, "map.points")
        index = {fid: i for i, fid in enumerate(self._ids)}
        edges, rels = [], []
        for s, d, r in self._edges:
            if s in index and d in index:
                edges.append((index[s], index[d]))
                rels.append(r)
            else:
                self.dropped_references += 1
        return RoadMap(
            feature_ids=np.array(self._ids, np.int64),
            kinds=np.array(self._kinds, np.int8),
            subtypes=np.array(self._subtypes, np.int8),
            points=points.astype(np.float32),
            point_offsets=offsets,
            speed_limit=np.array(self._speed, np.float32),
            edges=np.array(edges, np.int32).reshape(-1, 2),
            edge_relations=np.array(rels, np.int8),
        )

    def index_of_ids(self) -> dict[int, int]:
        return {fid: i for i, fid in enumerate(self._ids)}


def make_scene(
    *,
    scenario_id: str | None,
    agent_ids: Sequence[str],
    agent_types: np.ndarray,
    position: np.ndarray,
    heading: np.ndarray,
    velocity: np.ndarray,
    size: np.ndarray,
    valid: np.ndarray,
    current_index: int,
    sdc_index: int,
    source: SceneSource,
    frame_name: str,
    map_builder: MapBuilder | None = None,
    signal_lane_ids: np.ndarray | None = None,
    signal_states: np.ndarray | None = None,
    signal_stop_points: np.ndarray | None = None,
    tracks_to_predict: Sequence[int] = (),
    objects_of_interest: Sequence[int] = (),
    dt: float = 0.1,
    origin: np.ndarray | None = None,
    incomplete: Sequence[str] = (),
) -> Scene:
    """Build a validated :class:`Scene` from source-frame arrays.

    Args:
        position: ``[A, T, 2|3]`` float64 box centres, source frame (z = 0 if 2-D).
        heading: ``[A, T]`` radians (any wrapping). velocity: ``[A, T, 2]`` m/s.
        size: ``[A, T, 3]`` or ``[A, 3]`` (length, width, height) metres.
        valid: ``[A, T]`` bool.
        origin: scene-frame origin in the source frame; default the SDC's position at
            ``current_index`` (or the mean valid position if the SDC is invalid there).
        signal_*: ``[L]`` lane ids, ``[L, T]`` WOMD states, ``[L, 3]`` stop points (source frame).
    """
    try:
        pos = np.asarray(position, dtype=np.float64)
        if pos.ndim != 3:
            raise SceneValidationError(
                f"expected [A, T, 2|3], got {list(pos.shape)}", field="agents.position"
            )
        if pos.shape[2] == 2:
            pos = np.concatenate([pos, np.zeros(pos.shape[:2] + (1,))], axis=2)
        a, t = pos.shape[:2]
        valid_arr = np.asarray(valid, dtype=bool).reshape(a, t)
        size_arr = np.asarray(size, dtype=np.float64)
        if size_arr.ndim == 2:
            size_arr = np.broadcast_to(size_arr[:, None, :], (a, t, 3))
        if not 0 <= int(sdc_index) < a:
            raise SceneValidationError(f"sdc_index {sdc_index} outside [0, {a})", field="sdc_index")
        if not 0 <= int(current_index) < t:
            raise SceneValidationError(
                f"current_index {current_index} outside [0, {t})", field="current_index"
            )
        if origin is None:
            if valid_arr[sdc_index, current_index]:
                origin = pos[sdc_index, current_index]
            elif valid_arr.any():
                origin = pos[valid_arr].mean(axis=0)
            else:
                origin = np.zeros(3)
        origin = np.asarray(origin, dtype=np.float64).reshape(3)
        m = valid_arr[..., None]
        pos_local = np.where(m, pos - origin, 0.0)
        _check_float32_range(pos_local, "agents.position")
        head = np.where(valid_arr, np.asarray(heading, dtype=np.float64), 0.0)
        vel = np.where(m, np.asarray(velocity, dtype=np.float64), 0.0)
        size_arr = np.where(m, size_arr, 0.0)
        agents = Agents(
            ids=tuple(str(i) for i in agent_ids),
            types=np.asarray(agent_types, dtype=np.int8),
            position=pos_local.astype(np.float32),
            heading=head.astype(np.float32),
            velocity=vel.astype(np.float32),
            size=size_arr.astype(np.float32),
            valid=valid_arr,
        )
        builder = map_builder or MapBuilder()
        road_map = builder.build(origin)
        incomplete = list(incomplete)
        if signal_lane_ids is not None and len(signal_lane_ids):
            lane_ids = np.asarray(signal_lane_ids, dtype=np.int64)
            index = builder.index_of_ids()
            lane_index = np.array([index.get(int(i), -1) for i in lane_ids], np.int32)
            stops = np.asarray(signal_stop_points, dtype=np.float64).reshape(-1, 3) - origin
            signals = SignalStates(
                lane_ids, lane_index, np.asarray(signal_states, np.int8), stops.astype(np.float32)
            )
        else:
            signals = SignalStates.empty(t)
        return Scene(
            scenario_id=scenario_id,
            agents=agents,
            map=road_map,
            signals=signals,
            current_index=current_index,
            dt=dt,
            sdc_index=sdc_index,
            tracks_to_predict=np.asarray(list(tracks_to_predict), dtype=np.int64),
            objects_of_interest=np.asarray(list(objects_of_interest), dtype=np.int64),
            source=source,
            frame=SceneFrame(frame_name, tuple(float(v) for v in origin)),  # type: ignore[arg-type]
            incomplete=tuple(incomplete),
        )
    except SceneValidationError as err:
        raise err.with_context(path=source.path, record=source.record) from None
