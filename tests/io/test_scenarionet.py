"""ScenarioNet ScenarioDescription reader, checked against the pickles' own dict entries."""

from __future__ import annotations

import pickle
import shutil
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from prosim.errors import FormatError, ProsimError, UnsafePickleError
from prosim.io import detect_format, open_source
from prosim.io.safe_pickle import restricted_load
from prosim.io.scenarionet import ScenarioNetReader
from prosim.scene import MapFeatureKind, MapRelation, SignalState

_TYPES = {"VEHICLE": "vehicle", "PEDESTRIAN": "pedestrian", "CYCLIST": "cyclist"}


@pytest.fixture(scope="module")
def root(data_root: Path) -> Path:
    return data_root / "scenarionet"


@pytest.fixture(scope="module")
def reader(root: Path) -> ScenarioNetReader:
    r = open_source(root)
    assert isinstance(r, ScenarioNetReader)
    return r


@pytest.fixture(scope="module")
def loaded(reader: ScenarioNetReader) -> list:
    """(raw dict, scene) per scenario file."""
    return [(restricted_load(f), reader.load(i)) for i, f in enumerate(reader.files)]


def test_directory_layouts(root: Path) -> None:
    assert detect_format(root) == "scenarionet"
    assert len(open_source(root)) == 11  # 1 WOMD + 10 nuScenes
    assert len(open_source(root / "nuscenes_0")) == 2  # dataset_mapping.pkl only
    assert len(open_source(root / "nuscenes_1")) == 2  # dataset_summary.pkl only
    assert len(open_source(root / "nuscenes_2")) == 2  # no index: every scenario .pkl
    assert len(open_source(root / "nuscenes_4")) == 2  # both
    f = root / "overpass" / "sd_waymo_v1.2_eb4b91b10ca94ff2.pkl"
    assert detect_format(f) == "scenarionet" and len(open_source(f)) == 1
    with pytest.raises(FormatError):
        ScenarioNetReader(root / "nuscenes_4" / "dataset_summary.pkl")


def test_counts_match_raw_dicts(loaded: list) -> None:
    for raw, scene in loaded:
        tracks = raw["tracks"]
        meta = raw["metadata"]
        assert scene.scenario_id == str(meta.get("scenario_id", raw["id"]))
        assert scene.num_agents == len(tracks) and scene.num_steps == raw["length"]
        want = Counter(_TYPES.get(t["type"], "other") for t in tracks.values())
        got = scene.agents.counts_by_type()
        assert all(got[k] == want.get(k, 0) for k in got)
        assert scene.sdc_id == str(meta["sdc_id"])
        n_valid = sum(int((np.asarray(t["state"]["valid"]) > 0.5).sum()) for t in tracks.values())
        assert int(scene.agents.valid.sum()) == n_valid
        types = Counter(f["type"] for f in raw["map_features"].values())
        counts = scene.map.counts_by_kind()
        assert counts["lane"] == sum(v for k, v in types.items() if k.startswith("LANE"))
        assert counts["road_line"] == sum(v for k, v in types.items() if k.startswith("ROAD_LINE"))
        assert counts["road_edge"] == sum(v for k, v in types.items() if k.startswith("ROAD_EDGE"))
        for k in ("crosswalk", "speed_bump", "driveway", "stop_sign"):
            assert counts[k] == types.get(k.upper(), 0)
        lit = sum(
            any(s not in (None, "LANE_STATE_UNKNOWN") for s in d["state"]["object_state"])
            for d in raw["dynamic_map_states"].values()
        )
        assert scene.signals.num_lanes_with_states == lit
        # positions back in the source frame for the SDC's valid steps
        sdc = raw["tracks"][meta["sdc_id"]]["state"]
        v = np.asarray(sdc["valid"]) > 0.5
        got_xy = scene.agents.position[scene.sdc_index][v, :2] + np.asarray(scene.frame.origin[:2])
        np.testing.assert_allclose(got_xy, np.asarray(sdc["position"])[v, :2], atol=5e-3)


def test_scenario_ids_without_parsing_match_the_scenes(reader: ScenarioNetReader, loaded: list) -> None:
    assert [reader.scenario_id(i) for i in range(len(reader))] == [s.scenario_id for _, s in loaded]
    assert reader.find("scene-1094").scenario_id == "scene-1094"


def test_womd_scene_details(loaded: list) -> None:
    raw, scene = next((r, s) for r, s in loaded if r["metadata"]["dataset"] == "waymo")
    meta = raw["metadata"]
    assert scene.current_index == meta["current_time_index"] == 0
    ooi = [scene.agents.ids[i] for i in scene.objects_of_interest]
    assert ooi == [str(x) for x in meta["objects_of_interest"]]
    assert scene.sdc_index == meta["sdc_track_index"]
    lanes = scene.map.indices_of(MapFeatureKind.LANE)
    assert np.isfinite(scene.map.speed_limit[lanes]).all()
    np.testing.assert_allclose(scene.map.speed_limit[lanes].max(), 65 * 0.44704, rtol=1e-4)
    assert (scene.map.edge_relations == MapRelation.EXIT).any()
    assert (scene.map.edge_relations == MapRelation.STOP_CONTROLS).sum() == 1
    assert (scene.signals.states == SignalState.ARROW_STOP).any()
    assert (scene.signals.lane_index >= 0).all()


def test_nuscenes_details(loaded: list) -> None:
    raw, scene = next((r, s) for r, s in loaded if r["metadata"]["dataset"] == "nuscenes")
    assert scene.current_index == 10 and scene.dt == pytest.approx(0.1)
    lanes = scene.map.indices_of(MapFeatureKind.LANE)
    z = np.concatenate([scene.map.polyline(i)[:, 2] for i in lanes[:20]])
    assert np.allclose(z, z[0])  # the (x, y, yaw) third column is not z
    v = scene.agents.valid[scene.sdc_index]
    assert (scene.agents.size[scene.sdc_index, v, 0] > scene.agents.size[scene.sdc_index, v, 1]).all()


def _write(tmp: Path, sd: dict, name: str = "sd_test.pkl") -> Path:
    p = tmp / name
    p.write_bytes(pickle.dumps(sd, protocol=4))
    return p


def test_nan_in_valid_step_is_an_error(root: Path, tmp_path: Path) -> None:
    sd = restricted_load(root / "overpass" / "sd_waymo_v1.2_eb4b91b10ca94ff2.pkl")
    tid = next(iter(sd["tracks"]))
    st = sd["tracks"][tid]["state"]
    st["position"] = np.array(st["position"], copy=True)
    k = int(np.flatnonzero(st["valid"])[0])
    st["position"][k, 0] = np.nan
    p = _write(tmp_path, sd)
    with pytest.raises(FormatError) as info:
        open_source(p).load(0)
    msg = str(info.value)
    assert str(p) in msg and repr(tid) in msg and "non-finite position" in msg and "\n" not in msg


def test_truncated_and_wrong_pickles(root: Path, tmp_path: Path) -> None:
    src = root / "nuscenes_2" / "0.pkl"
    cut = tmp_path / "cut.pkl"
    data = src.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError) as info:
        open_source(cut).load(0)
    assert str(cut) in str(info.value)
    wrong = _write(tmp_path, {"hello": 1}, "wrong.pkl")
    with pytest.raises(FormatError) as info:
        open_source(wrong).load(0)
    assert "missing keys" in str(info.value)
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(b"\x80\x04cposix\nsystem\n(Vtrue\ntR.")
    with pytest.raises(UnsafePickleError):
        open_source(evil).load(0)


def test_index_naming_a_missing_file_is_an_error(root: Path, tmp_path: Path) -> None:
    d = tmp_path / "ds"
    d.mkdir()
    shutil.copy(root / "nuscenes_4" / "dataset_summary.pkl", d)
    with pytest.raises(ProsimError) as info:
        open_source(d)
    assert "missing" in str(info.value)


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(data=st.data())
def test_truncated_or_mutated_pickles_give_a_scene_or_a_clean_error(
    data, root: Path, tmp_path: Path, corrupt, scene_or_clean_error
) -> None:
    raw = (root / "nuscenes_2" / "0.pkl").read_bytes()
    truncate = data.draw(st.booleans(), label="truncate")
    p = tmp_path / "fuzz.pkl"
    p.write_bytes(corrupt.truncate(data, raw) if truncate else corrupt.mutate(data, raw))
    scene_or_clean_error(lambda: ScenarioNetReader(p).load(0))
