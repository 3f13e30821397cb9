"""Runtime-built WOMD / tf.Example schemas: field numbers, coverage of real records, submissions."""

from __future__ import annotations

from pathlib import Path

import pytest
from google.protobuf import descriptor_pool

from prosim.errors import FormatError
from prosim.io import womd_proto as wp
from prosim.io.tfrecord import iter_records

# (message, field) -> number, transcribed from the public scenario.proto / map.proto /
# sim_agents_submission.proto (waymo-research/waymo-open-dataset) and tensorflow's example.proto.
FIELD_NUMBERS = {
    "Scenario": {
        "scenario_id": 5,
        "timestamps_seconds": 1,
        "current_time_index": 10,
        "tracks": 2,
        "dynamic_map_states": 7,
        "map_features": 8,
        "sdc_track_index": 6,
        "objects_of_interest": 4,
        "tracks_to_predict": 11,
        "compressed_frame_laser_data": 12,
        "frame_camera_tokens": 13,
    },
    "ObjectState": {
        "center_x": 2,
        "center_y": 3,
        "center_z": 4,
        "length": 5,
        "width": 6,
        "height": 7,
        "heading": 8,
        "velocity_x": 9,
        "velocity_y": 10,
        "valid": 11,
    },
    "Track": {"id": 1, "object_type": 2, "states": 3},
    "MapFeature": {
        "id": 1,
        "lane": 3,
        "road_line": 4,
        "road_edge": 5,
        "stop_sign": 7,
        "crosswalk": 8,
        "speed_bump": 9,
        "driveway": 10,
    },
    "LaneCenter": {
        "speed_limit_mph": 1,
        "type": 2,
        "interpolating": 3,
        "polyline": 8,
        "entry_lanes": 9,
        "exit_lanes": 10,
        "left_boundaries": 13,
        "right_boundaries": 14,
        "left_neighbors": 11,
        "right_neighbors": 12,
    },
    "TrafficSignalLaneState": {"lane": 1, "state": 2, "stop_point": 3},
    "SimulatedTrajectory": {"center_x": 2, "center_y": 3, "center_z": 4, "heading": 5, "object_id": 6},
    "ScenarioRollouts": {"scenario_id": 1, "joint_scenes": 2},
    "SimAgentsChallengeSubmission": {
        "scenario_rollouts": 1,
        "submission_type": 2,
        "unique_method_name": 4,
        "num_model_parameters": 12,
        "acknowledge_complies_with_closed_loop_requirement": 14,
    },
    "tensorflow.Example": {"features": 1},
    "tensorflow.Feature": {"bytes_list": 1, "float_list": 2, "int64_list": 3},
}
ENUMS = {
    "Track.ObjectType": ["TYPE_UNSET", "TYPE_VEHICLE", "TYPE_PEDESTRIAN", "TYPE_CYCLIST", "TYPE_OTHER"],
    "LaneCenter.LaneType": ["TYPE_UNDEFINED", "TYPE_FREEWAY", "TYPE_SURFACE_STREET", "TYPE_BIKE_LANE"],
    "RoadEdge.RoadEdgeType": ["TYPE_UNKNOWN", "TYPE_ROAD_EDGE_BOUNDARY", "TYPE_ROAD_EDGE_MEDIAN"],
    "TrafficSignalLaneState.State": [
        "LANE_STATE_UNKNOWN",
        "LANE_STATE_ARROW_STOP",
        "LANE_STATE_ARROW_CAUTION",
        "LANE_STATE_ARROW_GO",
        "LANE_STATE_STOP",
        "LANE_STATE_CAUTION",
        "LANE_STATE_GO",
        "LANE_STATE_FLASHING_STOP",
        "LANE_STATE_FLASHING_CAUTION",
    ],
}


@pytest.mark.parametrize("message", sorted(FIELD_NUMBERS))
def test_field_numbers(message: str) -> None:
    desc = wp.message_class(message).DESCRIPTOR
    assert {f.name: f.number for f in desc.fields if f.name in FIELD_NUMBERS[message]} == FIELD_NUMBERS[
        message
    ]


@pytest.mark.parametrize("enum", sorted(ENUMS))
def test_enums(enum: str) -> None:
    desc = wp.POOL.FindEnumTypeByName(f"waymo.open_dataset.{enum}")
    assert [v.name for v in sorted(desc.values, key=lambda v: v.number)] == ENUMS[enum]
    assert [v.number for v in sorted(desc.values, key=lambda v: v.number)] == list(range(len(ENUMS[enum])))


def test_map_feature_oneof() -> None:
    desc = wp.MapFeature.DESCRIPTOR
    assert [f.name for f in desc.oneofs_by_name["feature_data"].fields] == [
        "lane",
        "road_line",
        "road_edge",
        "stop_sign",
        "crosswalk",
        "speed_bump",
        "driveway",
    ]


def test_private_pool() -> None:
    default = descriptor_pool.Default()
    with pytest.raises(KeyError):
        default.FindMessageTypeByName("prosim.womd_wire.Scenario")


def _unknown_anywhere(msg) -> list[str]:
    """``message.field_number`` of every unknown field that carries data.

    (``womd_scenario_input.tfrecord`` holds an empty length-delimited field 3 at the top level, a field
    number the public Scenario does not define; empty unknown fields carry nothing and are allowed.)
    """
    from google.protobuf import unknown_fields

    found = [
        f"{msg.DESCRIPTOR.full_name}.{f.field_number}"
        for f in unknown_fields.UnknownFieldSet(msg)
        if not (f.wire_type == 2 and len(f.data) == 0)
    ]
    for fd, value in msg.ListFields():
        if fd.message_type is None:
            continue
        if fd.message_type.GetOptions().map_entry:
            items = (
                [v for v in value.values()] if fd.message_type.fields_by_name["value"].message_type else []
            )
        elif hasattr(value, "ListFields"):
            items = [value]
        else:
            items = list(value)
        for item in items:
            found.extend(_unknown_anywhere(item))
    return found


@pytest.mark.data
@pytest.mark.parametrize("name", ["motion_data_one_scenario.tfrecord", "womd_scenario_input.tfrecord"])
def test_schema_covers_real_scenarios(womd_dir: Path, name: str) -> None:
    payload = next(iter_records(womd_dir / name))
    msg = wp.parse_scenario(payload)
    assert _unknown_anywhere(msg) == []
    again = wp.parse_scenario(msg.SerializeToString())
    assert again == msg
    wire = wp.ScenarioWire.FromString(payload)  # the loader's wire view reads the same values
    assert wire.scenario_id == msg.scenario_id and len(wire.tracks) == len(msg.tracks)
    assert wp.ObjectState.FromString(wire.tracks[0].states[0]) == msg.tracks[0].states[0]


@pytest.mark.data
def test_schema_covers_real_example(womd_dir: Path) -> None:
    payload = next(iter_records(womd_dir / "motion_data_one_example.tfrecord"))
    ex = wp.parse_example(payload)
    assert _unknown_anywhere(ex) == []
    assert len(ex.features.feature["roadgraph_samples/xyz"].float_list.value) == 60000


@pytest.mark.data
def test_submission(womd_dir: Path) -> None:
    sub = wp.read_submission(womd_dir / "sim_agents_test_submission.binproto")
    assert _unknown_anywhere(sub) == []
    assert len(sub.scenario_rollouts) == 1
    rollouts = sub.scenario_rollouts[0]
    assert rollouts.scenario_id == "637f20cafde22ff8"
    assert len(rollouts.joint_scenes) == 32
    for scene in rollouts.joint_scenes:
        assert len(scene.simulated_trajectories) == 50
        assert {len(t.center_x) for t in scene.simulated_trajectories} == {80}
    assert wp.parse_submission(sub.SerializeToString()) == sub


def test_parse_errors(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="not a valid WOMD Scenario protobuf"):
        wp.parse_scenario(b"\xff\xff\xff\xff", path="p", record=3)
    with pytest.raises(FormatError, match="p, record 3: payload is not a valid tf.Example"):
        wp.parse_example(b"\x0a\x05\x01", path="p", record=3)
    empty = tmp_path / "empty.binproto"
    empty.write_bytes(b"")
    with pytest.raises(FormatError, match="no scenario_rollouts"):
        wp.read_submission(empty)
    with pytest.raises(FormatError, match="cannot read"):
        wp.read_submission(tmp_path / "missing.binproto")
