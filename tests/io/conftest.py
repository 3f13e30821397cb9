"""Helpers shared by the reader tests, as fixtures (``tests/`` is not a package).

* ``wire``: an independent protobuf wire-format walker (shares no code with prosim's schema or
  loaders), for expected values read straight off the bytes.
* ``writable_copy``: copy read-only real data into ``tmp_path`` so a test can damage it.
* ``corrupt``: hypothesis-driven truncation / byte mutation of a file's bytes.
* ``scene_or_clean_error``: the fuzz-test verdict: a complete scene or a one-line ProsimError.
"""

from __future__ import annotations

import shutil
import struct
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import strategies as st

from prosim.errors import ProsimError
from prosim.scene import Scene

WireValue = int | bytes


class WireWalker:
    """Minimal protobuf wire-format reader: ``walk(buf)`` -> ``[(field number, wire type, value)]``
    with value an int (varint) or bytes (fixed64, fixed32, length-delimited)."""

    @staticmethod
    def varint(buf: bytes, pos: int) -> tuple[int, int]:
        """(value, position after it) of the varint at ``pos``."""
        result = shift = 0
        while True:
            b = buf[pos]
            pos += 1
            result |= (b & 0x7F) << shift
            if b < 0x80:
                return result, pos
            shift += 7

    @classmethod
    def walk(cls, buf: bytes) -> list[tuple[int, int, WireValue]]:
        """The top-level fields of one serialised message, in wire order."""
        out: list[tuple[int, int, WireValue]] = []
        pos = 0
        while pos < len(buf):
            tag, pos = cls.varint(buf, pos)
            field, wire = tag >> 3, tag & 7
            val: WireValue
            if wire == 0:
                val, pos = cls.varint(buf, pos)
            elif wire == 1:
                val, pos = buf[pos : pos + 8], pos + 8
            elif wire == 2:
                n, pos = cls.varint(buf, pos)
                val, pos = buf[pos : pos + n], pos + n
            elif wire == 5:
                val, pos = buf[pos : pos + 4], pos + 4
            else:
                raise ValueError(f"wire type {wire}")
            out.append((field, wire, val))
        return out

    @classmethod
    def fields(cls, buf: bytes, number: int) -> list[WireValue]:
        """Every value of field ``number`` (repeated fields in order)."""
        return [v for f, _, v in cls.walk(buf) if f == number]

    @staticmethod
    def signed(v: int) -> int:
        """A varint read as int64 (two's complement)."""
        return v - (1 << 64) if v >= 1 << 63 else v

    @classmethod
    def last_int(cls, buf: bytes, number: int, default: int = 0) -> int:
        """The int64 value of varint field ``number`` (the last occurrence wins, as in protobuf)."""
        vals = cls.fields(buf, number)
        return cls.signed(vals[-1]) if vals else default  # type: ignore[arg-type]

    @classmethod
    def double(cls, buf: bytes, number: int) -> float:
        """The double value of fixed64 field ``number`` (0.0 when absent)."""
        vals = cls.fields(buf, number)
        return struct.unpack("<d", vals[-1])[0] if vals else 0.0  # type: ignore[arg-type]

    @classmethod
    def packed_varints(cls, data: bytes) -> list[int]:
        """The int64 values of a packed repeated varint field's payload."""
        out, pos = [], 0
        while pos < len(data):
            n, pos = cls.varint(data, pos)
            out.append(cls.signed(n))
        return out


@pytest.fixture(scope="session")
def wire() -> type[WireWalker]:
    return WireWalker


def _writable_copy(src: Path, dst: Path) -> Path:
    """Copy file or tree ``src`` to ``dst`` (parents created) with write permission on every file
    (0o644) and directory (0o755): the shared data is read-only, and copies keep its modes."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    if src.is_dir():
        shutil.copytree(src, dst)
        copied = [dst, *dst.rglob("*")]
    else:
        shutil.copy(src, dst)
        copied = [dst]
    for p in copied:
        p.chmod(0o755 if p.is_dir() else 0o644)
    return dst


@pytest.fixture(scope="session")
def writable_copy() -> Callable[[Path, Path], Path]:
    return _writable_copy


class Corrupt:
    """Damage ``raw`` bytes from a hypothesis ``data`` object (draws are labelled for reports)."""

    @staticmethod
    def truncate(data: st.DataObject, raw: bytes) -> bytes:
        """``raw`` cut to a drawn length in ``[0, len(raw))``."""
        return raw[: data.draw(st.integers(0, len(raw) - 1), label="cut")]

    @staticmethod
    def mutate(data: st.DataObject, raw: bytes, alphabet: bytes | None = None) -> bytes:
        """``raw`` with 1 to 8 drawn positions overwritten by a drawn byte (any byte, or one of
        ``alphabet``: e.g. JSON punctuation and digits, so that the text stays nearly valid)."""
        blob = bytearray(raw)
        byte = st.integers(0, 255) if alphabet is None else st.sampled_from(alphabet)
        for _ in range(data.draw(st.integers(1, 8), label="n")):
            i = data.draw(st.integers(0, len(raw) - 1), label="at")
            blob[i] = data.draw(byte, label="byte")
        return bytes(blob)


@pytest.fixture(scope="session")
def corrupt() -> type[Corrupt]:
    return Corrupt


def _scene_or_clean_error(load: Callable[[], Scene]) -> None:
    """``load()`` returns a complete :class:`Scene` or raises a one-line :class:`ProsimError`."""
    try:
        scene = load()
    except ProsimError as err:
        assert "\n" not in str(err)
    else:
        assert isinstance(scene, Scene) and not scene.incomplete


@pytest.fixture(scope="session")
def scene_or_clean_error() -> Callable[[Callable[[], Scene]], None]:
    return _scene_or_clean_error
