"""WOMD Scenario TFRecord loader.

Expected counts come from an independent protobuf wire-format walker (the ``wire`` fixture of
tests/io/conftest.py: it shares no code with prosim's schema or loader), plus the literal numbers of
the two shipped records.
"""

from __future__ import annotations

import math
import pickle
import struct
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from prosim.errors import FormatError, ProsimError
from prosim.io import detect_format, load_scene, open_source
from prosim.io import womd_proto as wp
from prosim.io.tfrecord import iter_records, write_tfrecord
from prosim.io.womd import MPH_TO_MPS, WomdScenarioReader, scenario_to_scene
from prosim.scene import AgentType, MapFeatureKind, MapRelation, Scene, wrap_angle

pytestmark = pytest.mark.data  # every test reads the shipped WOMD records

FILES = ("motion_data_one_scenario.tfrecord", "womd_scenario_input.tfrecord")

_KIND_FIELDS = {
    3: "lane",
    4: "road_line",
    5: "road_edge",
    7: "stop_sign",
    8: "crosswalk",
    9: "speed_bump",
    10: "driveway",
}


def raw_facts(wire, payload: bytes) -> dict:
    """What a correct loader must report, read straight off the wire (``wire``: the walker fixture)."""
    fields, last_int, double, walk = wire.fields, wire.last_int, wire.double, wire.walk
    tracks = fields(payload, 2)
    ts = b"".join(fields(payload, 1))
    types = Counter()
    for tr in tracks:
        t = last_int(tr, 2)
        types[{1: "vehicle", 2: "pedestrian", 3: "cyclist"}.get(t, "other")] += 1
    kinds = Counter()
    for feat in fields(payload, 8):
        present = [f for f, _, _ in walk(feat) if f in _KIND_FIELDS]
        kinds[_KIND_FIELDS[present[-1]]] += 1
    lanes, lanes_on = set(), set()
    dyn = fields(payload, 7)
    for ds in dyn:
        for ls in fields(ds, 1):
            lane, state = last_int(ls, 1), last_int(ls, 2)
            lanes.add(lane)
            if state != 0:
                lanes_on.add(lane)
    sdc = last_int(payload, 6)
    states = fields(tracks[sdc], 3)
    cur = last_int(payload, 10)
    return {
        "scenario_id": fields(payload, 5)[-1].decode(),
        "num_agents": len(tracks),
        "agents_by_type": types,
        "num_steps": len(ts) // 8,
        "timestamps": struct.unpack(f"<{len(ts) // 8}d", ts),
        "current_index": cur,
        "sdc_index": sdc,
        "sdc_id": str(last_int(tracks[sdc], 1)),
        "sdc_xyz": tuple(double(states[cur], n) for n in (2, 3, 4)),
        "map_kinds": kinds,
        "signal_lanes": len(lanes),
        "lanes_with_signal_states": len(lanes_on),
        "dynamic_steps": len(dyn),
        "tracks_to_predict": [last_int(tp, 1) for tp in fields(payload, 11)],
        "objects_of_interest": [v for f, w, v in walk(payload) if f == 4 and w == 0],
        "track_ids": [last_int(tr, 1) for tr in tracks],
    }


@pytest.fixture(scope="module", params=FILES)
def womd_file(request, womd_dir: Path) -> Path:
    return womd_dir / request.param


@pytest.fixture(scope="module")
def payloads(womd_dir: Path) -> dict[str, bytes]:
    return {name: next(iter_records(womd_dir / name)) for name in FILES}


# --- counts --------------------------------------------------------------------------------------


def test_counts_match_independent_wire_walk(womd_file: Path, wire) -> None:
    payload = next(iter_records(womd_file))
    facts = raw_facts(wire, payload)
    assert detect_format(womd_file) == "womd"
    reader = open_source(womd_file)
    assert isinstance(reader, WomdScenarioReader) and len(reader) == 1
    assert reader.scenario_id(0) == facts["scenario_id"]
    scene = reader.load(0)
    s = scene.summary()
    assert s["scenario_id"] == facts["scenario_id"] and s["format"] == "womd" and s["record"] == 0
    assert s["num_agents"] == facts["num_agents"]
    assert s["agents_by_type"] == {
        k: facts["agents_by_type"].get(k, 0) for k in ("vehicle", "pedestrian", "cyclist", "other")
    }
    assert s["num_steps"] == facts["num_steps"]
    assert s["current_index"] == facts["current_index"]
    assert s["sdc_id"] == facts["sdc_id"] and scene.sdc_index == facts["sdc_index"]
    assert s["map_features"] == {
        k.name.lower(): facts["map_kinds"].get(k.name.lower(), 0) for k in MapFeatureKind
    }
    assert scene.signals.num_lanes == facts["signal_lanes"]
    assert s["lanes_with_signal_states"] == facts["lanes_with_signal_states"]
    assert scene.tracks_to_predict.tolist() == facts["tracks_to_predict"]
    assert scene.objects_of_interest.tolist() == [
        facts["track_ids"].index(i) for i in facts["objects_of_interest"]
    ]
    ts = np.array(facts["timestamps"])
    assert scene.dt == pytest.approx((ts[-1] - ts[0]) / (len(ts) - 1), abs=5e-4)
    # positions are in the scene frame: the SDC at current_index is the origin
    assert scene.frame.origin == pytest.approx(facts["sdc_xyz"])
    assert np.allclose(scene.agents.position[scene.sdc_index, scene.current_index], 0.0)
    assert scene.incomplete == ()


def test_literal_counts_of_the_shipped_records(womd_dir: Path) -> None:
    a = load_scene(womd_dir / FILES[0]).summary()
    assert (a["scenario_id"], a["num_agents"], a["num_steps"], a["sdc_id"]) == (
        "637f20cafde22ff8",
        83,
        91,
        "2406",
    )
    assert a["agents_by_type"] == {"vehicle": 70, "pedestrian": 10, "cyclist": 3, "other": 0}
    assert a["map_features"] == {
        "lane": 199,
        "road_line": 59,
        "road_edge": 28,
        "crosswalk": 4,
        "speed_bump": 3,
        "driveway": 0,
        "stop_sign": 8,
    }
    assert a["lanes_with_signal_states"] == 8
    b = load_scene(womd_dir / FILES[1]).summary()
    assert (b["scenario_id"], b["num_agents"], b["sdc_id"]) == ("ee519cf571686d19", 257, "2893")
    assert b["agents_by_type"] == {"vehicle": 189, "pedestrian": 68, "cyclist": 0, "other": 0}
    assert b["map_features"] == {
        "lane": 114,
        "road_line": 12,
        "road_edge": 75,
        "crosswalk": 4,
        "speed_bump": 6,
        "driveway": 0,
        "stop_sign": 4,
    }
    assert b["lanes_with_signal_states"] == 0


# --- values: the fast bulk decoder against the protobuf parser -------------------------------------


def _reference_arrays(msg) -> dict[str, np.ndarray]:
    st = [[s for s in tr.states] for tr in msg.tracks]
    get = lambda name: np.array([[getattr(s, name) for s in row] for row in st], dtype=np.float64)
    return {
        "xyz": np.stack([get("center_x"), get("center_y"), get("center_z")], -1),
        "heading": get("heading"),
        "vel": np.stack([get("velocity_x"), get("velocity_y")], -1),
        "size": np.stack([get("length"), get("width"), get("height")], -1),
        "valid": get("valid").astype(bool),
    }


def test_values_equal_protobuf_parse(womd_file: Path) -> None:
    reader = open_source(womd_file)
    scene = reader.load(0)
    msg = reader.proto(0)
    ref = _reference_arrays(msg)
    valid = ref["valid"]
    origin = np.array(scene.frame.origin)
    ag = scene.agents
    assert (ag.valid == valid).all()
    assert ag.ids == tuple(str(t.id) for t in msg.tracks)
    want_types = [AgentType.OTHER if t.object_type == 0 else t.object_type for t in msg.tracks]
    assert ag.types.tolist() == [int(t) for t in want_types]
    np.testing.assert_allclose(ag.position, np.where(valid[..., None], ref["xyz"] - origin, 0), atol=1e-3)
    np.testing.assert_allclose(ag.velocity, np.where(valid[..., None], ref["vel"], 0), atol=1e-5)
    np.testing.assert_allclose(ag.size, np.where(valid[..., None], ref["size"], 0), atol=1e-5)
    dh = wrap_angle(ag.heading - np.where(valid, ref["heading"], 0))
    assert np.abs(dh).max() < 1e-5
    assert (ag.position[~valid] == 0).all()
    # map: every feature's points, in order
    m = scene.map
    assert m.feature_ids.tolist() == [f.id for f in msg.map_features]
    for idx in np.random.default_rng(0).choice(m.num_features, 40, replace=False):
        feat = msg.map_features[int(idx)]
        kind = feat.WhichOneof("feature_data")
        sub = getattr(feat, kind)
        pts = (
            [sub.position]
            if kind == "stop_sign"
            else list(
                getattr(sub, "polygon" if kind in ("crosswalk", "speed_bump", "driveway") else "polyline")
            )
        )
        ref_pts = np.array([[p.x, p.y, p.z] for p in pts]) - origin
        if (
            kind in ("crosswalk", "speed_bump", "driveway")
            and len(ref_pts) > 1
            and (ref_pts[0] == ref_pts[-1]).all()
        ):
            ref_pts = ref_pts[:-1]
        np.testing.assert_allclose(m.polyline(int(idx)), ref_pts, atol=1e-3)


def test_map_types_speed_and_connectivity(payloads: dict[str, bytes]) -> None:
    msg = wp.parse_scenario(payloads[FILES[0]])
    scene = scenario_to_scene(payloads[FILES[0]], path="x", record=0)
    m = scene.map
    index = {int(i): k for k, i in enumerate(m.feature_ids.tolist())}
    n_entry = n_exit = n_left = n_right = n_stop = 0
    for feat in msg.map_features:
        i = index[feat.id]
        kind = feat.WhichOneof("feature_data")
        if kind == "lane":
            lane = feat.lane
            assert m.kinds[i] == MapFeatureKind.LANE and m.subtypes[i] == lane.type
            if lane.speed_limit_mph > 0:
                assert m.speed_limit[i] == pytest.approx(lane.speed_limit_mph * MPH_TO_MPS, rel=1e-6)
            else:
                assert math.isnan(m.speed_limit[i])
            entry = sorted(index[e] for e in lane.entry_lanes if e in index)
            assert sorted(m.neighbors(i, MapRelation.ENTRY).tolist()) == entry
            exits = sorted(index[e] for e in lane.exit_lanes if e in index)
            assert sorted(m.neighbors(i, MapRelation.EXIT).tolist()) == exits
            left = sorted(index[n.feature_id] for n in lane.left_neighbors if n.feature_id in index)
            assert sorted(m.neighbors(i, MapRelation.LEFT_NEIGHBOR).tolist()) == left
            right = sorted(index[n.feature_id] for n in lane.right_neighbors if n.feature_id in index)
            assert sorted(m.neighbors(i, MapRelation.RIGHT_NEIGHBOR).tolist()) == right
            n_entry, n_exit, n_left, n_right = (
                n_entry + len(entry),
                n_exit + len(exits),
                n_left + len(left),
                n_right + len(right),
            )
        elif kind == "road_line":
            assert m.kinds[i] == MapFeatureKind.ROAD_LINE and m.subtypes[i] == feat.road_line.type
        elif kind == "road_edge":
            assert m.kinds[i] == MapFeatureKind.ROAD_EDGE and m.subtypes[i] == feat.road_edge.type
        elif kind == "stop_sign":
            assert m.kinds[i] == MapFeatureKind.STOP_SIGN and m.polyline(i).shape == (1, 3)
            controlled = sorted(index[x] for x in feat.stop_sign.lane if x in index)
            assert sorted(m.neighbors(i, MapRelation.STOP_CONTROLS).tolist()) == controlled
            n_stop += len(controlled)
    rel = Counter(m.edge_relations.tolist())
    assert (
        rel[MapRelation.ENTRY],
        rel[MapRelation.EXIT],
        rel[MapRelation.LEFT_NEIGHBOR],
        rel[MapRelation.RIGHT_NEIGHBOR],
        rel[MapRelation.STOP_CONTROLS],
    ) == (n_entry, n_exit, n_left, n_right, n_stop)
    assert n_entry > 0 and n_left > 0 and n_stop > 0


def test_signals_per_step(payloads: dict[str, bytes]) -> None:
    msg = wp.parse_scenario(payloads[FILES[0]])
    scene = scenario_to_scene(payloads[FILES[0]], path="x", record=0)
    sig = scene.signals
    assert sig.states.shape == (sig.num_lanes, scene.num_steps)
    row = {int(lane): k for k, lane in enumerate(sig.lane_ids.tolist())}
    origin = np.array(scene.frame.origin)
    for t, ds in enumerate(msg.dynamic_map_states):
        for ls in ds.lane_states:
            assert sig.states[row[ls.lane], t] == ls.state
            sp = ls.stop_point
            np.testing.assert_allclose(
                sig.stop_points[row[ls.lane]], np.array([sp.x, sp.y, sp.z]) - origin, atol=1e-3
            )
    ids = scene.map.feature_ids.tolist()
    assert sig.lane_index.tolist() == [ids.index(x) if x in ids else -1 for x in sig.lane_ids.tolist()]


# --- random access, detection, naming ------------------------------------------------------------


def test_random_access_equals_sequential(payloads: dict[str, bytes], tmp_path: Path) -> None:
    path = tmp_path / "train.tfrecord-00003-of-00150"
    seq = [payloads[FILES[0]], payloads[FILES[1]], payloads[FILES[0]]]
    write_tfrecord(path, seq)
    assert detect_format(path) == "womd"
    reader = open_source(path)
    assert len(reader) == 3
    in_order = list(reader)
    assert [s.source.record for s in in_order] == [0, 1, 2]
    for i in (2, 0, 1):
        a, b = reader.load(i), in_order[i]
        assert a.scenario_id == b.scenario_id == reader.scenario_id(i)
        assert np.array_equal(a.agents.position, b.agents.position)
        assert np.array_equal(a.map.points, b.map.points)
    assert reader[-1].scenario_id == "637f20cafde22ff8"
    assert reader.find("ee519cf571686d19").source.record == 1
    assert load_scene(f"{path}#ee519cf571686d19").scenario_id == "ee519cf571686d19"
    assert reader.offsets.tolist()[0] == 0
    clone = pickle.loads(pickle.dumps(reader))  # e.g. handed to DataLoader workers
    assert np.array_equal(clone.load(1).agents.position, in_order[1].agents.position)


def test_detects_scenario_file_without_tfrecord_name(payloads: dict[str, bytes], tmp_path: Path) -> None:
    path = tmp_path / "scenes.bin"
    write_tfrecord(path, [payloads[FILES[1]]])
    assert detect_format(path) == "womd"
    other = tmp_path / "notes.bin"
    other.write_bytes(b"just some text, not a tfrecord at all")
    with pytest.raises(ProsimError):
        detect_format(other)


# --- errors --------------------------------------------------------------------------------------


def _write(tmp_path: Path, msg_or_bytes, name: str = "bad.tfrecord") -> Path:
    path = tmp_path / name
    data = msg_or_bytes if isinstance(msg_or_bytes, bytes) else msg_or_bytes.SerializeToString()
    write_tfrecord(path, [data])
    return path


def _load_error(path: Path) -> str:
    with pytest.raises(FormatError) as info:
        open_source(path, "womd").load(0)
    msg = str(info.value)
    assert str(path) in msg and "record 0" in msg and "\n" not in msg
    return msg


def test_truncated_file(womd_dir: Path, tmp_path: Path) -> None:
    data = (womd_dir / FILES[0]).read_bytes()
    path = tmp_path / "cut.tfrecord"
    path.write_bytes(data[: len(data) // 2])
    assert detect_format(path) == "womd"
    with pytest.raises(FormatError, match=r"cut\.tfrecord, record 0: truncated payload"):
        open_source(path)


def test_flipped_byte_fails_crc(womd_dir: Path, tmp_path: Path) -> None:
    data = bytearray((womd_dir / FILES[1]).read_bytes())
    data[len(data) // 3] ^= 0x01
    path = tmp_path / "flip.tfrecord"
    path.write_bytes(bytes(data))
    with pytest.raises(FormatError, match=r"flip\.tfrecord, record 0: data CRC mismatch"):
        open_source(path).load(0)


@pytest.mark.parametrize(
    "payload",
    [
        b"definitely not a protobuf \xff\xff\xff",
        b"",
        wp.message_class("tensorflow.Example")().SerializeToString() + b"\x0a\x00",
    ],
)
def test_non_scenario_payload(tmp_path: Path, payload: bytes) -> None:
    path = _write(tmp_path, payload)
    assert detect_format(path) == "womd"
    assert "not a WOMD Scenario" in _load_error(path)


def test_tf_example_payload_forced_as_scenario(womd_dir: Path) -> None:
    path = womd_dir / "motion_data_one_example.tfrecord"
    assert detect_format(path) == "womd_example"
    assert "not a WOMD Scenario" in _load_error(path)


def _scenario(payloads: dict[str, bytes]):
    return wp.parse_scenario(payloads[FILES[0]])


def test_nan_track_coordinate(payloads: dict[str, bytes], tmp_path: Path) -> None:
    msg = _scenario(payloads)
    t = msg.current_time_index
    msg.tracks[5].states[t].center_y = float("nan")
    assert msg.tracks[5].states[t].valid
    msg_text = _load_error(_write(tmp_path, msg))
    assert f"track 5 (id {msg.tracks[5].id}) step {t}" in msg_text and "non-finite center" in msg_text


def test_nan_at_invalid_step_is_ignored(payloads: dict[str, bytes], tmp_path: Path) -> None:
    msg = _scenario(payloads)
    track, step = next(
        (i, j) for i, tr in enumerate(msg.tracks) for j, s in enumerate(tr.states) if not s.valid
    )
    msg.tracks[track].states[step].center_x = float("nan")
    scene = open_source(_write(tmp_path, msg)).load(0)
    assert scene.agents.position[track, step].tolist() == [0.0, 0.0, 0.0]


def test_nan_map_point(payloads: dict[str, bytes], tmp_path: Path) -> None:
    msg = _scenario(payloads)
    lane = next(f for f in msg.map_features if f.HasField("lane"))
    lane.lane.polyline[3].x = float("inf")
    assert f"map feature id {lane.id}: non-finite or out-of-range point" in _load_error(_write(tmp_path, msg))


def test_out_of_range_coordinate(payloads: dict[str, bytes], tmp_path: Path) -> None:
    msg = _scenario(payloads)
    msg.tracks[0].states[msg.current_time_index].center_x = 1e300  # would overflow float32
    assert msg.tracks[0].states[msg.current_time_index].valid
    assert "out of range" in _load_error(_write(tmp_path, msg))


def test_inconsistent_state_count(payloads: dict[str, bytes], tmp_path: Path) -> None:
    msg = _scenario(payloads)
    del msg.tracks[7].states[-1]
    assert "track 7" in _load_error(_write(tmp_path, msg)) and "expected 91" in _load_error(
        _write(tmp_path, msg)
    )


def test_inconsistent_dynamic_states(payloads: dict[str, bytes], tmp_path: Path) -> None:
    msg = _scenario(payloads)
    del msg.dynamic_map_states[-3:]
    assert "88 dynamic_map_states, expected 91" in _load_error(_write(tmp_path, msg))


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda m: setattr(m, "sdc_track_index", 500), "sdc_track_index 500 outside"),
        (lambda m: setattr(m, "current_time_index", 91), "current_time_index 91 outside"),
        (lambda m: m.objects_of_interest.append(123456), "object id 123456 is not a track id"),
        (lambda m: m.tracks_to_predict.add(track_index=-1), "track_index -1 outside"),
        (lambda m: setattr(m.tracks[1], "id", m.tracks[0].id), "duplicate track id"),
        (lambda m: m.timestamps_seconds.__setitem__(5, 0.0), "timestamps_seconds must increase"),
        (
            lambda m: m.map_features.add(id=m.map_features[0].id).crosswalk.polygon.add(x=1, y=2, z=3),
            "duplicate map feature id",
        ),
        (lambda m: m.map_features.add(id=99999999).stop_sign.lane.append(1), "stop sign without a position"),
    ],
)
def test_bad_fields(payloads: dict[str, bytes], tmp_path: Path, edit, words: str) -> None:
    msg = _scenario(payloads)
    edit(msg)
    assert words in _load_error(_write(tmp_path, msg))


def test_out_of_range_enum(payloads: dict[str, bytes], tmp_path: Path) -> None:
    wire = wp.ScenarioWire.FromString(payloads[FILES[0]])
    wire.tracks[2].object_type = 9
    assert "object_type 9, expected 0..4" in _load_error(_write(tmp_path, wire))
    wire = wp.ScenarioWire.FromString(payloads[FILES[0]])
    wire.dynamic_map_states[4].lane_states[0].state = 12
    assert "signal state 12" in _load_error(_write(tmp_path, wire))


def test_empty_map_feature_is_reported_not_silent(payloads: dict[str, bytes], tmp_path: Path) -> None:
    msg = _scenario(payloads)
    msg.map_features.add(id=424242)
    scene = open_source(_write(tmp_path, msg)).load(0)
    assert isinstance(scene, Scene)
    assert scene.map.num_features == len(msg.map_features) - 1
    assert any("skipped 1 map feature" in r for r in scene.incomplete)
    assert scene.summary()["incomplete"]


def test_other_field_order_and_layouts_decode_identically(payloads: dict[str, bytes]) -> None:
    """States in a non-standard layout (fields missing, reversed) take the slow path with equal results."""
    msg = _scenario(payloads)
    base = scenario_to_scene(msg.SerializeToString(), path="x", record=0)
    tr = msg.tracks[3]
    t = next(j for j, s in enumerate(tr.states) if s.valid)
    tr.states[t].ClearField("velocity_y")
    tr.states[t].ClearField("center_z")
    scene = scenario_to_scene(msg.SerializeToString(), path="x", record=0)
    assert scene.agents.velocity[3, t, 1] == 0.0
    assert scene.agents.position[3, t, 2] == pytest.approx(0.0 - scene.frame.origin[2], abs=1e-3)
    assert np.array_equal(scene.agents.position[4:], base.agents.position[4:])
