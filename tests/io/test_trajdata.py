"""trajdata cache reader (the official ProSim demo cache), checked against the raw files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.feather as feather
import pytest

from prosim.errors import FormatError, ProsimError
from prosim.io import detect_format, open_source
from prosim.io.trajdata import TrajdataCacheReader, feature_id
from prosim.scene import AgentType, MapFeatureKind, MapRelation, SignalState

NUM_SCENES = 16


def _raw_map_counts(wire, pb: Path) -> dict[str, int]:
    """Lanes / crosswalks in a VectorizedMap, counted from the wire format (field 2 = elements;
    element field 2 = road_lane, 4 = ped_crosswalk; ``wire``: the walker fixture)."""
    counts = {"lane": 0, "crosswalk": 0}
    for el in wire.fields(pb.read_bytes(), 2):
        kinds = {n for n, _, _ in wire.walk(el)}
        counts["lane"] += 2 in kinds
        counts["crosswalk"] += 4 in kinds
    return counts


@pytest.fixture(scope="module")
def env_dir(demo_cache_dir: Path) -> Path:
    return demo_cache_dir / "waymo_train"


@pytest.fixture(scope="module")
def reader(demo_cache_dir: Path) -> TrajdataCacheReader:
    r = open_source(demo_cache_dir)
    assert isinstance(r, TrajdataCacheReader)
    return r


@pytest.fixture(scope="module")
def scenes(reader: TrajdataCacheReader) -> list:
    return [reader.load(i) for i in range(len(reader))]


def test_detects_root_env_scene_dir_and_feather(demo_cache_dir: Path, env_dir: Path) -> None:
    assert detect_format(demo_cache_dir) == "trajdata"
    assert detect_format(env_dir) == "trajdata"
    assert detect_format(env_dir / "scene_7") == "trajdata"
    assert detect_format(env_dir / "scene_7" / "agent_data_dt0.10.feather") == "trajdata"
    assert len(open_source(env_dir)) == NUM_SCENES
    one = open_source(env_dir / "scene_7")
    assert len(one) == 1
    assert (
        one.load(0).num_agents
        == pc.count_distinct(
            feather.read_table(env_dir / "scene_7" / "agent_data_dt0.10.feather")["agent_id"]
        ).as_py()
    )


@pytest.mark.parametrize("k", range(NUM_SCENES))
def test_counts_match_raw_feather_and_map(
    k: int, env_dir: Path, reader: TrajdataCacheReader, scenes: list, wire
) -> None:
    scene = scenes[k]
    name = reader.scene_name(k).split("/")[-1]
    sdir = env_dir / name
    table = feather.read_table(sdir / "agent_data_dt0.10.feather")
    ids = table["agent_id"].to_pylist()
    ts = table["scene_ts"].to_numpy()
    assert scene.num_agents == len(set(ids))
    assert int(scene.agents.valid.sum()) == table.num_rows  # valid <=> a row exists
    assert scene.num_steps == 91 and scene.dt == pytest.approx(0.1) and scene.current_index == 10
    assert scene.sdc_id == "ego" and scene.scenario_id is None
    # per-agent valid steps are exactly the rows of that agent
    for agent in (scene.sdc_id, ids[0], ids[-1]):
        a = scene.agents.index_of(agent)
        rows = np.array([i == agent for i in ids])
        assert set(np.flatnonzero(scene.agents.valid[a]).tolist()) == set(ts[rows].tolist())
        # positions back in the source frame; headings wrapped but equal modulo 2*pi
        x = table["x"].to_numpy()[rows]
        got = scene.agents.position[a, ts[rows], 0] + scene.frame.origin[0]
        np.testing.assert_allclose(got, x, atol=2e-3)
        h = table["heading"].to_numpy()[rows]
        dh = np.angle(np.exp(1j * (scene.agents.heading[a, ts[rows]] - h)))
        np.testing.assert_allclose(dh, 0.0, atol=1e-5)
    assert (np.abs(scene.agents.heading) <= np.pi + 1e-6).all()
    # map: lanes and crosswalks against the raw wire format
    raw = _raw_map_counts(wire, env_dir / "maps" / f"waymo_train_{name.split('_')[1]}.pb")
    counts = scene.map.counts_by_kind()
    assert counts["lane"] == raw["lane"] and counts["crosswalk"] == raw["crosswalk"]
    assert counts["road_edge"] > 0 and counts["road_line"] > 0  # from the lane boundaries
    # traffic lights: lanes with a known (GREEN/RED) status somewhere
    tls = feather.read_table(sdir / "tls_data_dt0.10.feather")
    known = tls.filter(pc.is_in(tls["status"], pa.array([1, 2])))
    assert scene.signals.num_lanes_with_states == len(set(known["lane_id"].to_pylist()))
    assert scene.signals.num_lanes == len(set(tls["lane_id"].to_pylist()))
    assert (scene.signals.lane_index >= 0).all()


def test_signal_states_translate_green_red(scenes: list, env_dir: Path, reader: TrajdataCacheReader) -> None:
    scene = scenes[0]
    tls = feather.read_table(env_dir / reader.scene_name(0).split("/")[-1] / "tls_data_dt0.10.feather")
    row = tls.slice(0, 1).to_pylist()[0]
    j = int(np.flatnonzero(scene.signals.lane_ids // 1000 == int(row["lane_id"]))[0])
    want = {0: SignalState.UNKNOWN, 1: SignalState.GO, 2: SignalState.STOP}[row["status"]]
    assert scene.signals.states[j, row["scene_ts"]] == want
    lane = int(scene.signals.lane_index[j])
    np.testing.assert_allclose(scene.signals.stop_points[j], scene.map.polyline(lane)[0], atol=1e-4)


def test_agent_types_come_from_metadata(scenes: list) -> None:
    totals = {t.name.lower(): 0 for t in AgentType}
    for s in scenes:
        for k, v in s.agents.counts_by_type().items():
            totals[k] += v
    assert totals["vehicle"] > 0 and totals["pedestrian"] > 0 and totals["cyclist"] > 0
    assert totals["other"] == 0


def test_lane_connectivity_resolves(scenes: list) -> None:
    m = scenes[0].map
    rel = set(m.edge_relations.tolist())
    assert {int(MapRelation.ENTRY), int(MapRelation.EXIT), int(MapRelation.LEFT_NEIGHBOR)} <= rel
    lanes = set(m.indices_of(MapFeatureKind.LANE).tolist())
    assert set(m.edges[:, 0].tolist()) <= lanes and set(m.edges[:, 1].tolist()) <= lanes


def test_feature_id_encoding() -> None:
    assert feature_id("265") == 265_000 and feature_id("265_3") == 265_003
    assert feature_id("lane-abc") == feature_id("lane-abc") and feature_id("lane-abc") >= 0


def test_find_by_scene_name(reader: TrajdataCacheReader) -> None:
    assert (
        reader.find("waymo_train/scene_5").num_agents
        == reader.load(
            [reader.scene_name(i) for i in range(len(reader))].index("waymo_train/scene_5")
        ).num_agents
    )
    with pytest.raises(ProsimError):
        reader.find("scene_999")


@pytest.fixture(scope="session")
def copy_scene(writable_copy):
    """``copy_scene(env_dir, tmp, scene="scene_0")``: a writable one-scene environment under ``tmp``."""

    def copy(env_dir: Path, tmp: Path, scene: str = "scene_0") -> Path:
        env = tmp / "waymo_train"
        map_name = f"waymo_train_{scene.split('_')[1]}.pb"
        for rel in (scene, f"maps/{map_name}", "scenes_list.dill"):
            writable_copy(env_dir / rel, env / rel)
        return env

    return copy


def test_nan_coordinate_is_a_one_line_error_naming_the_file(
    env_dir: Path, tmp_path: Path, copy_scene
) -> None:
    env = copy_scene(env_dir, tmp_path)
    f = env / "scene_0" / "agent_data_dt0.10.feather"
    t = feather.read_table(f)
    x = t["x"].to_numpy().copy()
    x[5] = np.nan
    feather.write_feather(t.set_column(t.column_names.index("x"), "x", pa.array(x)), f)
    with pytest.raises(FormatError) as info:
        open_source(env).load(0)
    msg = str(info.value)
    assert str(f) in msg and "non-finite x" in msg and "\n" not in msg


def test_duplicate_row_names_the_file_agent_and_step(env_dir: Path, tmp_path: Path, copy_scene) -> None:
    env = copy_scene(env_dir, tmp_path)
    f = env / "scene_0" / "agent_data_dt0.10.feather"
    t = feather.read_table(f)
    feather.write_feather(pa.concat_tables([t.slice(7, 1), t]), f)
    with pytest.raises(FormatError) as info:
        open_source(env).load(0)
    assert str(info.value) == (
        f"{f}: duplicate rows for agent {t['agent_id'][7].as_py()!r} at scene_ts "
        f"{t['scene_ts'][7].as_py()}; expected one row per (agent_id, scene_ts)"
    )


def test_missing_map_file_is_an_error(env_dir: Path, tmp_path: Path, copy_scene) -> None:
    env = copy_scene(env_dir, tmp_path)
    (env / "maps" / "waymo_train_0.pb").unlink()
    with pytest.raises(FormatError) as info:
        open_source(env).load(0)
    assert "waymo_train_0.pb" in str(info.value) and "missing map" in str(info.value)


@pytest.mark.parametrize(
    "victim",
    ["scene_0/agent_data_dt0.10.feather", "maps/waymo_train_0.pb", "scene_0/scene_metadata_dt0.10.dill"],
)
def test_truncated_files_are_errors(victim: str, env_dir: Path, tmp_path: Path, copy_scene) -> None:
    env = copy_scene(env_dir, tmp_path)
    f = env / victim
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 3])
    with pytest.raises(ProsimError) as info:
        open_source(env).load(0)
    assert str(f) in str(info.value) and "\n" not in str(info.value)


def test_unsafe_metadata_pickle_is_refused(env_dir: Path, tmp_path: Path, copy_scene) -> None:
    env = copy_scene(env_dir, tmp_path)
    (env / "scene_0" / "scene_metadata_dt0.10.dill").write_bytes(b"cposix\nsystem\n(Vtrue\ntR.")
    with pytest.raises(ProsimError) as info:
        open_source(env).load(0)
    assert "posix.system" in str(info.value)


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@pytest.fixture(scope="module")
def fuzz_env(env_dir: Path, tmp_path_factory: pytest.TempPathFactory, copy_scene) -> Path:
    return copy_scene(env_dir, tmp_path_factory.mktemp("fuzz"), "scene_11")


_FUZZ_TARGETS = [
    "maps/waymo_train_11.pb",
    "scene_11/scene_metadata_dt0.10.dill",
    "scene_11/tls_data_dt0.10.feather",
    "scene_11/agent_data_dt0.10.feather",
]


@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(data=st.data())
def test_truncated_or_mutated_files_give_a_scene_or_a_clean_error(
    data, fuzz_env: Path, corrupt, scene_or_clean_error
) -> None:
    target = fuzz_env / data.draw(st.sampled_from(_FUZZ_TARGETS), label="file")
    original = target.read_bytes()
    # Arrow buffers are only truncated (random bytes inside IPC buffers are not a supported input);
    # protobuf and pickle bytes are also mutated.
    mutate = target.suffix != ".feather" and data.draw(st.booleans(), label="mutate")
    target.write_bytes(corrupt.mutate(data, original) if mutate else corrupt.truncate(data, original))
    try:
        scene_or_clean_error(lambda: open_source(fuzz_env).load(0))
    finally:
        target.write_bytes(original)
