"""WOMD protobuf messages built at runtime from descriptors: no protoc, no generated code, no TensorFlow.

The schemas are transcribed field for field (names, numbers, types, labels, enums, ``packed``
options) from the public definitions in ``waymo-research/waymo-open-dataset``:

* ``waymo_open_dataset/protos/map.proto``: ``MapFeature`` and its oneof (``LaneCenter``, ``RoadLine``,
  ``RoadEdge``, ``StopSign``, ``Crosswalk``, ``SpeedBump``, ``Driveway``), ``MapPoint``,
  ``TrafficSignalLaneState``, ``DynamicState``, ``Map``;
* ``waymo_open_dataset/protos/scenario.proto``: ``Scenario``, ``Track``, ``ObjectState``,
  ``DynamicMapState``, ``RequiredPrediction``;
* ``waymo_open_dataset/protos/compressed_lidar.proto`` and ``camera_tokens.proto`` (Scenario fields 12
  and 13), with the messages they need from ``waymo_open_dataset/dataset.proto`` (``CameraName``,
  ``LaserName``, ``Transform``, ``LaserCalibration``);
* ``waymo_open_dataset/protos/sim_agents_submission.proto``: ``SimAgentsChallengeSubmission``,
  ``ScenarioRollouts``, ``JointScene``, ``SimulatedTrajectory``;

and from TensorFlow's ``tensorflow/core/example/feature.proto`` and ``example.proto`` (``Example``,
``SequenceExample``, ``Features``, ``Feature``, ...), for the WOMD tf.Example motion records.

The messages live in a private :class:`~google.protobuf.descriptor_pool.DescriptorPool`, so they never
clash with an installed ``waymo_open_dataset`` or ``tensorflow`` package. Serialised bytes are
interchangeable with the official classes.

Use :func:`parse_scenario`, :func:`parse_example`, :func:`parse_submission` (or
:func:`read_submission` for a ``.binproto`` file) and :func:`message_class` for anything else.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.internal import api_implementation
from google.protobuf.message import DecodeError, Message

from prosim.errors import FormatError

log = logging.getLogger(__name__)
if api_implementation.Type() == "python":  # pragma: no cover - depends on the installed protobuf
    log.warning(
        "protobuf uses its pure-Python backend; WOMD parsing will be many times slower. "
        "Install a protobuf wheel with the upb backend (protobuf>=4.21 on a supported platform)."
    )

__all__ = [
    "POOL",
    "WOMD_EXAMPLE_MARKER_KEYS",
    "WOMD_PACKAGE",
    "Example",
    "Scenario",
    "SimAgentsChallengeSubmission",
    "is_womd_example",
    "message_class",
    "parse_example",
    "parse_scenario",
    "parse_submission",
    "read_submission",
]

WOMD_PACKAGE = "waymo.open_dataset"
_FDP = descriptor_pb2.FieldDescriptorProto

_SCALARS = {
    "double": _FDP.TYPE_DOUBLE,
    "float": _FDP.TYPE_FLOAT,
    "int64": _FDP.TYPE_INT64,
    "uint64": _FDP.TYPE_UINT64,
    "int32": _FDP.TYPE_INT32,
    "uint32": _FDP.TYPE_UINT32,
    "sint32": _FDP.TYPE_SINT32,
    "sint64": _FDP.TYPE_SINT64,
    "bool": _FDP.TYPE_BOOL,
    "string": _FDP.TYPE_STRING,
    "bytes": _FDP.TYPE_BYTES,
}
_LABELS = {"optional": _FDP.LABEL_OPTIONAL, "repeated": _FDP.LABEL_REPEATED}

# --- a tiny schema DSL -------------------------------------------------------------------------------
# field:   (label, type, name, number[, flags])   type: scalar name, "msg:<Full.Name>" or "enum:<Full.Name>"
#          flags: "packed", "oneof:<name>", "deprecated"
# message: ("Name", [fields], {"enums": [...], "messages": [...], "reserved": [...], "map_entry": bool})
# enum:    ("Name", [("VALUE", number), ...])


def _field(spec: tuple, package: str, oneofs: list[str]) -> descriptor_pb2.FieldDescriptorProto:
    label, ftype, name, number, *flags = spec
    f = _FDP(name=name, number=number, label=_LABELS[label])
    if ftype in _SCALARS:
        f.type = _SCALARS[ftype]
    else:
        kind, _, type_name = ftype.partition(":")
        f.type = _FDP.TYPE_MESSAGE if kind == "msg" else _FDP.TYPE_ENUM
        f.type_name = type_name if type_name.startswith(".") else f".{package}.{type_name}"
    for flag in flags:
        if flag == "packed":
            f.options.packed = True
        elif flag == "deprecated":
            f.options.deprecated = True
        elif flag.startswith("oneof:"):
            group = flag.split(":", 1)[1]
            if group not in oneofs:
                oneofs.append(group)
            f.oneof_index = oneofs.index(group)
        else:  # pragma: no cover - schema typo
            raise ValueError(f"unknown field flag {flag!r}")
    return f


def _enum(spec: tuple) -> descriptor_pb2.EnumDescriptorProto:
    name, values = spec
    e = descriptor_pb2.EnumDescriptorProto(name=name)
    for value_name, number in values:
        e.value.add(name=value_name, number=number)
    return e


def _message(spec: tuple, package: str) -> descriptor_pb2.DescriptorProto:
    name, fields, *rest = spec
    extra: dict[str, Any] = rest[0] if rest else {}
    m = descriptor_pb2.DescriptorProto(name=name)
    oneofs: list[str] = []
    for field_spec in fields:
        m.field.append(_field(field_spec, package, oneofs))
    for group in oneofs:
        m.oneof_decl.add(name=group)
    for enum_spec in extra.get("enums", ()):
        m.enum_type.append(_enum(enum_spec))
    for nested in extra.get("messages", ()):
        m.nested_type.append(_message(nested, package))
    for number in extra.get("reserved", ()):
        m.reserved_range.add(start=number, end=number + 1)
    if extra.get("map_entry"):
        m.options.map_entry = True
    return m


def _file(
    name: str, package: str, syntax: str, deps: Sequence[str], messages: Sequence[tuple]
) -> descriptor_pb2.FileDescriptorProto:
    fd = descriptor_pb2.FileDescriptorProto(name=name, package=package, syntax=syntax)
    fd.dependency.extend(deps)
    for spec in messages:
        fd.message_type.append(_message(spec, package))
    return fd


# --- waymo_open_dataset/dataset.proto (only the messages the Scenario schema needs) ---------------------
_DATASET = _file(
    "waymo_open_dataset/dataset.proto",
    WOMD_PACKAGE,
    "proto2",
    [],
    [
        (
            "CameraName",
            [],
            {
                "enums": [
                    (
                        "Name",
                        [
                            ("UNKNOWN", 0),
                            ("FRONT", 1),
                            ("FRONT_LEFT", 2),
                            ("FRONT_RIGHT", 3),
                            ("SIDE_LEFT", 4),
                            ("SIDE_RIGHT", 5),
                            ("REAR_LEFT", 6),
                            ("REAR", 7),
                            ("REAR_RIGHT", 8),
                        ],
                    )
                ]
            },
        ),
        (
            "LaserName",
            [],
            {
                "enums": [
                    (
                        "Name",
                        [
                            ("UNKNOWN", 0),
                            ("TOP", 1),
                            ("FRONT", 2),
                            ("SIDE_LEFT", 3),
                            ("SIDE_RIGHT", 4),
                            ("REAR", 5),
                        ],
                    )
                ]
            },
        ),
        ("Transform", [("repeated", "double", "transform", 1)]),
        (
            "LaserCalibration",
            [
                ("optional", "enum:LaserName.Name", "name", 1),
                ("repeated", "double", "beam_inclinations", 2),
                ("optional", "double", "beam_inclination_min", 3),
                ("optional", "double", "beam_inclination_max", 4),
                ("optional", "msg:Transform", "extrinsic", 5),
            ],
        ),
    ],
)

# --- waymo_open_dataset/protos/map.proto --------------------------------------------------------------
_MAP = _file(
    "waymo_open_dataset/protos/map.proto",
    WOMD_PACKAGE,
    "proto2",
    [],
    [
        (
            "Map",
            [
                ("repeated", "msg:MapFeature", "map_features", 1),
                ("repeated", "msg:DynamicState", "dynamic_states", 2),
            ],
        ),
        (
            "DynamicState",
            [
                ("optional", "double", "timestamp_seconds", 1),
                ("repeated", "msg:TrafficSignalLaneState", "lane_states", 2),
            ],
        ),
        (
            "TrafficSignalLaneState",
            [
                ("optional", "int64", "lane", 1),
                ("optional", "enum:TrafficSignalLaneState.State", "state", 2),
                ("optional", "msg:MapPoint", "stop_point", 3),
            ],
            {
                "enums": [
                    (
                        "State",
                        [
                            ("LANE_STATE_UNKNOWN", 0),
                            ("LANE_STATE_ARROW_STOP", 1),
                            ("LANE_STATE_ARROW_CAUTION", 2),
                            ("LANE_STATE_ARROW_GO", 3),
                            ("LANE_STATE_STOP", 4),
                            ("LANE_STATE_CAUTION", 5),
                            ("LANE_STATE_GO", 6),
                            ("LANE_STATE_FLASHING_STOP", 7),
                            ("LANE_STATE_FLASHING_CAUTION", 8),
                        ],
                    )
                ]
            },
        ),
        (
            "MapFeature",
            [
                ("optional", "int64", "id", 1),
                ("optional", "msg:LaneCenter", "lane", 3, "oneof:feature_data"),
                ("optional", "msg:RoadLine", "road_line", 4, "oneof:feature_data"),
                ("optional", "msg:RoadEdge", "road_edge", 5, "oneof:feature_data"),
                ("optional", "msg:StopSign", "stop_sign", 7, "oneof:feature_data"),
                ("optional", "msg:Crosswalk", "crosswalk", 8, "oneof:feature_data"),
                ("optional", "msg:SpeedBump", "speed_bump", 9, "oneof:feature_data"),
                ("optional", "msg:Driveway", "driveway", 10, "oneof:feature_data"),
            ],
        ),
        (
            "MapPoint",
            [
                ("optional", "double", "x", 1),
                ("optional", "double", "y", 2),
                ("optional", "double", "z", 3),
            ],
        ),
        (
            "BoundarySegment",
            [
                ("optional", "int32", "lane_start_index", 1),
                ("optional", "int32", "lane_end_index", 2),
                ("optional", "int64", "boundary_feature_id", 3),
                ("optional", "enum:RoadLine.RoadLineType", "boundary_type", 4),
            ],
        ),
        (
            "LaneNeighbor",
            [
                ("optional", "int64", "feature_id", 1),
                ("optional", "int32", "self_start_index", 2),
                ("optional", "int32", "self_end_index", 3),
                ("optional", "int32", "neighbor_start_index", 4),
                ("optional", "int32", "neighbor_end_index", 5),
                ("repeated", "msg:BoundarySegment", "boundaries", 6),
            ],
        ),
        (
            "LaneCenter",
            [
                ("optional", "double", "speed_limit_mph", 1),
                ("optional", "enum:LaneCenter.LaneType", "type", 2),
                ("optional", "bool", "interpolating", 3),
                ("repeated", "msg:MapPoint", "polyline", 8),
                ("repeated", "int64", "entry_lanes", 9, "packed"),
                ("repeated", "int64", "exit_lanes", 10, "packed"),
                ("repeated", "msg:BoundarySegment", "left_boundaries", 13),
                ("repeated", "msg:BoundarySegment", "right_boundaries", 14),
                ("repeated", "msg:LaneNeighbor", "left_neighbors", 11),
                ("repeated", "msg:LaneNeighbor", "right_neighbors", 12),
            ],
            {
                "enums": [
                    (
                        "LaneType",
                        [
                            ("TYPE_UNDEFINED", 0),
                            ("TYPE_FREEWAY", 1),
                            ("TYPE_SURFACE_STREET", 2),
                            ("TYPE_BIKE_LANE", 3),
                        ],
                    )
                ]
            },
        ),
        (
            "RoadEdge",
            [
                ("optional", "enum:RoadEdge.RoadEdgeType", "type", 1),
                ("repeated", "msg:MapPoint", "polyline", 2),
            ],
            {
                "enums": [
                    (
                        "RoadEdgeType",
                        [("TYPE_UNKNOWN", 0), ("TYPE_ROAD_EDGE_BOUNDARY", 1), ("TYPE_ROAD_EDGE_MEDIAN", 2)],
                    )
                ]
            },
        ),
        (
            "RoadLine",
            [
                ("optional", "enum:RoadLine.RoadLineType", "type", 1),
                ("repeated", "msg:MapPoint", "polyline", 2),
            ],
            {
                "enums": [
                    (
                        "RoadLineType",
                        [
                            ("TYPE_UNKNOWN", 0),
                            ("TYPE_BROKEN_SINGLE_WHITE", 1),
                            ("TYPE_SOLID_SINGLE_WHITE", 2),
                            ("TYPE_SOLID_DOUBLE_WHITE", 3),
                            ("TYPE_BROKEN_SINGLE_YELLOW", 4),
                            ("TYPE_BROKEN_DOUBLE_YELLOW", 5),
                            ("TYPE_SOLID_SINGLE_YELLOW", 6),
                            ("TYPE_SOLID_DOUBLE_YELLOW", 7),
                            ("TYPE_PASSING_DOUBLE_YELLOW", 8),
                        ],
                    )
                ]
            },
        ),
        (
            "StopSign",
            [
                ("repeated", "int64", "lane", 1),
                ("optional", "msg:MapPoint", "position", 2),
            ],
        ),
        ("Crosswalk", [("repeated", "msg:MapPoint", "polygon", 1)]),
        ("SpeedBump", [("repeated", "msg:MapPoint", "polygon", 1)]),
        ("Driveway", [("repeated", "msg:MapPoint", "polygon", 1)]),
    ],
)

# --- waymo_open_dataset/protos/compressed_lidar.proto ---------------------------------------------------
_LIDAR = _file(
    "waymo_open_dataset/protos/compressed_lidar.proto",
    WOMD_PACKAGE,
    "proto2",
    ["waymo_open_dataset/dataset.proto"],
    [
        (
            "CompressedRangeImage",
            [
                ("optional", "bytes", "range_image_delta_compressed", 1),
                ("optional", "bytes", "range_image_pose_delta_compressed", 4),
            ],
        ),
        (
            "Metadata",
            [
                ("repeated", "int32", "shape", 1),
                ("repeated", "float", "quant_precision", 2),
            ],
        ),
        (
            "DeltaEncodedData",
            [
                ("repeated", "sint64", "residual", 1, "packed"),
                ("repeated", "uint32", "mask", 2, "packed"),
                ("optional", "msg:Metadata", "metadata", 3),
            ],
        ),
        (
            "CompressedLaser",
            [
                ("optional", "enum:LaserName.Name", "name", 1),
                ("optional", "msg:CompressedRangeImage", "ri_return1", 2),
                ("optional", "msg:CompressedRangeImage", "ri_return2", 3),
            ],
        ),
        (
            "CompressedFrameLaserData",
            [
                ("repeated", "msg:CompressedLaser", "lasers", 1),
                ("repeated", "msg:LaserCalibration", "laser_calibrations", 2),
                ("optional", "msg:Transform", "pose", 3),
            ],
        ),
    ],
)

# --- waymo_open_dataset/protos/camera_tokens.proto ------------------------------------------------------
_CAMERA = _file(
    "waymo_open_dataset/protos/camera_tokens.proto",
    WOMD_PACKAGE,
    "proto2",
    ["waymo_open_dataset/dataset.proto"],
    [
        (
            "CameraTokens",
            [
                ("optional", "enum:CameraName.Name", "camera_name", 1),
                ("repeated", "uint32", "tokens", 2, "packed"),
            ],
        ),
        ("FrameCameraTokens", [("repeated", "msg:CameraTokens", "camera_tokens", 1)]),
    ],
)

# --- waymo_open_dataset/protos/scenario.proto -----------------------------------------------------------
_SCENARIO = _file(
    "waymo_open_dataset/protos/scenario.proto",
    WOMD_PACKAGE,
    "proto2",
    [
        "waymo_open_dataset/protos/camera_tokens.proto",
        "waymo_open_dataset/protos/compressed_lidar.proto",
        "waymo_open_dataset/protos/map.proto",
    ],
    [
        (
            "ObjectState",
            [
                ("optional", "double", "center_x", 2),
                ("optional", "double", "center_y", 3),
                ("optional", "double", "center_z", 4),
                ("optional", "float", "length", 5),
                ("optional", "float", "width", 6),
                ("optional", "float", "height", 7),
                ("optional", "float", "heading", 8),
                ("optional", "float", "velocity_x", 9),
                ("optional", "float", "velocity_y", 10),
                ("optional", "bool", "valid", 11),
            ],
        ),
        (
            "Track",
            [
                ("optional", "int32", "id", 1),
                ("optional", "enum:Track.ObjectType", "object_type", 2),
                ("repeated", "msg:ObjectState", "states", 3),
            ],
            {
                "enums": [
                    (
                        "ObjectType",
                        [
                            ("TYPE_UNSET", 0),
                            ("TYPE_VEHICLE", 1),
                            ("TYPE_PEDESTRIAN", 2),
                            ("TYPE_CYCLIST", 3),
                            ("TYPE_OTHER", 4),
                        ],
                    )
                ]
            },
        ),
        ("DynamicMapState", [("repeated", "msg:TrafficSignalLaneState", "lane_states", 1)]),
        (
            "RequiredPrediction",
            [
                ("optional", "int32", "track_index", 1),
                ("optional", "enum:RequiredPrediction.DifficultyLevel", "difficulty", 2),
            ],
            {"enums": [("DifficultyLevel", [("NONE", 0), ("LEVEL_1", 1), ("LEVEL_2", 2)])]},
        ),
        (
            "Scenario",
            [
                ("optional", "string", "scenario_id", 5),
                ("repeated", "double", "timestamps_seconds", 1),
                ("optional", "int32", "current_time_index", 10),
                ("repeated", "msg:Track", "tracks", 2),
                ("repeated", "msg:DynamicMapState", "dynamic_map_states", 7),
                ("repeated", "msg:MapFeature", "map_features", 8),
                ("optional", "int32", "sdc_track_index", 6),
                ("repeated", "int32", "objects_of_interest", 4),
                ("repeated", "msg:RequiredPrediction", "tracks_to_predict", 11),
                ("repeated", "msg:CompressedFrameLaserData", "compressed_frame_laser_data", 12),
                ("repeated", "msg:FrameCameraTokens", "frame_camera_tokens", 13),
            ],
            {"reserved": [9]},
        ),
    ],
)

# --- waymo_open_dataset/protos/sim_agents_submission.proto ----------------------------------------------
_SUBMISSION = _file(
    "waymo_open_dataset/protos/sim_agents_submission.proto",
    WOMD_PACKAGE,
    "proto2",
    [],
    [
        (
            "SimulatedTrajectory",
            [
                ("repeated", "float", "center_x", 2, "packed"),
                ("repeated", "float", "center_y", 3, "packed"),
                ("repeated", "float", "center_z", 4, "packed"),
                ("repeated", "float", "heading", 5, "packed"),
                ("optional", "int32", "object_id", 6),
            ],
        ),
        ("JointScene", [("repeated", "msg:SimulatedTrajectory", "simulated_trajectories", 1)]),
        (
            "ScenarioRollouts",
            [
                ("optional", "string", "scenario_id", 1),
                ("repeated", "msg:JointScene", "joint_scenes", 2),
            ],
        ),
        (
            "SimAgentsChallengeSubmission",
            [
                ("repeated", "msg:ScenarioRollouts", "scenario_rollouts", 1),
                ("optional", "enum:SimAgentsChallengeSubmission.SubmissionType", "submission_type", 2),
                ("optional", "string", "account_name", 3),
                ("optional", "string", "unique_method_name", 4),
                ("repeated", "string", "authors", 5),
                ("optional", "string", "affiliation", 6),
                ("optional", "string", "description", 7),
                ("optional", "string", "method_link", 8),
                ("optional", "bool", "uses_lidar_data", 9),
                ("optional", "bool", "uses_camera_data", 10),
                ("optional", "bool", "uses_public_model_pretraining", 11),
                ("repeated", "string", "public_model_names", 13),
                ("optional", "string", "num_model_parameters", 12),
                ("optional", "bool", "acknowledge_complies_with_closed_loop_requirement", 14),
            ],
            {"enums": [("SubmissionType", [("UNKNOWN", 0), ("SIM_AGENTS_SUBMISSION", 1)])]},
        ),
    ],
)

# --- tensorflow/core/example/feature.proto and example.proto (proto3) ----------------------------------
_TF = "tensorflow"
_FEATURE = _file(
    "tensorflow/core/example/feature.proto",
    _TF,
    "proto3",
    [],
    [
        ("BytesList", [("repeated", "bytes", "value", 1)]),
        ("FloatList", [("repeated", "float", "value", 1, "packed")]),
        ("Int64List", [("repeated", "int64", "value", 1, "packed")]),
        (
            "Feature",
            [
                ("optional", "msg:BytesList", "bytes_list", 1, "oneof:kind"),
                ("optional", "msg:FloatList", "float_list", 2, "oneof:kind"),
                ("optional", "msg:Int64List", "int64_list", 3, "oneof:kind"),
            ],
        ),
        (
            "Features",
            [("repeated", "msg:Features.FeatureEntry", "feature", 1)],
            {
                "messages": [
                    (
                        "FeatureEntry",
                        [("optional", "string", "key", 1), ("optional", "msg:Feature", "value", 2)],
                        {"map_entry": True},
                    )
                ]
            },
        ),
        ("FeatureList", [("repeated", "msg:Feature", "feature", 1)]),
        (
            "FeatureLists",
            [("repeated", "msg:FeatureLists.FeatureListEntry", "feature_list", 1)],
            {
                "messages": [
                    (
                        "FeatureListEntry",
                        [("optional", "string", "key", 1), ("optional", "msg:FeatureList", "value", 2)],
                        {"map_entry": True},
                    )
                ]
            },
        ),
    ],
)
_EXAMPLE = _file(
    "tensorflow/core/example/example.proto",
    _TF,
    "proto3",
    ["tensorflow/core/example/feature.proto"],
    [
        ("Example", [("optional", "msg:Features", "features", 1)]),
        (
            "SequenceExample",
            [
                ("optional", "msg:Features", "context", 1),
                ("optional", "msg:FeatureLists", "feature_lists", 2),
            ],
        ),
    ],
)

# --- prosim's wire views (internal) -----------------------------------------------------------------
# Wire-compatible views of Scenario used by the fast loader: the same field numbers, but the repeated
# ObjectState / MapPoint submessages are read as raw ``bytes`` (a length-delimited submessage and a
# bytes field share one wire encoding) so that :mod:`prosim.io.womd` decodes them with numpy, and
# enum fields are read as int32 so that out-of-range values are seen instead of hidden in unknown
# fields. Fields the loader does not need (lidar, camera tokens, lane boundaries) are skipped.
WIRE_PACKAGE = "prosim.womd_wire"
_WIRE = _file(
    "prosim/womd_wire.proto",
    WIRE_PACKAGE,
    "proto2",
    [],
    [
        ("ScenarioHeader", [("optional", "string", "scenario_id", 5)]),
        (
            "Track",
            [
                ("optional", "int32", "id", 1),
                ("optional", "int32", "object_type", 2),
                ("repeated", "bytes", "states", 3),
            ],
        ),
        (
            "LaneState",
            [
                ("optional", "int64", "lane", 1),
                ("optional", "int32", "state", 2),
                ("optional", "bytes", "stop_point", 3),
            ],
        ),
        ("DynamicMapState", [("repeated", "msg:LaneState", "lane_states", 1)]),
        ("RequiredPrediction", [("optional", "int32", "track_index", 1)]),
        ("LaneNeighbor", [("optional", "int64", "feature_id", 1)]),
        (
            "Lane",
            [
                ("optional", "double", "speed_limit_mph", 1),
                ("optional", "int32", "type", 2),
                ("repeated", "bytes", "polyline", 8),
                ("repeated", "int64", "entry_lanes", 9, "packed"),
                ("repeated", "int64", "exit_lanes", 10, "packed"),
                ("repeated", "msg:LaneNeighbor", "left_neighbors", 11),
                ("repeated", "msg:LaneNeighbor", "right_neighbors", 12),
            ],
        ),
        ("Line", [("optional", "int32", "type", 1), ("repeated", "bytes", "polyline", 2)]),
        ("StopSign", [("repeated", "int64", "lane", 1), ("optional", "bytes", "position", 2)]),
        ("Polygon", [("repeated", "bytes", "polygon", 1)]),
        (
            "MapFeature",
            [
                ("optional", "int64", "id", 1),
                ("optional", "msg:Lane", "lane", 3, "oneof:feature_data"),
                ("optional", "msg:Line", "road_line", 4, "oneof:feature_data"),
                ("optional", "msg:Line", "road_edge", 5, "oneof:feature_data"),
                ("optional", "msg:StopSign", "stop_sign", 7, "oneof:feature_data"),
                ("optional", "msg:Polygon", "crosswalk", 8, "oneof:feature_data"),
                ("optional", "msg:Polygon", "speed_bump", 9, "oneof:feature_data"),
                ("optional", "msg:Polygon", "driveway", 10, "oneof:feature_data"),
            ],
        ),
        (
            "Scenario",
            [
                ("optional", "string", "scenario_id", 5),
                ("repeated", "double", "timestamps_seconds", 1),
                ("optional", "int32", "current_time_index", 10),
                ("repeated", "msg:Track", "tracks", 2),
                ("repeated", "msg:DynamicMapState", "dynamic_map_states", 7),
                ("repeated", "msg:MapFeature", "map_features", 8),
                ("optional", "int32", "sdc_track_index", 6),
                ("repeated", "int32", "objects_of_interest", 4),
                ("repeated", "msg:RequiredPrediction", "tracks_to_predict", 11),
            ],
        ),
    ],
)

#: The private descriptor pool holding every message above.
POOL = descriptor_pool.DescriptorPool()
for _fd in (_DATASET, _MAP, _LIDAR, _CAMERA, _SCENARIO, _SUBMISSION, _FEATURE, _EXAMPLE, _WIRE):
    POOL.Add(_fd)

_CLASSES: dict[str, type[Message]] = {}


def message_class(full_name: str) -> type[Message]:
    """The message class for ``full_name`` (e.g. ``"waymo.open_dataset.Track"``, ``"tensorflow.Example"``).

    A bare name (``"Scenario"``) is looked up in the ``waymo.open_dataset`` package.
    """
    name = full_name if "." in full_name else f"{WOMD_PACKAGE}.{full_name}"
    cls = _CLASSES.get(name)
    if cls is None:
        cls = message_factory.GetMessageClass(POOL.FindMessageTypeByName(name))
        _CLASSES[name] = cls
    return cls


Scenario = message_class("waymo.open_dataset.Scenario")
MapFeature = message_class("waymo.open_dataset.MapFeature")
Track = message_class("waymo.open_dataset.Track")
ObjectState = message_class("waymo.open_dataset.ObjectState")
SimAgentsChallengeSubmission = message_class("waymo.open_dataset.SimAgentsChallengeSubmission")
ScenarioRollouts = message_class("waymo.open_dataset.ScenarioRollouts")
JointScene = message_class("waymo.open_dataset.JointScene")
SimulatedTrajectory = message_class("waymo.open_dataset.SimulatedTrajectory")
Example = message_class("tensorflow.Example")
MapPoint = message_class("waymo.open_dataset.MapPoint")
#: Internal wire views (see ``_WIRE``): Scenario with ObjectState / MapPoint as raw bytes.
ScenarioWire = message_class(f"{WIRE_PACKAGE}.Scenario")
ScenarioHeader = message_class(f"{WIRE_PACKAGE}.ScenarioHeader")


def _parse(
    cls: type[Message], data: bytes, what: str, path: str | os.PathLike[str] | None, record: int | None
) -> Any:
    msg = cls()
    try:
        msg.ParseFromString(data)
    except (DecodeError, RuntimeError, ValueError) as err:
        raise FormatError(
            f"payload is not a valid {what} protobuf ({err})", path=path, record=record
        ) from None
    return msg


def parse_scenario(data: bytes, path: str | os.PathLike[str] | None = None, record: int | None = None) -> Any:
    """Parse a serialised ``waymo.open_dataset.Scenario``; :class:`FormatError` if it does not decode.

    Decoding is the wire-format check only; :mod:`prosim.io.womd` checks the content.
    """
    return _parse(Scenario, data, "WOMD Scenario", path, record)


def parse_example(data: bytes, path: str | os.PathLike[str] | None = None, record: int | None = None) -> Any:
    """Parse a serialised ``tensorflow.Example``; :class:`FormatError` if it does not decode."""
    return _parse(Example, data, "tf.Example", path, record)


def parse_submission(data: bytes, path: str | os.PathLike[str] | None = None) -> Any:
    """Parse a serialised ``waymo.open_dataset.SimAgentsChallengeSubmission``."""
    return _parse(SimAgentsChallengeSubmission, data, "SimAgentsChallengeSubmission", path, None)


def read_submission(path: str | os.PathLike[str]) -> Any:
    """Read a WOSAC submission ``.binproto`` file (one serialised message, not a TFRecord)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as err:
        raise FormatError(f"cannot read: {err.strerror}", path=p) from None
    msg = parse_submission(data, p)
    if not msg.scenario_rollouts:
        raise FormatError("SimAgentsChallengeSubmission has no scenario_rollouts", path=p)
    return msg


#: features every WOMD tf.Example motion record has (what :func:`is_womd_example` sniffs for)
WOMD_EXAMPLE_MARKER_KEYS = ("roadgraph_samples/xyz", "state/id")


def is_womd_example(payload: bytes) -> bool:
    """True if ``payload`` is a tf.Example with the WOMD motion features (cheap sniff). Here, below both
    readers, so that :mod:`prosim.io.womd` can tell the two record kinds apart without importing
    :mod:`prosim.io.womd_example` (which imports it)."""
    try:
        example = Example.FromString(payload)
    except (DecodeError, ValueError, RuntimeError):
        return False
    features = example.features.feature
    return all(key in features for key in WOMD_EXAMPLE_MARKER_KEYS)
