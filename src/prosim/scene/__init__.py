"""The scene model: :class:`Scene`, :class:`Agents`, :class:`RoadMap`, :class:`SignalStates`, enums,
and coordinate frames (:mod:`prosim.scene.frames`). Depends on nothing else in prosim."""

from prosim.scene.build import MapBuilder, make_scene
from prosim.scene.scene import (
    DEFAULT_DT,
    SYNTHETIC_FORMAT,
    WOMD_CURRENT_INDEX,
    Agents,
    RoadMap,
    Scene,
    SceneFrame,
    SceneSource,
    SignalStates,
    wrap_angle,
)
from prosim.scene.types import (
    AgentType,
    LaneType,
    MapFeatureKind,
    MapRelation,
    RoadEdgeType,
    RoadLineType,
    SignalState,
)

__all__ = [
    "DEFAULT_DT",
    "WOMD_CURRENT_INDEX",
    "Agents",
    "RoadMap",
    "Scene",
    "SceneFrame",
    "SceneSource",
    "SYNTHETIC_FORMAT",
    "SignalStates",
    "wrap_angle",
    "MapBuilder",
    "make_scene",
    "AgentType",
    "LaneType",
    "MapFeatureKind",
    "MapRelation",
    "RoadEdgeType",
    "RoadLineType",
    "SignalState",
]
