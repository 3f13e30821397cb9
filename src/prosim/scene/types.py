"""Enumerations of the scene model.

The integer values follow the public Waymo Open Motion Dataset (WOMD) protos (``scenario.proto`` and
``map.proto``) wherever WOMD defines the concept, so WOMD data maps one to one and other sources are
translated into the WOMD vocabulary.
"""

from __future__ import annotations

from enum import IntEnum


class AgentType(IntEnum):
    """Agent category (WOMD ``Track.ObjectType``; WOMD's ``TYPE_UNSET`` is read as ``OTHER``)."""

    VEHICLE = 1
    PEDESTRIAN = 2
    CYCLIST = 3
    OTHER = 4


class MapFeatureKind(IntEnum):
    """Which kind of map element a polyline is (the ``oneof`` of WOMD ``MapFeature``)."""

    LANE = 0
    ROAD_LINE = 1
    ROAD_EDGE = 2
    CROSSWALK = 3
    SPEED_BUMP = 4
    DRIVEWAY = 5
    STOP_SIGN = 6


class LaneType(IntEnum):
    """WOMD ``LaneCenter.LaneType``."""

    UNDEFINED = 0
    FREEWAY = 1
    SURFACE_STREET = 2
    BIKE_LANE = 3


class RoadLineType(IntEnum):
    """WOMD ``RoadLine.RoadLineType``."""

    UNKNOWN = 0
    BROKEN_SINGLE_WHITE = 1
    SOLID_SINGLE_WHITE = 2
    SOLID_DOUBLE_WHITE = 3
    BROKEN_SINGLE_YELLOW = 4
    BROKEN_DOUBLE_YELLOW = 5
    SOLID_SINGLE_YELLOW = 6
    SOLID_DOUBLE_YELLOW = 7
    PASSING_DOUBLE_YELLOW = 8


class RoadEdgeType(IntEnum):
    """WOMD ``RoadEdge.RoadEdgeType``."""

    UNKNOWN = 0
    BOUNDARY = 1
    MEDIAN = 2


class SignalState(IntEnum):
    """WOMD ``TrafficSignalLaneState.State``."""

    UNKNOWN = 0
    ARROW_STOP = 1
    ARROW_CAUTION = 2
    ARROW_GO = 3
    STOP = 4
    CAUTION = 5
    GO = 6
    FLASHING_STOP = 7
    FLASHING_CAUTION = 8


class MapRelation(IntEnum):
    """Relation of a map edge ``(src, dst)`` between two map features (indices into the map arrays).

    ENTRY: ``dst`` is a lane that enters ``src`` (a predecessor).  EXIT: ``dst`` is a lane ``src`` exits
    into (a successor).  LEFT_NEIGHBOR / RIGHT_NEIGHBOR: ``dst`` is the lane to the left / right of
    ``src``.  STOP_CONTROLS: ``src`` is a stop sign that controls lane ``dst``.
    """

    ENTRY = 0
    EXIT = 1
    LEFT_NEIGHBOR = 2
    RIGHT_NEIGHBOR = 3
    STOP_CONTROLS = 4


#: Subtype enum of each map feature kind (kinds without subtypes store 0).
SUBTYPE_ENUM: dict[MapFeatureKind, type[IntEnum] | None] = {
    MapFeatureKind.LANE: LaneType,
    MapFeatureKind.ROAD_LINE: RoadLineType,
    MapFeatureKind.ROAD_EDGE: RoadEdgeType,
    MapFeatureKind.CROSSWALK: None,
    MapFeatureKind.SPEED_BUMP: None,
    MapFeatureKind.DRIVEWAY: None,
    MapFeatureKind.STOP_SIGN: None,
}
