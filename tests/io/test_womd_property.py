"""Property test: truncated and mutated real WOMD records give a clean ProsimError or a valid, complete
scene -- never another exception, a hang or a silently partial scene."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prosim.errors import ProsimError
from prosim.io import detect_format, open_source
from prosim.io import womd_proto as wp
from prosim.io.tfrecord import encode_record, iter_records
from prosim.scene import Scene

pytestmark = pytest.mark.data  # every test reads the shipped WOMD records

SOURCES = (
    ("motion_data_one_scenario.tfrecord", "womd"),
    ("womd_scenario_input.tfrecord", "womd"),
    ("motion_data_one_example.tfrecord", "womd_example"),
)


@pytest.fixture(scope="module")
def records(womd_dir: Path) -> list[bytes]:
    return [next(iter_records(womd_dir / name)) for name, _ in SOURCES]


@pytest.fixture(scope="module")
def scratch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("womd_property")


# A position inside a record: anywhere, or near its start (where the scalar header fields and first
# tracks / features sit), so hypothesis also explores structure, not only map coordinates.
_POS = st.one_of(st.floats(0.0, 1.0, exclude_max=True), st.integers(0, 4096))


def _at(pos: float, n: int) -> int:
    return min(int(pos * n), n - 1) if isinstance(pos, float) else min(pos, n - 1)


@st.composite
def mutations(draw):
    source = draw(st.integers(0, len(SOURCES) - 1))
    op = draw(
        st.sampled_from(
            ["truncate_file", "flip_file", "flip_payload", "cut_payload", "delete_span", "insert_bytes"]
        )
    )
    return (
        source,
        op,
        draw(_POS),
        draw(st.integers(1, 255)),
        draw(st.binary(min_size=1, max_size=16)),
        draw(st.integers(1, 64)),
    )


def _apply(record: bytes, op: str, pos, xor: int, blob: bytes, span: int) -> tuple[bytes, bytes | None]:
    """``(file bytes, payload or None if the framing itself is broken)``."""
    framed = encode_record(record)
    if op == "truncate_file":
        return framed[: _at(pos, len(framed))], None
    if op == "flip_file":
        data = bytearray(framed)
        data[_at(pos, len(data))] ^= xor
        return bytes(data), None
    i = _at(pos, len(record))
    if op == "flip_payload":
        data = bytearray(record)
        data[i] ^= xor
        payload = bytes(data)
    elif op == "cut_payload":
        payload = record[:i]
    elif op == "delete_span":
        payload = record[:i] + record[i + span :]
    else:
        payload = record[:i] + blob + record[i:]
    return encode_record(payload), payload


def _check_complete(scene: Scene, payload: bytes, fmt: str) -> None:
    """A returned scene holds everything the (independently parsed) payload holds, or says what not."""
    scene.validate()
    if fmt == "womd":
        try:
            msg = wp.parse_scenario(payload)
        except ProsimError:
            return  # bytes the loader never reads (e.g. lane boundaries) may be broken
        assert scene.num_agents == len(msg.tracks)
        assert scene.num_steps == len(msg.timestamps_seconds)
        with_kind = sum(1 for f in msg.map_features if f.WhichOneof("feature_data") is not None)
        assert scene.map.num_features == with_kind
        if with_kind != len(msg.map_features):
            assert any("skipped" in reason for reason in scene.incomplete)
    else:
        ex = wp.parse_example(payload)
        ids = np.array(ex.features.feature["state/id"].float_list.value)
        assert scene.num_agents == int((ids >= 0).sum())
        assert scene.num_steps == 91


@pytest.mark.timeout(120)
@settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(case=mutations())
def test_mutated_records_fail_cleanly_or_load_completely(records: list[bytes], scratch: Path, case) -> None:
    source, op, pos, xor, blob, span = case
    name, fmt = SOURCES[source]
    data, payload = _apply(records[source], op, pos, xor, blob, span)
    path = scratch / name
    path.write_bytes(data)
    try:
        detect_format(path)
    except ProsimError:
        pass
    try:
        reader = open_source(path, fmt)
        scenes = [reader.load(i) for i in range(len(reader))]
    except ProsimError as err:
        assert "\n" not in str(err) and str(path) in str(err)
        return
    if payload is None:
        # every byte of a framed record is covered by a CRC: a broken frame can only load when the
        # file was cut to nothing
        assert data == b"" and scenes == []
        return
    assert len(scenes) == 1
    _check_complete(scenes[0], payload, fmt)
