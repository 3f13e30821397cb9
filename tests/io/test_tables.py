"""The helpers the adapters share (prosim.io._tables, prosim.io._common), on small synthetic inputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from pyarrow import feather

from prosim.errors import FormatError, ProsimError
from prosim.io._common import (
    close_ring,
    dataset_dirs,
    drop_closing_point,
    first_appearance,
    malformed_input,
    read_json,
    stable_id,
    stack_signals,
    xyz_points,
)
from prosim.io._tables import ArrowFile, TrackRows, encode_strings, read_table

P = Path("/data/scene.parquet")


def _rows(slot: list[int], step: list[int], ids: list[str] | None = None, num_steps: int = 4) -> TrackRows:
    return TrackRows(
        np.array(slot, np.int64),
        np.array(step, np.int64),
        ids or ["a", "b", "c"],
        num_steps,
        P,
        track_label="agent",
        track_column="agent_id",
        step_column="scene_ts",
    )


def test_dense_and_valid_scatter_rows_and_zero_the_rest() -> None:
    rows = _rows([2, 0, 2], [1, 3, 0])
    x, y = np.array([1.0, 2.0, 3.0]), np.array([10.0, 20.0, 30.0])
    valid = rows.valid()
    assert valid.shape == (3, 4) and valid.sum() == 3 and valid[2, 1] and valid[0, 3] and valid[2, 0]
    one = rows.dense(x)
    assert one.shape == (3, 4) and one[2, 1] == 1.0 and one[0, 3] == 2.0 and one[~valid].tolist() == [0.0] * 9
    xyz = rows.dense(x, y, channels=3)
    assert xyz.shape == (3, 4, 3) and xyz[2, 0].tolist() == [3.0, 30.0, 0.0] and not xyz[1].any()
    xy = rows.dense(x, y)
    assert xy.shape == (3, 4, 2) and xy[0, 3].tolist() == [2.0, 20.0]


def test_duplicate_rows_name_the_file_track_and_step() -> None:
    _rows([0, 1, 2], [0, 0, 0]).check_unique()
    with pytest.raises(FormatError) as info:
        _rows([1, 0, 2, 1, 0, 0], [3, 1, 2, 3, 1, 2]).check_unique()
    # the smallest repeated (slot, step): agent 'a' at step 1 (before 'b' at step 3)
    assert str(info.value) == (
        f"{P}: duplicate rows for agent 'a' at scene_ts 1; expected one row per (agent_id, scene_ts)"
    )


def test_non_finite_values_name_the_value_track_step_and_row() -> None:
    table = pa.table(
        {"x": [1.0, 2.0, float("inf"), float("nan")], "n": pa.array([1, None, 3, 4], pa.int64())}
    )
    rows = _rows([0, 1, 2, 0], [0, 0, 3, 1])
    with pytest.raises(FormatError) as info:
        rows.column(table, "x")
    assert str(info.value) == (
        f"{P}: non-finite x inf for agent 'c' at scene_ts 3 (row 2); expected finite numbers"
    )
    with pytest.raises(FormatError, match=r"non-finite n nan for agent 'b' at scene_ts 0 \(row 1\)"):
        rows.column(table, "n")  # a null reads as NaN
    good = rows.column(pa.table({"x": [1, 2, 3, 4]}), "x")
    assert good.dtype == np.float64 and good.tolist() == [1.0, 2.0, 3.0, 4.0]


def test_encode_strings_merges_repeated_dictionary_values_and_refuses_nulls() -> None:
    values, codes = encode_strings(pa.chunked_array([["b", "a"], ["b", "c"]]), "track_id", P)
    assert values == ["a", "b", "c"] and codes.tolist() == [1, 0, 1, 2]
    # a pre-encoded column whose dictionary repeats "x": both codes read as the same value
    pre = pa.DictionaryArray.from_arrays(pa.array([0, 1, 2, 1], pa.int32()), pa.array(["x", "y", "x"]))
    values, codes = encode_strings(pre, "track_id", P)
    assert values == ["x", "y"] and codes.tolist() == [0, 1, 0, 1]
    values, codes = encode_strings(pa.array([7, 12, 7]), "lane_id", P)  # numbers are read as strings
    assert values == ["12", "7"] and codes.tolist() == [1, 0, 1]
    with pytest.raises(FormatError) as info:
        encode_strings(pa.array(["a", "b", None]), "lane_id", P)
    assert str(info.value) == f"{P}: null lane_id at row 2; expected a value in every row"


@pytest.mark.parametrize("kind", list(ArrowFile))
def test_read_table_names_missing_columns_and_truncation(kind: ArrowFile, tmp_path: Path) -> None:
    path = tmp_path / "t.arrow"
    table = pa.table({"a": np.arange(1000), "b": np.zeros(1000)})
    (pq.write_table if kind is ArrowFile.PARQUET else feather.write_feather)(table, path)
    assert read_table(path, kind, ("a", "b")).num_rows == 1000
    with pytest.raises(FormatError, match=r"missing columns \['c', 'd'\]; expected \['a', 'c', 'd'\]"):
        read_table(path, kind, ("a", "c", "d"))
    path.write_bytes(path.read_bytes()[:300])
    with pytest.raises(FormatError) as info:
        read_table(path, kind, ("a",))
    msg = str(info.value)
    assert msg.startswith(f"{path}: not a readable {kind.value} file (truncated?)") and "\n" not in msg
    with pytest.raises(FormatError, match="missing file"):
        read_table(tmp_path / "absent", kind, ("a",))


def test_dataset_dirs_one_dataset_or_a_directory_of_them(tmp_path: Path) -> None:
    def is_dataset(p: Path) -> bool:
        return p.is_dir() and (p / "data.bin").is_file()

    for name in ("b", "a", "c"):
        (tmp_path / name).mkdir()
    (tmp_path / "a" / "data.bin").write_bytes(b"")
    (tmp_path / "b" / "data.bin").write_bytes(b"")
    (tmp_path / "loose.bin").write_bytes(b"")
    assert list(dataset_dirs(tmp_path, is_dataset)) == [tmp_path / "a", tmp_path / "b"]  # name order
    assert list(dataset_dirs(tmp_path / "b", is_dataset)) == [tmp_path / "b"]
    assert list(dataset_dirs(tmp_path / "c", is_dataset)) == []
    assert list(dataset_dirs(tmp_path / "loose.bin", is_dataset)) == []
    assert list(dataset_dirs(tmp_path / "absent", is_dataset)) == []


def test_read_json_errors_name_the_file_line_and_column(tmp_path: Path) -> None:
    path = tmp_path / "m.json"
    path.write_text(json.dumps({"a": [1, 2]}))
    assert read_json(path) == {"a": [1, 2]}
    path.write_text('{"a": [1,\n  2,,]}')
    with pytest.raises(FormatError) as info:
        read_json(path, "map")
    assert str(info.value) == (
        f"{path}: map is not valid JSON (truncated?): Expecting value at line 2 column 5"
    )
    with pytest.raises(FormatError, match=r"m\.json: not valid JSON \(truncated\?\)"):
        read_json(path)
    path.write_bytes(b'{"a": "\xff\xfe"}')
    with pytest.raises(FormatError, match="cannot read map JSON"):
        read_json(path, "map")
    with pytest.raises(FormatError, match="cannot read JSON"):
        read_json(tmp_path / "absent.json")


def test_malformed_input_locates_errors_and_lets_bugs_through() -> None:
    with pytest.raises(FormatError) as info, malformed_input(P, "not a thing"):
        {}["lanes"]
    assert str(info.value) == f"{P}: not a thing (KeyError: 'lanes')"
    with pytest.raises(ProsimError) as info, malformed_input(P, "not a thing"):
        raise ProsimError("bad value", field="x")
    assert str(info.value) == f"{P}, field x: bad value"
    # an error that already names a file keeps it
    with pytest.raises(FormatError) as info, malformed_input(P, "not a thing"):
        raise FormatError("bad", path="/other")
    assert str(info.value) == "/other: bad"
    with (
        pytest.raises(FormatError, match=r"not a thing \(ArithmeticError: x\)"),
        malformed_input(P, "not a thing", also=(ArithmeticError,)),
    ):
        raise ArithmeticError("x")
    with pytest.raises(RuntimeError), malformed_input(P, "not a thing"):
        raise RuntimeError("a bug, not bad input")


def test_rings_and_ids() -> None:
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 0.0]])
    assert drop_closing_point(square).shape == (3, 2)
    assert drop_closing_point(square[:3]).shape == (3, 2)
    assert drop_closing_point(square[:1]).shape == (1, 2)
    assert close_ring(square[:3]).tolist() == square.tolist()
    assert close_ring(square).shape == (4, 2) and close_ring(square[:1]).shape == (1, 2)
    assert stable_id("lane-abc") == stable_id("lane-abc") != stable_id("lane-abd")
    assert 0 <= stable_id("lane-abc") < 1 << 62


def test_first_appearance_numbers_groups_in_order_of_first_occurrence() -> None:
    values, first, group = first_appearance(np.array([30, 10, 30, 20, 10, 30]))
    assert values.tolist() == [30, 10, 20] and first.tolist() == [0, 1, 3]
    assert group.tolist() == [0, 1, 0, 2, 1, 0]
    rows = np.array([[5, 1], [2, 2], [5, 1], [5, 2]])  # a row is one key
    values, first, group = first_appearance(rows)
    assert values.tolist() == [[5, 1], [2, 2], [5, 2]] and first.tolist() == [0, 1, 3]
    assert group.tolist() == [0, 1, 0, 2] and (values[group] == rows).all()
    values, first, group = first_appearance(np.zeros(0, np.int64))
    assert values.size == first.size == group.size == 0


def test_xyz_points_and_signal_stacking() -> None:
    pts = xyz_points([{"x": 1, "y": 2}, {"x": 3.5, "y": 4, "z": -1}], "roads[0].geometry", P)
    assert pts.dtype == np.float64 and pts.tolist() == [[1.0, 2.0, 0.0], [3.5, 4.0, -1.0]]
    assert xyz_points([], "roads[0].geometry", P).shape == (0, 3)
    for bad in ([{"x": 1}], [{"x": "east", "y": 0}], [[1, 2]], 7):
        with pytest.raises(FormatError) as info:
            xyz_points(bad, "objects[3].position", P)
        assert str(info.value) == f"{P}, field objects[3].position: expected a list of {{x, y[, z]}} points"
    lanes, states, stops = stack_signals([], [], [], 5)
    assert (lanes.shape, lanes.dtype, states.shape, states.dtype, stops.shape) == (
        (0,),
        np.int64,
        (0, 5),
        np.int8,
        (0, 3),
    )
    lanes, states, stops = stack_signals(
        [4, 9], [np.ones(5, np.int8), np.zeros(5, np.int8)], [np.zeros(3), np.ones(3)], 5
    )
    assert lanes.tolist() == [4, 9] and states.shape == (2, 5) and states.dtype == np.int8
    assert stops.tolist() == [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]
