"""TFRecord framing, read and written without TensorFlow.

A TFRecord file is a sequence of records, each framed as::

    uint64  length                       (little endian)
    uint32  masked_crc32c(length bytes)
    byte    data[length]
    uint32  masked_crc32c(data)

where ``masked_crc32c(x) = ((c >> 15) | (c << 17)) + 0xa282ead8 (mod 2**32)`` with ``c`` the CRC32C
(Castagnoli) of ``x``. Both checksums are verified with the ``crc32c`` package.

:class:`TFRecordFile` indexes a file by scanning only the 12-byte headers (it seeks past payloads, so
indexing a multi-GB shard reads a few kilobytes), then reads any record by index with one positioned
read. :func:`iter_records` streams a file record by record without building an index. Neither ever
reads the whole file into memory.

Every framing problem raises :class:`prosim.errors.FormatError` naming the file and the record index.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import BinaryIO

import crc32c as _crc32c
import numpy as np

from prosim.errors import FormatError
from prosim.utils.atomic import atomic_write

__all__ = [
    "FOOTER_BYTES",
    "HEADER_BYTES",
    "TFRecordFile",
    "encode_record",
    "iter_records",
    "masked_crc32c",
    "read_first_record",
    "write_tfrecord",
]

#: Bytes before a record's payload: the uint64 length and its uint32 masked CRC.
HEADER_BYTES = 12
#: Bytes after a record's payload: the uint32 masked CRC of the payload.
FOOTER_BYTES = 4
_MASK_DELTA = 0xA282EAD8
_LEN = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_HEADER = struct.Struct("<QI")


def masked_crc32c(data: bytes | bytearray | memoryview) -> int:
    """The TFRecord masked CRC32C of ``data`` (a uint32)."""
    crc = _crc32c.crc32c(data)
    return ((((crc >> 15) | (crc << 17)) & 0xFFFFFFFF) + _MASK_DELTA) & 0xFFFFFFFF


def encode_record(payload: bytes) -> bytes:
    """One framed record (header, payload, footer) for ``payload``."""
    length = _LEN.pack(len(payload))
    return b"".join((length, _U32.pack(masked_crc32c(length)), payload, _U32.pack(masked_crc32c(payload))))


def write_tfrecord(path: str | os.PathLike[str], payloads: Iterable[bytes]) -> int:
    """Write ``payloads`` as a TFRecord file, atomically (a temporary file renamed into place).

    Returns the number of records written.
    """
    count = 0
    with atomic_write(path, "wb") as handle:
        for payload in payloads:
            handle.write(encode_record(bytes(payload)))
            count += 1
    return count


def _check_header(path: Path, record: int, offset: int, header: bytes) -> int:
    """Validate a 12-byte header; return the payload length."""
    length, crc = _HEADER.unpack(header)
    if masked_crc32c(header[:8]) != crc:
        if offset == 0 and header[:2] == b"\x1f\x8b":
            raise FormatError(
                "the file is gzip-compressed; decompress it first (e.g. gunzip -c FILE > "
                "FILE.tfrecord): compressed TFRecords are not read",
                path=path,
                record=record,
            )
        raise FormatError(
            f"length CRC mismatch in the record header at byte {offset} (corrupt file or not a TFRecord)",
            path=path,
            record=record,
        )
    return length


def _check_payload(path: Path, record: int, payload: bytes, footer: bytes) -> None:
    if masked_crc32c(payload) != _U32.unpack(footer)[0]:
        raise FormatError(
            f"data CRC mismatch ({len(payload)}-byte payload is corrupt)", path=path, record=record
        )


def iter_records(path: str | os.PathLike[str], verify: bool = True) -> Iterator[bytes]:
    """Stream the payloads of a TFRecord file in order, one record in memory at a time.

    Args:
        path: the file.
        verify: check the data CRC of every payload (the length CRC is always checked).

    Raises:
        FormatError: truncated header or payload, or a CRC mismatch (names file and record).
    """
    p = Path(path)
    with _open(p) as handle:
        yield from _iter_handle(p, handle, verify)


def _open(path: Path) -> BinaryIO:
    """``path`` opened for binary reading; a :class:`FormatError` naming it if that fails."""
    try:
        return open(path, "rb")  # the caller's `with` closes it
    except OSError as err:
        raise FormatError(f"cannot open: {err.strerror}", path=path) from None


def _iter_handle(path: Path, handle: BinaryIO, verify: bool) -> Iterator[bytes]:
    record = 0
    offset = 0
    while True:
        header = handle.read(HEADER_BYTES)
        if not header:
            return
        if len(header) < HEADER_BYTES:
            raise FormatError(
                f"truncated record header at byte {offset}: {len(header)} of {HEADER_BYTES} bytes",
                path=path,
                record=record,
            )
        length = _check_header(path, record, offset, header)
        payload = handle.read(length)
        footer = handle.read(FOOTER_BYTES)
        if len(payload) < length or len(footer) < FOOTER_BYTES:
            raise FormatError(
                f"truncated payload: record needs {length + FOOTER_BYTES} bytes after its "
                f"header at byte {offset}, the file has {len(payload) + len(footer)}",
                path=path,
                record=record,
            )
        if verify:
            _check_payload(path, record, payload, footer)
        yield payload
        offset += HEADER_BYTES + length + FOOTER_BYTES
        record += 1


def read_first_record(path: str | os.PathLike[str], max_bytes: int | None = None) -> bytes | None:
    """The first payload of a TFRecord file (both CRCs checked), or None for an empty file.

    Reads only that record, for cheap format sniffing. ``max_bytes`` refuses (with a FormatError) a
    first record longer than that, so sniffing an arbitrary large file never allocates much.
    """
    p = Path(path)
    with _open(p) as handle:
        header = handle.read(HEADER_BYTES)
        if not header:
            return None
        if len(header) < HEADER_BYTES:
            raise FormatError(
                f"truncated record header at byte 0: {len(header)} of {HEADER_BYTES} bytes", path=p, record=0
            )
        length = _check_header(p, 0, 0, header)
        if max_bytes is not None and length > max_bytes:
            raise FormatError(f"first record is {length} bytes, more than {max_bytes}", path=p, record=0)
        size = os.fstat(handle.fileno()).st_size
        if HEADER_BYTES + length + FOOTER_BYTES > size:
            raise FormatError(
                f"truncated payload: record needs {length + FOOTER_BYTES} bytes after its header "
                f"at byte 0, the file has {size - HEADER_BYTES}",
                path=p,
                record=0,
            )
        payload = handle.read(length)
        footer = handle.read(FOOTER_BYTES)
        _check_payload(p, 0, payload, footer)
        return payload


class TFRecordFile:
    """Random access to the records of one TFRecord file.

    The constructor scans the headers only (length and length CRC of every record, seeking past the
    payloads), so opening a multi-GB shard is cheap. :meth:`read` then fetches one payload with a
    positioned read and checks its data CRC. The file descriptor is opened lazily and reopened after a
    ``fork``, so instances can be shared with DataLoader / multiprocessing workers.

    Attributes:
        path: the file.
        offsets: ``[N]`` int64 byte offset of each record's header.
        lengths: ``[N]`` int64 payload length of each record in bytes.

    Raises:
        FormatError: truncated header or payload or a length-CRC mismatch while indexing.
    """

    def __init__(self, path: str | os.PathLike[str], verify: bool = True) -> None:
        self.path = Path(path)
        self.verify = verify
        self.offsets, self.lengths = self._scan()
        self._fd: int | None = None
        self._pid: int | None = None

    def _scan(self) -> tuple[np.ndarray, np.ndarray]:
        offsets: list[int] = []
        lengths: list[int] = []
        with _open(self.path) as handle:
            size = os.fstat(handle.fileno()).st_size
            offset = 0
            while offset < size:
                record = len(offsets)
                handle.seek(offset)
                header = handle.read(HEADER_BYTES)
                if len(header) < HEADER_BYTES:
                    raise FormatError(
                        f"truncated record header at byte {offset}: {len(header)} of {HEADER_BYTES} bytes",
                        path=self.path,
                        record=record,
                    )
                length = _check_header(self.path, record, offset, header)
                end = offset + HEADER_BYTES + length + FOOTER_BYTES
                if end > size:
                    raise FormatError(
                        f"truncated payload: record needs {length + FOOTER_BYTES} bytes after its header at "
                        f"byte {offset}, the file has {size - offset - HEADER_BYTES}",
                        path=self.path,
                        record=record,
                    )
                offsets.append(offset)
                lengths.append(length)
                offset = end
        return np.asarray(offsets, dtype=np.int64), np.asarray(lengths, dtype=np.int64)

    def __len__(self) -> int:
        return int(self.offsets.shape[0])

    def _descriptor(self) -> int:
        pid = os.getpid()
        if self._fd is None or self._pid != pid:
            try:
                self._fd = os.open(self.path, os.O_RDONLY | getattr(os, "O_BINARY", 0))
            except OSError as err:
                raise FormatError(f"cannot open: {err.strerror}", path=self.path) from None
            self._pid = pid
        return self._fd

    def _pread(self, count: int, offset: int) -> bytes:
        fd = self._descriptor()
        if hasattr(os, "pread"):
            return os.pread(fd, count, offset)
        os.lseek(fd, offset, os.SEEK_SET)  # pragma: no cover - non-POSIX fallback
        return os.read(fd, count)  # pragma: no cover

    def read(self, index: int) -> bytes:
        """The payload of record ``index`` (data CRC checked unless ``verify=False``).

        Raises:
            IndexError: ``index`` outside ``[0, len)``.
            FormatError: the file changed since indexing (truncated) or the data CRC fails.
        """
        n = len(self)
        if not 0 <= index < n:
            raise IndexError(f"{self.path}: record index {index} outside [0, {n})")
        offset = int(self.offsets[index])
        length = int(self.lengths[index])
        blob = self._pread(HEADER_BYTES + length + FOOTER_BYTES, offset)
        if len(blob) < HEADER_BYTES + length + FOOTER_BYTES:
            raise FormatError(
                f"truncated payload (the file shrank since it was indexed): {len(blob)} of "
                f"{HEADER_BYTES + length + FOOTER_BYTES} bytes at byte {offset}",
                path=self.path,
                record=index,
            )
        if _check_header(self.path, index, offset, blob[:HEADER_BYTES]) != length:
            raise FormatError(
                f"record header at byte {offset} changed since the file was indexed",
                path=self.path,
                record=index,
            )
        payload = blob[HEADER_BYTES : HEADER_BYTES + length]
        if self.verify:
            _check_payload(self.path, index, payload, blob[HEADER_BYTES + length :])
        return payload

    def __getitem__(self, index: int) -> bytes:
        return self.read(index)

    def __iter__(self) -> Iterator[bytes]:
        for i in range(len(self)):
            yield self.read(i)

    def close(self) -> None:
        """Close the file descriptor (reopened on the next read)."""
        if self._fd is not None and self._pid == os.getpid():
            os.close(self._fd)
        self._fd = None
        self._pid = None

    def __enter__(self) -> TFRecordFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # pragma: no cover - interpreter shutdown
            pass

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_fd"] = None
        state["_pid"] = None
        return state

    def __repr__(self) -> str:
        return f"TFRecordFile({str(self.path)!r}, records={len(self)})"
