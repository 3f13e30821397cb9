"""Argoverse 2 motion-forecasting reader, checked against the parquet rows and map JSON."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from prosim.errors import FormatError, ProsimError
from prosim.io import detect_format, open_source
from prosim.io.av2 import NOMINAL_SIZE, centerline_from_boundaries
from prosim.scene import LaneType, MapFeatureKind, MapRelation

_TYPES = {
    "vehicle": "vehicle",
    "bus": "vehicle",
    "pedestrian": "pedestrian",
    "cyclist": "cyclist",
    "motorcyclist": "cyclist",
}


@pytest.fixture(scope="module")
def sdir(data_root: Path) -> Path:
    dirs = sorted(
        p for p in (data_root / "av2").iterdir() if p.is_dir() and any(p.glob("scenario_*.parquet"))
    )
    assert dirs
    return dirs[0]


@pytest.fixture(scope="module")
def raw(sdir: Path) -> tuple[pa.Table, dict]:
    table = pq.read_table(next(sdir.glob("scenario_*.parquet")))
    return table, json.loads(next(sdir.glob("log_map_archive_*.json")).read_text())


@pytest.fixture(scope="module")
def scene(sdir: Path):  # type: ignore[no-untyped-def]
    return open_source(sdir).load(0)


def test_detection(sdir: Path) -> None:
    assert detect_format(sdir) == "av2"
    assert detect_format(sdir.parent) == "av2"
    parquet = next(sdir.glob("scenario_*.parquet"))
    assert detect_format(parquet) == "av2"
    assert open_source(parquet).load(0).num_agents == open_source(sdir).load(0).num_agents


def test_counts_match_parquet_and_map(scene, raw) -> None:  # type: ignore[no-untyped-def]
    table, m = raw
    ids = table["track_id"].to_pylist()
    assert scene.num_agents == len(set(ids))
    assert int(scene.agents.valid.sum()) == table.num_rows
    assert scene.num_steps == 110 and scene.current_index == 49 and scene.dt == pytest.approx(0.1)
    per_track = {}
    for tid, ty in zip(ids, table["object_type"].to_pylist()):
        per_track[tid] = ty
    want = Counter(_TYPES.get(t, "other") for t in per_track.values())
    assert all(v == want.get(k, 0) for k, v in scene.agents.counts_by_type().items())
    assert scene.sdc_id == "AV"
    focal = table["focal_track_id"][0].as_py()
    assert [scene.agents.ids[i] for i in scene.tracks_to_predict] == [focal]
    scored = {t for t, c in zip(ids, table["object_category"].to_pylist()) if c == 2}
    assert {scene.agents.ids[i] for i in scene.objects_of_interest} == scored
    assert scene.scenario_id == table["scenario_id"][0].as_py()
    counts = scene.map.counts_by_kind()
    assert counts["lane"] == len(m["lane_segments"])
    assert counts["crosswalk"] == len(m["pedestrian_crossings"])
    assert counts["road_edge"] == len(m["drivable_areas"])
    marked = sum(
        (ls["left_lane_mark_type"] != "NONE") + (ls["right_lane_mark_type"] != "NONE")
        for ls in m["lane_segments"].values()
    )
    assert 0 < counts["road_line"] <= marked


def test_values_back_in_the_source_frame(scene, raw) -> None:  # type: ignore[no-untyped-def]
    table, _ = raw
    rows = [r for r in table.to_pylist() if r["track_id"] == "AV"]
    a = scene.sdc_index
    for r in rows[::20]:
        t = r["timestep"]
        assert scene.agents.valid[a, t]
        np.testing.assert_allclose(
            scene.agents.position[a, t, :2] + np.asarray(scene.frame.origin[:2]),
            [r["position_x"], r["position_y"]],
            atol=5e-3,
        )
        np.testing.assert_allclose(scene.agents.velocity[a, t], [r["velocity_x"], r["velocity_y"]], atol=1e-4)
    np.testing.assert_allclose(scene.agents.size[a, rows[0]["timestep"]], NOMINAL_SIZE["vehicle"])


def test_lane_topology_and_types(scene, raw) -> None:  # type: ignore[no-untyped-def]
    _, m = raw
    lane = next(ls for ls in m["lane_segments"].values() if ls["successors"] and ls["lane_type"] == "BIKE")
    i = int(np.flatnonzero(scene.map.feature_ids == lane["id"])[0])
    assert scene.map.subtypes[i] == LaneType.BIKE_LANE
    succ = {int(scene.map.feature_ids[j]) for j in scene.map.neighbors(i, MapRelation.EXIT)}
    present = {int(x) for x in scene.map.feature_ids[scene.map.indices_of(MapFeatureKind.LANE)]}
    assert succ == {s for s in lane["successors"] if s in present}


def test_centerline_is_derived_from_boundaries() -> None:
    left = np.array([[0.0, 2.0, 0.0], [10.0, 2.0, 0.0]])
    right = np.array([[0.0, 0.0, 1.0], [5.0, 0.0, 1.0], [10.0, 0.0, 1.0]])
    c = centerline_from_boundaries(left, right)
    np.testing.assert_allclose(c, [[0, 1, 0.5], [5, 1, 0.5], [10, 1, 0.5]])


def test_derived_centerline_when_absent(sdir: Path, tmp_path: Path, writable_copy, scene) -> None:  # type: ignore[no-untyped-def]
    dst = writable_copy(sdir, tmp_path / sdir.name)
    mf = next(dst.glob("log_map_archive_*.json"))
    m = json.loads(mf.read_text())
    for ls in m["lane_segments"].values():
        del ls["centerline"]
    mf.write_text(json.dumps(m))
    s2 = open_source(dst).load(0)
    assert s2.map.counts_by_kind()["lane"] == scene.map.counts_by_kind()["lane"]
    lane = s2.map.indices_of(MapFeatureKind.LANE)[0]
    assert s2.map.polyline(lane).shape[0] >= 2


def test_missing_map_and_nan_and_truncation_are_errors(sdir: Path, tmp_path: Path, writable_copy) -> None:
    dst = writable_copy(sdir, tmp_path / sdir.name)
    parquet = next(dst.glob("scenario_*.parquet"))
    table = pq.read_table(parquet)
    x = table["position_x"].to_numpy().copy()
    x[7] = np.nan
    k = table.column_names.index("position_x")
    pq.write_table(table.set_column(k, "position_x", pa.array(x)), parquet)
    with pytest.raises(FormatError) as info:
        open_source(dst).load(0)
    assert str(parquet) in str(info.value) and "non-finite position_x" in str(info.value)
    data = parquet.read_bytes()
    parquet.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError) as info:
        open_source(dst).load(0)
    assert str(parquet) in str(info.value) and "\n" not in str(info.value)
    next(dst.glob("log_map_archive_*.json")).unlink()
    with pytest.raises(ProsimError) as info:
        open_source(dst).load(0)
    assert "log_map_archive_" in str(info.value) and "missing" in str(info.value)


def test_duplicate_row_names_the_file_track_and_timestep(sdir: Path, tmp_path: Path, writable_copy) -> None:
    dst = writable_copy(sdir, tmp_path / sdir.name)
    parquet = next(dst.glob("scenario_*.parquet"))
    table = pq.read_table(parquet)
    k = table["track_id"].to_pylist().index("AV") + 3
    t = table["timestep"][k].as_py()
    pq.write_table(pa.concat_tables([table, table.slice(k, 1)]), parquet)
    with pytest.raises(FormatError) as info:
        open_source(dst).load(0)
    assert str(info.value) == (
        f"{parquet}: duplicate rows for track 'AV' at timestep {t}; expected one row per (track_id, timestep)"
    )


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(
    max_examples=30,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(data=st.data())
def test_truncated_or_mutated_inputs_give_a_scene_or_a_clean_error(
    data, sdir: Path, tmp_path_factory: pytest.TempPathFactory, writable_copy, corrupt, scene_or_clean_error
) -> None:
    dst = writable_copy(sdir, tmp_path_factory.mktemp("fuzz") / sdir.name)
    parquet = next(dst.glob("scenario_*.parquet"))
    mapfile = next(dst.glob("log_map_archive_*.json"))
    if data.draw(st.booleans(), label="parquet"):
        parquet.write_bytes(corrupt.truncate(data, parquet.read_bytes()))
    else:
        mapfile.write_bytes(corrupt.mutate(data, mapfile.read_bytes(), b'0123456789-.eE,:[]{}"xyzN '))
    scene_or_clean_error(lambda: open_source(dst).load(0))
