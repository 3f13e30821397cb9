"""WOMD tf.Example motion loader.

Expected numbers come from the raw feature arrays, decoded by the independent wire walker of
tests/io/conftest.py (the ``wire`` fixture: no prosim schema or loader code).
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from prosim.errors import FormatError
from prosim.io import detect_format, open_source
from prosim.io import womd_proto as wp
from prosim.io.tfrecord import iter_records, write_tfrecord
from prosim.io.womd_example import WomdExampleReader, example_to_scene, is_womd_example
from prosim.scene import MapFeatureKind, wrap_angle

pytestmark = pytest.mark.data  # every test reads the shipped WOMD records

NAME = "motion_data_one_example.tfrecord"


def raw_features(wire, payload: bytes) -> dict[str, np.ndarray | list[bytes]]:
    """tf.Example -> {key: values}, decoded straight from the wire (``wire``: the walker fixture)."""
    walk = wire.walk
    out: dict = {}
    for f1, _, features in walk(payload):
        assert f1 == 1
        for _f2, _, entry in walk(features):
            key, value = None, b""
            for f3, _, v in walk(entry):
                if f3 == 1:
                    key = v.decode()
                else:
                    value = v
            for kind, _, lst in walk(value):
                if kind == 1:
                    out[key] = [v for f, _, v in walk(lst) if f == 1]
                elif kind == 2:
                    packed = b"".join(v for f, w, v in walk(lst) if w == 2)
                    out[key] = np.array(struct.unpack(f"<{len(packed) // 4}f", packed), np.float64)
                else:
                    data = b"".join(v for f, w, v in walk(lst) if w == 2)
                    out[key] = np.array(wire.packed_varints(data), np.int64)
    return out


@pytest.fixture(scope="module")
def example_path(womd_dir: Path) -> Path:
    return womd_dir / NAME


@pytest.fixture(scope="module")
def raw(example_path: Path, wire) -> dict:
    return raw_features(wire, next(iter_records(example_path)))


@pytest.fixture(scope="module")
def payload(example_path: Path) -> bytes:
    return next(iter_records(example_path))


def test_detection(example_path: Path, womd_dir: Path) -> None:
    assert detect_format(example_path) == "womd_example"
    assert isinstance(open_source(example_path), WomdExampleReader)
    for other in ("motion_data_one_scenario.tfrecord", "womd_scenario_input.tfrecord"):
        assert detect_format(womd_dir / other) == "womd"
        assert not is_womd_example(next(iter_records(womd_dir / other)))


def test_counts_match_raw_features(example_path: Path, raw: dict) -> None:
    reader = open_source(example_path)
    assert len(reader) == 1
    scene = reader.load(0)
    sid = raw["scenario/id"][0].decode()
    assert reader.scenario_id(0) == sid == scene.scenario_id
    slot = raw["state/id"] >= 0
    assert scene.num_agents == int(slot.sum())
    types = raw["state/type"][slot].astype(int)
    assert scene.agents.counts_by_type() == {
        "vehicle": int((types == 1).sum()),
        "pedestrian": int((types == 2).sum()),
        "cyclist": int((types == 3).sum()),
        "other": int(((types == 0) | (types == 4)).sum()),
    }
    past = raw["state/past/x"].size // raw["state/id"].size
    future = raw["state/future/x"].size // raw["state/id"].size
    assert scene.num_steps == past + 1 + future == 91 and scene.current_index == past == 10
    assert scene.sdc_id == str(int(raw["state/id"][raw["state/is_sdc"] == 1][0]))
    assert (
        scene.tracks_to_predict.tolist() == np.flatnonzero(raw["state/tracks_to_predict"][slot] > 0).tolist()
    )
    assert (
        scene.objects_of_interest.tolist()
        == np.flatnonzero(raw["state/objects_of_interest"][slot] > 0).tolist()
    )
    # roadgraph: distinct ids of valid samples per type family
    valid = raw["roadgraph_samples/valid"] > 0
    rid, rtype = raw["roadgraph_samples/id"][valid], raw["roadgraph_samples/type"][valid]
    fam = {
        "lane": (0, 3),
        "road_line": (5, 13),
        "road_edge": (14, 16),
        "stop_sign": (17, 17),
        "crosswalk": (18, 18),
        "speed_bump": (19, 19),
        "driveway": (20, 20),
    }
    want = {k: len(set(rid[(rtype >= lo) & (rtype <= hi)].tolist())) for k, (lo, hi) in fam.items()}
    assert scene.map.counts_by_kind() == want
    assert sum(want.values()) > 200
    # signals: distinct lanes with a valid observation; lanes with a non-UNKNOWN state
    ids = np.concatenate([raw[f"traffic_light_state/{p}/id"] for p in ("past", "current", "future")])
    st = np.concatenate([raw[f"traffic_light_state/{p}/state"] for p in ("past", "current", "future")])
    ok = np.concatenate([raw[f"traffic_light_state/{p}/valid"] for p in ("past", "current", "future")]) > 0
    ok &= ids >= 0
    assert scene.signals.num_lanes == len(set(ids[ok].tolist()))
    assert scene.signals.num_lanes_with_states == len(set(ids[ok & (st != 0)].tolist()))
    assert scene.dt == pytest.approx(0.1, abs=1e-3)
    assert scene.incomplete == ()


def test_values(payload: bytes, raw: dict) -> None:
    scene = example_to_scene(payload, path="x", record=0)
    a = raw["state/id"].size
    cat = lambda k: np.concatenate(
        [raw[f"state/{p}/{k}"].reshape(a, -1) for p in ("past", "current", "future")], axis=1
    )[raw["state/id"] >= 0]
    valid = cat("valid") > 0
    assert (scene.agents.valid == valid).all()
    xyz = np.stack([cat("x"), cat("y"), cat("z")], -1) - np.array(scene.frame.origin)
    np.testing.assert_allclose(scene.agents.position, np.where(valid[..., None], xyz, 0), atol=1e-3)
    np.testing.assert_allclose(
        scene.agents.velocity[..., 0], np.where(valid, cat("velocity_x"), 0), atol=1e-5
    )
    np.testing.assert_allclose(scene.agents.size[..., 0], np.where(valid, cat("length"), 0), atol=1e-5)
    assert np.abs(wrap_angle(scene.agents.heading - np.where(valid, cat("bbox_yaw"), 0))).max() < 1e-5
    # one roadgraph polyline: its valid samples in order
    rv = raw["roadgraph_samples/valid"] > 0
    rid = raw["roadgraph_samples/id"]
    fid = int(rid[rv][0])
    f = scene.map.feature_ids.tolist().index(fid)
    pts = raw["roadgraph_samples/xyz"].reshape(-1, 3)[rv & (rid == fid)] - np.array(scene.frame.origin)
    np.testing.assert_allclose(scene.map.polyline(f), pts, atol=1e-3)
    assert scene.map.kinds[f] == MapFeatureKind.ROAD_LINE and scene.map.subtypes[f] == 6  # code 11
    # signals at the current step follow the current traffic-light slots
    row = {int(x): k for k, x in enumerate(scene.signals.lane_ids.tolist())}
    cur_ids, cur_state = raw["traffic_light_state/current/id"], raw["traffic_light_state/current/state"]
    cur_ok = raw["traffic_light_state/current/valid"] > 0
    for lane, state in zip(cur_ids[cur_ok].tolist(), cur_state[cur_ok].tolist()):
        assert scene.signals.states[row[lane], 10] == state


def _edited(payload: bytes, edit) -> bytes:
    ex = wp.parse_example(payload)
    edit(ex.features.feature)
    return ex.SerializeToString()


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda f: f.pop("state/past/x"), "field state/past/x: missing feature"),
        (
            lambda f: f["state/current/y"].float_list.value.pop(),
            "field state/current/y: feature has 127 values",
        ),
        (lambda f: f["state/is_sdc"].int64_list.value.__setitem__(0, 1), "2 agents marked is_sdc"),
        (lambda f: f["state/type"].float_list.value.__setitem__(3, 7.0), "agent type 7.0"),
        (lambda f: f["state/current/x"].float_list.value.__setitem__(2, float("nan")), "non-finite x/y/z"),
        (
            lambda f: f["roadgraph_samples/xyz"].float_list.value.__setitem__(0, float("nan")),
            "non-finite or out-of-range point",
        ),
        (
            lambda f: f["traffic_light_state/current/state"].int64_list.value.__setitem__(1, 42),
            "signal state 42",
        ),
        (
            lambda f: f["state/id"].CopyFrom(
                wp.message_class("tensorflow.Feature")(int64_list={"value": [1] * 128})
            ),
            "feature is int64_list, expected float_list",
        ),
    ],
)
def test_errors(payload: bytes, tmp_path: Path, edit, words: str) -> None:
    path = tmp_path / "bad.tfrecord"
    write_tfrecord(path, [_edited(payload, edit)])
    with pytest.raises(FormatError) as info:
        open_source(path, "womd_example").load(0)
    msg = str(info.value)
    assert words in msg and str(path) in msg and "record 0" in msg and "\n" not in msg


def test_unknown_roadgraph_code_is_reported(payload: bytes) -> None:
    def edit(f):
        types = f["roadgraph_samples/type"].int64_list.value
        for i in range(5):
            types[i] = 42

    scene = example_to_scene(_edited(payload, edit), path="x", record=0)
    assert any("unknown type code(s) 42" in r for r in scene.incomplete)


def test_scenario_payload_forced_as_example(womd_dir: Path) -> None:
    with pytest.raises(FormatError, match="record 0"):
        open_source(womd_dir / "womd_scenario_input.tfrecord", "womd_example").load(0)
