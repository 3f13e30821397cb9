"""Batching for the model: padded tensors with masks, in each scene's scene frame.

* :func:`collate` ``(scenes, prompts=None, config=BatchConfig()) -> SceneBatch``.
* :class:`BatchConfig` (:class:`AgentCap`: which agents its cap may drop), :class:`SceneBatch`,
  :class:`MapTokenType`, :data:`ACTION_TAGS`.
* :class:`TimeWindow`: history / future / dt / re-plan interval, carried by every batch.
* :func:`segment_map` splits map polylines into fixed-length resampled segments.
* The coordinate utilities of :mod:`prosim.scene.frames` (scene <-> agent-local <-> polyline-local)
  are re-exported here for labels, model and metrics: :func:`wrap`, :func:`rotate`,
  :func:`to_local`, :func:`to_global`, :func:`relative_pose`, :func:`polyline_pose`.
"""

from prosim.batch.batch import SceneBatch
from prosim.batch.build import (
    ACTION_TAGS,
    INTERACTION_TAGS,
    collate,
    prompted_agents,
    scene_segments,
    select_agents,
    window_steps,
)
from prosim.batch.config import AgentCap, BatchConfig
from prosim.batch.mapseg import MapSegments, nearest_segments, segment_map
from prosim.batch.tokens import (
    NUM_MAP_TOKEN_TYPES,
    MapTokenType,
    is_lane_token,
    is_road_edge_token,
    map_token_types,
)
from prosim.batch.window import TimeWindow
from prosim.scene.frames import polyline_pose, relative_pose, rotate, to_global, to_local, wrap

__all__ = [
    "ACTION_TAGS",
    "INTERACTION_TAGS",
    "NUM_MAP_TOKEN_TYPES",
    "AgentCap",
    "BatchConfig",
    "MapSegments",
    "MapTokenType",
    "SceneBatch",
    "TimeWindow",
    "collate",
    "is_lane_token",
    "is_road_edge_token",
    "map_token_types",
    "nearest_segments",
    "polyline_pose",
    "prompted_agents",
    "relative_pose",
    "rotate",
    "scene_segments",
    "segment_map",
    "select_agents",
    "to_global",
    "to_local",
    "window_steps",
    "wrap",
]
