"""Native caches whose files pass their checksums but are malformed or disagree (issue 13): every
case is a FormatError naming the file, record and field; an edited index or a shard changed together
with its index is refused."""

from __future__ import annotations

import json
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import prosim.api as ps
from prosim.errors import FormatError
from prosim.io.cache import CacheWriter, NativeDataset, _Encoded, _finalize, _pad, _write_shard, encode_scene


def _split(record: bytes) -> tuple[dict[str, Any], bytes]:
    (hlen,) = struct.unpack_from("<I", record, 4)
    base = 8 + hlen
    base += _pad(base)
    return json.loads(record[8 : 8 + hlen]), record[base:]


def _join(header: Any, blob: bytes) -> bytes:
    head = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
    prefix = b"PSR1" + struct.pack("<I", len(head)) + head
    return prefix + b"\0" * _pad(len(prefix)) + blob


@pytest.fixture(scope="module")
def scene():
    return ps.load_scene("embedded#0")


def _cache_with(tmp_path: Path, record: bytes, scenario_id: str | None, summary: dict) -> Path:
    out = tmp_path / "c"
    (out / "shards").mkdir(parents=True)
    side = _write_shard(out, 0, [_Encoded(0, scenario_id, record, summary)])
    _finalize(out, 64, [side])
    return out


def _drop(key: str) -> Callable[[dict], Any]:
    def edit(h: dict) -> Any:
        del h[key]
        return h

    return edit


def _set(key: str, value: Any) -> Callable[[dict], Any]:
    def edit(h: dict) -> Any:
        h[key] = value
        return h

    return edit


def _array(k: int, col: int, value: Any) -> Callable[[dict], Any]:
    def edit(h: dict) -> Any:
        h["arrays"][k][col] = value
        return h

    return edit


HEADER_EDITS = {
    "no_frame": (_drop("frame"), "frame"),
    "no_arrays": (_drop("arrays"), "arrays"),
    "not_object": (lambda h: [h], None),
    "agent_ids_int": (_set("agent_ids", 5), "agent_ids"),
    "agent_id_not_str": (lambda h: {**h, "agent_ids": [1] * len(h["agent_ids"])}, "agent_ids"),
    "source_str": (_set("source", "x"), "source"),
    "origin_bad": (lambda h: {**h, "frame": {"name": "x", "origin": ["a"]}}, "frame.origin"),
    "object_dtype": (_array(1, 1, "|O"), "arrays[1].dtype"),
    "huge_shape": (_array(1, 2, [1 << 39, 1 << 39]), "arrays[1]"),
    "negative_offset": (_array(1, 3, -64), "arrays[1]"),
    "shape_mismatch": (_array(1, 2, [1]), None),
    "array_row_short": (lambda h: {**h, "arrays": [r[:2] for r in h["arrays"]]}, "arrays[0]"),
    "unknown_array": (_array(0, 0, "evil"), "arrays[0]"),
    "current_index_str": (_set("current_index", "x"), "current_index"),
    "sdc_out_of_range": (_set("sdc_index", 10_000), None),
}


@pytest.mark.parametrize("case", sorted(HEADER_EDITS))
def test_malformed_records_are_format_errors(tmp_path: Path, scene, case: str) -> None:
    edit, field = HEADER_EDITS[case]
    header, blob = _split(encode_scene(scene))
    record = _join(edit(header), blob)
    out = _cache_with(tmp_path, record, scene.scenario_id, scene.summary())
    ds = NativeDataset(out)
    with pytest.raises(Exception) as info:
        ds.load(0)
    err = info.value
    assert isinstance(err, (FormatError,)) or type(err).__name__ == "SceneValidationError", repr(err)
    msg = str(err)
    assert "shard-00000.bin" in msg and "record 0" in msg and "\n" not in msg, msg
    if field is not None:
        assert f"field {field}" in msg, msg


def test_valid_crafted_cache_loads(tmp_path: Path, scene) -> None:
    header, blob = _split(encode_scene(scene))
    out = _cache_with(tmp_path, _join(header, blob), scene.scenario_id, scene.summary())
    assert NativeDataset(out).load(0).scenario_id == scene.scenario_id


def _two_scene_cache(tmp_path: Path) -> Path:
    out = tmp_path / "two"
    with CacheWriter(out, shard_size=4) as w:
        for name in ("embedded#0", "embedded#1"):
            w.add(ps.load_scene(name))
    return out


def _rewrite_index(out: Path, column: str, values: list) -> None:
    table = pq.read_table(out / "index.parquet")
    i = table.schema.get_field_index(column)
    table = table.set_column(i, table.schema.field(column), pa.array(values, table.schema.field(column).type))
    pq.write_table(table, out / "index.parquet")


def test_edited_index_scenario_id_is_refused(tmp_path: Path) -> None:
    out = _two_scene_cache(tmp_path)
    ds = NativeDataset(out)
    ids = ds.scenario_ids
    _rewrite_index(out, "scenario_id", [ids[1], ids[1]])  # row 0 now claims scene 1's id
    ds = NativeDataset(out)
    with pytest.raises(FormatError) as info:
        ds.find(ids[1])
    msg = str(info.value)
    assert "index.parquet" in msg and "record 0" in msg and "field scenario_id" in msg


def test_shard_changed_with_its_index_is_refused(tmp_path: Path) -> None:
    import crc32c

    out = _two_scene_cache(tmp_path)
    ds = NativeDataset(out)
    off, length = int(ds._offset[1]), int(ds._length[1])
    shard = out / "shards" / "shard-00000.bin"
    data = bytearray(shard.read_bytes())
    header, blob = _split(bytes(data[off : off + length]))
    pos = header["arrays"][1]  # agents.position: move every agent 1 km
    arr = np.frombuffer(blob, np.dtype(pos[1]), int(np.prod(pos[2])), pos[3]).copy() + 1000.0
    blob = blob[: pos[3]] + arr.tobytes() + blob[pos[3] + arr.nbytes :]
    record = _join(header, blob)
    assert len(record) == length
    data[off : off + length] = record
    shard.write_bytes(bytes(data))
    crcs = pq.read_table(out / "index.parquet").column("crc32c").to_pylist()
    crcs[1] = crc32c.crc32c(record)
    _rewrite_index(out, "crc32c", crcs)
    ds = NativeDataset(out)
    with pytest.raises(FormatError) as info:
        ds.load(1)
    assert "field manifest.shards[0].crc32c" in str(info.value)
    assert NativeDataset(out, verify=False).load(1) is not None  # opting out of checks still reads


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda m: {**m, "shards": 5}, "shards"),
        (lambda m: {**m, "shards": [{**m["shards"][0], "name": "../../etc/passwd"}]}, "shards[0]"),
        (lambda m: {**m, "num_scenes": "2"}, "num_scenes"),
        (lambda m: {**m, "num_scenes": 3}, "num_scenes"),
        (lambda m: [m], None),
        (lambda m: {**m, "shards": [{**m["shards"][0], "crc32c": None}]}, "shards[0]"),
    ],
)
def test_malformed_manifest_is_a_format_error(tmp_path: Path, edit, field) -> None:
    out = _two_scene_cache(tmp_path)
    m = json.loads((out / "manifest.json").read_text())
    (out / "manifest.json").write_text(json.dumps(edit(m)))
    with pytest.raises(FormatError) as info:
        NativeDataset(out)
    assert "manifest.json" in str(info.value)
    if field:
        assert f"field {field}" in str(info.value)


def test_index_rows_outside_the_shards(tmp_path: Path) -> None:
    out = _two_scene_cache(tmp_path)
    _rewrite_index(out, "shard", [0, 7])
    with pytest.raises(FormatError, match="record 1"):
        NativeDataset(out)


@pytest.mark.parametrize("summary", ["{}", '{"scenario_id": 5}', "[1]", "zzz"])
def test_malformed_stored_summaries(tmp_path: Path, summary: str) -> None:
    from prosim.cli import main

    out = _two_scene_cache(tmp_path)
    col = pq.read_table(out / "index.parquet").column("summary").to_pylist()
    _rewrite_index(out, "summary", [col[0], summary])
    with pytest.raises(FormatError) as info:
        NativeDataset(out).summaries()
    assert "index.parquet" in str(info.value) and "record 1" in str(info.value)
    assert main(["inspect", str(out)]) == 2  # one line, no traceback (found by scripts/fuzz.sh)
