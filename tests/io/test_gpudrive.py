"""GPUDrive / Nocturne JSON reader, checked against the JSON objects themselves."""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from prosim.errors import FormatError
from prosim.io import detect_format, open_source
from prosim.io.gpudrive import GPUDriveReader
from prosim.scene import MapFeatureKind, RoadEdgeType, SignalState

_TYPES = {"vehicle": "vehicle", "pedestrian": "pedestrian", "cyclist": "cyclist"}


@pytest.fixture(scope="module")
def jdir(data_root: Path) -> Path:
    return data_root / "gpudrive_json"


@pytest.fixture(scope="module")
def loaded(jdir: Path) -> list:
    out = []
    for f in sorted(jdir.glob("*.json")):
        out.append((f, json.loads(f.read_text()), open_source(f).load(0)))
    return out


def test_detection(jdir: Path) -> None:
    assert detect_format(jdir) == "gpudrive"
    assert len(open_source(jdir)) == 7
    for f in jdir.glob("*.json"):
        assert detect_format(f) == "gpudrive"


def test_counts_match_json(loaded: list) -> None:
    assert len(loaded) == 7
    for f, d, scene in loaded:
        objs = d["objects"]
        assert scene.num_agents == len(objs)
        assert scene.num_steps == len(objs[0]["position"])
        want = Counter(_TYPES.get(o["type"], "other") for o in objs)
        assert all(v == want.get(k, 0) for k, v in scene.agents.counts_by_type().items())
        assert int(scene.agents.valid.sum()) == sum(sum(bool(v) for v in o["valid"]) for o in objs)
        roads = Counter(r["type"] for r in d["roads"])
        counts = scene.map.counts_by_kind()
        for k in ("lane", "road_line", "road_edge", "crosswalk", "speed_bump", "driveway", "stop_sign"):
            assert counts[k] == roads.get(k, 0), (f, k)
        meta = d.get("metadata")
        if meta:
            assert scene.scenario_id == d["scenario_id"]
            assert scene.sdc_index == meta["sdc_track_index"]
            assert scene.tracks_to_predict.tolist() == [t["track_index"] for t in meta["tracks_to_predict"]]
            assert [scene.agents.ids[i] for i in scene.objects_of_interest] == [
                str(x) for x in meta["objects_of_interest"]
            ]
        else:  # no SDC in the file: a chosen vehicle, every valid vehicle evaluated, the name as id (issue 13)
            assert scene.scenario_id == (d.get("scenario_id") or d["name"].removesuffix(".json"))
            assert scene.agents.types[scene.sdc_index] == 1  # AgentType.VEHICLE
            ci = scene.current_index
            assert scene.tracks_to_predict.tolist() == [
                i for i in range(scene.num_agents) if scene.agents.types[i] == 1 and scene.agents.valid[i, ci]
            ]


def test_invalid_sentinels_are_zeroed_and_headings_radians(loaded: list) -> None:
    f, d, scene = next(x for x in loaded if x[0].name == "tfrecord-00000-of-01000_402.json")
    i, t = next((i, t) for i, o in enumerate(d["objects"]) for t, v in enumerate(o["valid"]) if not v)
    assert d["objects"][i]["position"][t]["x"] == -10000.0 and d["objects"][i]["heading"][t] == -10000.0
    assert not scene.agents.valid[i, t] and (scene.agents.position[i, t] == 0).all()
    assert scene.agents.heading[i, t] == 0 and (scene.agents.velocity[i, t] == 0).all()
    assert (np.abs(scene.agents.position) < 5000).all()
    i, t = np.argwhere(scene.agents.valid)[0]
    h = d["objects"][i]["heading"][t]
    assert scene.agents.heading[i, t] == pytest.approx(math.atan2(math.sin(h), math.cos(h)), abs=1e-5)
    edges = scene.map.indices_of(MapFeatureKind.ROAD_EDGE)
    assert (scene.map.subtypes[edges] == RoadEdgeType.BOUNDARY).all()  # map_element_id 15


def test_synthetic_fixture_degrees(loaded: list) -> None:
    f, d, scene = next(x for x in loaded if x[0].name == "tests_agent-agent-collision.json")
    assert d["objects"][1]["heading"][0] == 90 or d["objects"][0]["heading"][0] == 90
    k = 0 if d["objects"][0]["heading"][0] == 90 else 1
    assert scene.agents.heading[k, 0] == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(scene.agents.velocity[k, 0], [0.0, 1.0])


def _base(jdir: Path) -> dict:
    return json.loads((jdir / "tests_pytest_data_test.json").read_text())


def test_sentinel_or_nan_in_a_valid_step_is_an_error(jdir: Path, tmp_path: Path) -> None:
    d = _base(jdir)
    t = d["objects"][3]["valid"].index(True)
    d["objects"][3]["position"][t]["x"] = -10000.0
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(FormatError) as info:
        open_source(p).load(0)
    assert str(p) in str(info.value) and "objects[3].position" in str(info.value)
    d = _base(jdir)
    d["objects"][2]["heading"][d["objects"][2]["valid"].index(True)] = float("nan")
    p.write_text(json.dumps(d))  # json.dumps writes NaN, json.loads reads it
    with pytest.raises(FormatError) as info:
        open_source(p).load(0)
    assert "heading" in str(info.value) and "\n" not in str(info.value)


def test_truncated_json_is_an_error(jdir: Path, tmp_path: Path) -> None:
    text = (jdir / "tests_pytest_data_test.json").read_bytes()
    p = tmp_path / "cut.json"
    p.write_bytes(text[: len(text) // 2])
    with pytest.raises(FormatError) as info:
        GPUDriveReader(p).load(0)
    assert str(p) in str(info.value) and "truncated" in str(info.value)


def test_traffic_light_states_are_read(jdir: Path, tmp_path: Path) -> None:
    d = _base(jdir)
    lane = next(r for r in d["roads"] if r["type"] == "lane")
    d["tl_states"] = {
        str(lane["id"]): {
            "state": ["stop", "go", "LANE_STATE_CAUTION"],
            "time_index": [0, 5, 9],
            "x": [1.0],
            "y": [2.0],
            "z": [0.0],
        }
    }
    p = tmp_path / "tl.json"
    p.write_text(json.dumps(d))
    scene = open_source(p).load(0)
    assert scene.signals.num_lanes_with_states == 1
    st = scene.signals.states[0]
    assert (st[0], st[5], st[9], st[1]) == (
        SignalState.STOP,
        SignalState.GO,
        SignalState.CAUTION,
        SignalState.UNKNOWN,
    )
    assert scene.signals.lane_index[0] >= 0


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(data=st.data())
def test_truncated_or_mutated_json_gives_a_scene_or_a_clean_error(
    data, jdir: Path, tmp_path: Path, corrupt, scene_or_clean_error
) -> None:
    raw = (jdir / "tfrecord-00002-of-01000_407.json").read_bytes()
    truncate = data.draw(st.booleans(), label="truncate")
    p = tmp_path / "fuzz.json"
    p.write_bytes(
        corrupt.truncate(data, raw) if truncate else corrupt.mutate(data, raw, b'0123456789-.eE,:[]{}"aN ')
    )
    scene_or_clean_error(lambda: GPUDriveReader(p).load(0))
