"""Map token types: one id per (map feature kind, subtype) pair, as seen by the model."""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from prosim.scene.types import LaneType, MapFeatureKind, RoadEdgeType, RoadLineType


class MapTokenType(IntEnum):
    """The type of a map segment token (``SceneBatch.map_type``).

    ``PADDING`` (0) marks padded segments. Lanes, road lines and road edges get one id per WOMD
    subtype (an out-of-range subtype reads as the kind's ``*_UNKNOWN``/``*_UNDEFINED``); polygons and
    stop signs have one id each.
    """

    PADDING = 0
    LANE_UNDEFINED = 1
    LANE_FREEWAY = 2
    LANE_SURFACE_STREET = 3
    LANE_BIKE = 4
    ROAD_LINE_UNKNOWN = 5
    ROAD_LINE_BROKEN_SINGLE_WHITE = 6
    ROAD_LINE_SOLID_SINGLE_WHITE = 7
    ROAD_LINE_SOLID_DOUBLE_WHITE = 8
    ROAD_LINE_BROKEN_SINGLE_YELLOW = 9
    ROAD_LINE_BROKEN_DOUBLE_YELLOW = 10
    ROAD_LINE_SOLID_SINGLE_YELLOW = 11
    ROAD_LINE_SOLID_DOUBLE_YELLOW = 12
    ROAD_LINE_PASSING_DOUBLE_YELLOW = 13
    ROAD_EDGE_UNKNOWN = 14
    ROAD_EDGE_BOUNDARY = 15
    ROAD_EDGE_MEDIAN = 16
    CROSSWALK = 17
    SPEED_BUMP = 18
    DRIVEWAY = 19
    STOP_SIGN = 20


#: first token id of each kind; subtypes add to it (kinds without subtypes have one id)
_BASE = {
    MapFeatureKind.LANE: (MapTokenType.LANE_UNDEFINED, len(LaneType)),
    MapFeatureKind.ROAD_LINE: (MapTokenType.ROAD_LINE_UNKNOWN, len(RoadLineType)),
    MapFeatureKind.ROAD_EDGE: (MapTokenType.ROAD_EDGE_UNKNOWN, len(RoadEdgeType)),
    MapFeatureKind.CROSSWALK: (MapTokenType.CROSSWALK, 1),
    MapFeatureKind.SPEED_BUMP: (MapTokenType.SPEED_BUMP, 1),
    MapFeatureKind.DRIVEWAY: (MapTokenType.DRIVEWAY, 1),
    MapFeatureKind.STOP_SIGN: (MapTokenType.STOP_SIGN, 1),
}

_MAX_SUBTYPE = 16
_TABLE = np.zeros((len(MapFeatureKind), _MAX_SUBTYPE), dtype=np.int64)
for _kind, (_base, _count) in _BASE.items():
    for _sub in range(_MAX_SUBTYPE):
        _TABLE[int(_kind), _sub] = int(_base) + (_sub if _sub < _count else 0)

#: number of token ids (embedding table size)
NUM_MAP_TOKEN_TYPES = len(MapTokenType)


def map_token_types(kinds: np.ndarray, subtypes: np.ndarray) -> np.ndarray:
    """``[N]`` int64 :class:`MapTokenType` of features with ``kinds`` / ``subtypes`` ``[N]``."""
    k = np.asarray(kinds, dtype=np.int64)
    s = np.asarray(subtypes, dtype=np.int64)
    s = np.where((s >= 0) & (s < _MAX_SUBTYPE), s, 0)
    return _TABLE[k, s]


def is_lane_token(token: np.ndarray) -> np.ndarray:
    """True where ``token`` is one of the ``LANE_*`` ids."""
    t = np.asarray(token)
    return (t >= MapTokenType.LANE_UNDEFINED) & (t <= MapTokenType.LANE_BIKE)


def is_road_edge_token(token: np.ndarray) -> np.ndarray:
    """True where ``token`` is one of the ``ROAD_EDGE_*`` ids."""
    t = np.asarray(token)
    return (t >= MapTokenType.ROAD_EDGE_UNKNOWN) & (t <= MapTokenType.ROAD_EDGE_MEDIAN)
