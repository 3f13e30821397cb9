"""TFRecord framing: round trips, CRC checks against an independent CRC32C, errors, random access."""

from __future__ import annotations

import os
import pickle
import struct
import time
from pathlib import Path

import numpy as np
import pytest

from prosim.errors import FormatError
from prosim.io.tfrecord import (
    FOOTER_BYTES,
    HEADER_BYTES,
    TFRecordFile,
    encode_record,
    iter_records,
    masked_crc32c,
    read_first_record,
    write_tfrecord,
)


def _crc32c_bitwise(data: bytes) -> int:
    """Reference CRC32C (Castagnoli, reflected polynomial 0x82F63B78), bit by bit."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0x82F63B78 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


def _masked_reference(data: bytes) -> int:
    crc = _crc32c_bitwise(data)
    return ((((crc >> 15) | (crc << 17)) & 0xFFFFFFFF) + 0xA282EAD8) & 0xFFFFFFFF


PAYLOADS = [b"", b"a", b"hello world" * 7, bytes(range(256)) * 3]


def test_masked_crc_matches_independent_reference() -> None:
    rng = np.random.default_rng(0)
    assert _crc32c_bitwise(b"123456789") == 0xE3069283  # the standard CRC-32C check value
    for n in (0, 1, 7, 64, 1000):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert masked_crc32c(data) == _masked_reference(data)


def test_encode_record_layout() -> None:
    payload = b"payload bytes"
    rec = encode_record(payload)
    length, len_crc = struct.unpack("<QI", rec[:12])
    assert length == len(payload)
    assert len_crc == _masked_reference(rec[:8])
    assert rec[12 : 12 + length] == payload
    assert struct.unpack("<I", rec[-4:])[0] == _masked_reference(payload)
    assert len(rec) == HEADER_BYTES + len(payload) + FOOTER_BYTES


def test_round_trip_random_access_and_streaming(tmp_path: Path) -> None:
    path = tmp_path / "x.tfrecord"
    assert write_tfrecord(path, PAYLOADS) == len(PAYLOADS)
    f = TFRecordFile(path)
    assert len(f) == len(PAYLOADS)
    assert list(iter_records(path)) == PAYLOADS
    assert [f.read(i) for i in (3, 0, 2, 1)] == [PAYLOADS[i] for i in (3, 0, 2, 1)]
    expected_offsets = np.cumsum([0] + [HEADER_BYTES + len(p) + FOOTER_BYTES for p in PAYLOADS[:-1]])
    assert f.offsets.tolist() == expected_offsets.tolist()
    assert f.lengths.tolist() == [len(p) for p in PAYLOADS]
    assert read_first_record(path) == PAYLOADS[0]
    with pytest.raises(IndexError):
        f.read(len(PAYLOADS))
    clone = pickle.loads(pickle.dumps(f))
    assert clone.read(3) == PAYLOADS[3]
    f.close()
    assert f.read(1) == PAYLOADS[1]  # reopens lazily


def test_empty_file(tmp_path: Path) -> None:
    path = tmp_path / "empty.tfrecord"
    assert write_tfrecord(path, []) == 0
    assert len(TFRecordFile(path)) == 0
    assert list(iter_records(path)) == []
    assert read_first_record(path) is None


def test_atomic_write_leaves_nothing_on_failure(tmp_path: Path) -> None:
    path = tmp_path / "out.tfrecord"

    def payloads():
        yield b"one"
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        write_tfrecord(path, payloads())
    assert not path.exists()
    assert list(tmp_path.iterdir()) == []


def _corrupt(tmp_path: Path, mutate) -> Path:
    path = tmp_path / "bad.tfrecord"
    data = bytearray(b"".join(encode_record(p) for p in PAYLOADS))
    path.write_bytes(bytes(mutate(data)))
    return path


def _second_record_offset() -> int:
    return HEADER_BYTES + len(PAYLOADS[0]) + FOOTER_BYTES


def _flip(pos: int):
    def mutate(data: bytearray) -> bytearray:
        data[pos] ^= 0x40
        return data

    return mutate


@pytest.mark.parametrize(
    "case, mutate, record, words",
    [
        ("truncated header", lambda d: d[: _second_record_offset() + 5], 1, "truncated record header"),
        ("truncated payload", lambda d: d[:-3], 3, "truncated payload"),
        ("length flipped", _flip(_second_record_offset() + 1), 1, "length CRC mismatch"),
        ("length crc flipped", _flip(_second_record_offset() + 9), 1, "length CRC mismatch"),
    ],
)
def test_header_errors_name_file_and_record(
    tmp_path: Path, case: str, mutate, record: int, words: str
) -> None:
    path = _corrupt(tmp_path, mutate)
    for attempt in (lambda: TFRecordFile(path), lambda: list(iter_records(path))):
        with pytest.raises(FormatError) as info:
            attempt()
        msg = str(info.value)
        assert str(path) in msg and f"record {record}" in msg and words in msg, (case, msg)
        assert "\n" not in msg


@pytest.mark.parametrize(
    "pos_in_record, in_payload", [(HEADER_BYTES, True), (HEADER_BYTES + len(PAYLOADS[1]) + 1, False)]
)
def test_data_crc_mismatch(tmp_path: Path, pos_in_record: int, in_payload: bool) -> None:
    path = _corrupt(tmp_path, _flip(_second_record_offset() + pos_in_record))
    f = TFRecordFile(path)  # headers are fine: indexing succeeds
    assert f.read(0) == PAYLOADS[0]
    with pytest.raises(FormatError, match=r"record 1: data CRC mismatch"):
        f.read(1)
    assert f.read(2) == PAYLOADS[2]
    with pytest.raises(FormatError, match=r"record 1: data CRC mismatch"):
        list(iter_records(path))
    assert (TFRecordFile(path, verify=False).read(1) != PAYLOADS[1]) == in_payload


def test_file_shrinking_after_indexing(tmp_path: Path) -> None:
    path = tmp_path / "x.tfrecord"
    write_tfrecord(path, PAYLOADS)
    f = TFRecordFile(path)
    with open(path, "r+b") as handle:
        handle.truncate(int(f.offsets[3]) + 20)
    with pytest.raises(FormatError, match="record 3: truncated payload"):
        f.read(3)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="cannot open"):
        TFRecordFile(tmp_path / "nope.tfrecord")


def test_index_seeks_past_payloads(tmp_path: Path) -> None:
    """A (sparse) file with a 2 GiB record indexes instantly: payloads are never read."""
    path = tmp_path / "sparse.tfrecord"
    length = 2 << 30
    header = struct.pack("<Q", length)
    with open(path, "wb") as handle:
        handle.write(header + struct.pack("<I", masked_crc32c(header)))
        handle.truncate(HEADER_BYTES + length + FOOTER_BYTES)
    try:
        start = time.perf_counter()
        f = TFRecordFile(path)
        assert time.perf_counter() - start < 1.0
        assert len(f) == 1 and int(f.lengths[0]) == length
        with pytest.raises(FormatError, match="first record is"):
            read_first_record(path, max_bytes=1 << 20)
    finally:
        os.unlink(path)


@pytest.mark.data
def test_real_womd_file_random_equals_sequential(womd_dir: Path, tmp_path: Path) -> None:
    payloads = [
        next(iter_records(womd_dir / name))
        for name in ("motion_data_one_scenario.tfrecord", "womd_scenario_input.tfrecord")
    ]
    path = tmp_path / "multi.tfrecord-00000-of-00001"
    write_tfrecord(path, payloads * 3)
    f = TFRecordFile(path)
    sequential = list(iter_records(path))
    order = np.random.default_rng(1).permutation(len(f))
    assert [f.read(int(i)) for i in order] == [sequential[int(i)] for i in order]
    assert sequential == payloads * 3


def test_gzip_compressed_file_is_named(tmp_path: Path) -> None:
    import gzip

    path = tmp_path / "x.tfrecord"
    path.write_bytes(gzip.compress(b"".join(encode_record(p) for p in PAYLOADS)))
    with pytest.raises(FormatError, match="record 0: the file is gzip-compressed"):
        TFRecordFile(path)
