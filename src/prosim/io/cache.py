"""The native on-disk cache (reader format ``prosim``): fast random-access scene reads for training.

Layout (format version 1)
-------------------------
::

    DIR/manifest.json            written last: {"format": "prosim-native-cache", "version": 1,
                                 "num_scenes", "shard_size", "shards": [{"name", "num_scenes",
                                 "bytes", "crc32c"}], "skipped": [...]}; no timestamps
    DIR/index.parquet            one row per scene, in dataset order: scenario_id, shard, offset,
                                 length, crc32c, source_format, source_path, source_record,
                                 num_agents, num_steps, summary (the Scene.summary() JSON)
    DIR/shards/shard-00000.bin   concatenated scene records (see below)
    DIR/shards/shard-00000.json  the shard's entries (offset, length, crc32c, summary); its presence
                                 marks the shard complete
    DIR/convert.plan.json        (``convert`` only) the sources and shard size, to resume safely

A **record** is ``b"PSR1"``, a little-endian uint32 header length, a UTF-8 JSON header (scenario id,
agent ids, timing, source, frame, incomplete, and a table ``[name, dtype, shape, offset]`` of the
arrays), then every array's raw bytes at a 64-byte-aligned offset from the record start. Loading a
scene is ``np.frombuffer`` per array on the memory-mapped shard (no copy, no parsing of numbers).

Every file is written atomically (temporary sibling + rename). A scene goes to shard
``k = position // shard_size`` of its deterministic position in the dataset, and all bytes are a
function of the scenes alone, so a run that was killed and restarted (resume) produces a dataset
identical, byte for byte, to an uninterrupted run, whatever the number of workers.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import mmap
import multiprocessing
import os
import re
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any, ClassVar

import crc32c
import numpy as np

from prosim.errors import FormatError, ProsimError
from prosim.io._common import MALFORMED
from prosim.io.registry import SceneReader, expand_sources, open_source, register
from prosim.scene import Agents, RoadMap, Scene, SceneFrame, SceneSource, SignalStates
from prosim.utils.atomic import atomic_write, atomic_write_bytes, atomic_write_text

log = logging.getLogger(__name__)

FORMAT_NAME = "prosim-native-cache"
FORMAT_VERSION = 1
DEFAULT_SHARD_SIZE = 64
MANIFEST = "manifest.json"
INDEX = "index.parquet"
PLAN = "convert.plan.json"
SHARD_DIR = "shards"
_MAGIC = b"PSR1"
_ALIGN = 64

#: (array name, getter) of every array stored per scene
_ARRAYS: tuple[tuple[str, Any], ...] = (
    ("agents.types", lambda s: s.agents.types),
    ("agents.position", lambda s: s.agents.position),
    ("agents.heading", lambda s: s.agents.heading),
    ("agents.velocity", lambda s: s.agents.velocity),
    ("agents.size", lambda s: s.agents.size),
    ("agents.valid", lambda s: s.agents.valid),
    ("map.feature_ids", lambda s: s.map.feature_ids),
    ("map.kinds", lambda s: s.map.kinds),
    ("map.subtypes", lambda s: s.map.subtypes),
    ("map.points", lambda s: s.map.points),
    ("map.point_offsets", lambda s: s.map.point_offsets),
    ("map.speed_limit", lambda s: s.map.speed_limit),
    ("map.edges", lambda s: s.map.edges),
    ("map.edge_relations", lambda s: s.map.edge_relations),
    ("signals.lane_ids", lambda s: s.signals.lane_ids),
    ("signals.lane_index", lambda s: s.signals.lane_index),
    ("signals.states", lambda s: s.signals.states),
    ("signals.stop_points", lambda s: s.signals.stop_points),
    ("tracks_to_predict", lambda s: s.tracks_to_predict),
    ("objects_of_interest", lambda s: s.objects_of_interest),
)


class ErrorPolicy(str, Enum):
    """What :func:`convert` does with a scene its source cannot read."""

    RAISE = "raise"  #: stop with the source's error (shards already written are kept; rerun resumes)
    SKIP = "skip"  #: log it, record it under ``skipped`` in the manifest, and go on


# --------------------------------------------------------------------------- records
def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()


def _publish(path: Path) -> None:
    """Give a file written by :mod:`prosim.utils.atomic` (mode 0600) the usual umask-based mode, so a
    cache can be shared by the users of a cluster."""
    with contextlib.suppress(OSError):
        os.chmod(path, _FILE_MODE)


def _json_bytes(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode("utf-8")


def _pad(n: int) -> int:
    return (-n) % _ALIGN


def encode_scene(scene: Scene) -> bytes:
    """Serialise ``scene`` to one record (see the module docstring)."""
    table = []
    blobs = []
    offset = 0
    for name, get in _ARRAYS:
        arr = np.ascontiguousarray(get(scene))
        table.append([name, arr.dtype.str, list(arr.shape), offset])
        raw = arr.tobytes()
        blobs.append(raw + b"\0" * _pad(len(raw)))
        offset += len(raw) + _pad(len(raw))
    header = {
        "scenario_id": scene.scenario_id,
        "agent_ids": list(scene.agents.ids),
        "current_index": scene.current_index,
        "dt": scene.dt,
        "sdc_index": scene.sdc_index,
        "source": {
            "format": scene.source.format,
            "path": str(scene.source.path),
            "record": None if scene.source.record is None else int(scene.source.record),
        },
        "frame": {"name": scene.frame.name, "origin": [float(v) for v in scene.frame.origin]},
        "incomplete": list(scene.incomplete),
        "arrays": table,
    }
    head = _json_bytes(header)
    start = 8 + len(head)
    start += _pad(start)
    # array offsets in the table are relative to the data start; store it in the prefix
    prefix = _MAGIC + struct.pack("<I", len(head)) + head
    return prefix + b"\0" * (start - len(prefix)) + b"".join(blobs)


#: dtypes a record's array table may name (plain numbers and bools; never object dtypes)
_RECORD_DTYPE = re.compile(r"[<>|=]?(?:b1|[iu][1248]|f[248])")
_ARRAY_NAMES = frozenset(name for name, _ in _ARRAYS)


def _field(header: dict[str, Any], key: str, kinds: type | tuple[type, ...], where: str) -> Any:
    if key not in header:
        raise FormatError(f"{where}: record header has no {key!r}", field=key)
    value = header[key]
    if not isinstance(value, kinds) or (
        isinstance(value, bool) and bool not in (kinds if isinstance(kinds, tuple) else (kinds,))
    ):
        names = "/".join(k.__name__ for k in (kinds if isinstance(kinds, tuple) else (kinds,)))
        raise FormatError(
            f"{where}: record header {key!r} is a {type(value).__name__}; expected {names}", field=key
        )
    return value


def _read_table(
    header: dict[str, Any], data: bytes | memoryview, base: int, where: str
) -> dict[str, np.ndarray]:
    table = _field(header, "arrays", list, where)
    arrays: dict[str, np.ndarray] = {}
    for k, row in enumerate(table):
        field = f"arrays[{k}]"
        if not (
            isinstance(row, list)
            and len(row) == 4
            and isinstance(row[0], str)
            and isinstance(row[1], str)
            and isinstance(row[2], list)
            and isinstance(row[3], int)
            and not isinstance(row[3], bool)
        ):
            raise FormatError(f"{where}: array table row is not [name, dtype, shape, offset]", field=field)
        name, dtype, shape, off = row
        if name not in _ARRAY_NAMES or name in arrays:
            raise FormatError(f"{where}: unknown or repeated array {name[:40]!r}", field=field)
        if not _RECORD_DTYPE.fullmatch(dtype):
            raise FormatError(
                f"{where}: array {name} has dtype {dtype[:20]!r}; expected a numeric dtype",
                field=f"{field}.dtype",
            )
        if (
            not all(isinstance(d, int) and not isinstance(d, bool) and 0 <= d < 1 << 40 for d in shape)
            or len(shape) > 8
            or off < 0
        ):
            raise FormatError(f"{where}: array {name} has a bad shape or offset", field=field)
        dt = np.dtype(dtype)
        count = math.prod(shape)
        if base + off + count * dt.itemsize > len(data):
            raise FormatError(f"{where}: truncated array {name}", field=field)
        arrays[name] = np.frombuffer(data, dtype=dt, count=count, offset=base + off).reshape(shape)
    missing = sorted(_ARRAY_NAMES - set(arrays))
    if missing:
        raise FormatError(f"{where}: record lacks the array {missing[0]}", field="arrays")
    return arrays


def decode_scene(data: bytes | memoryview, where: str = "record") -> Scene:
    """Rebuild a :class:`Scene` from :func:`encode_scene` bytes (arrays are read-only views of ``data``).

    Raises:
        FormatError: the bytes are not a well-formed record (names the header field); a record whose
            arrays disagree with each other raises the scene's own validation error.
    """
    if len(data) < 8 or bytes(data[:4]) != _MAGIC:
        raise FormatError(f"{where}: not a prosim scene record (bad magic)")
    (hlen,) = struct.unpack_from("<I", data, 4)
    if 8 + hlen > len(data):
        raise FormatError(f"{where}: truncated record header")
    try:
        header = json.loads(bytes(data[8 : 8 + hlen]))
    except RecursionError:
        raise FormatError(f"{where}: corrupt record header (nested too deeply)") from None
    except ValueError as err:
        raise FormatError(f"{where}: corrupt record header ({str(err)[:120]})") from None
    if not isinstance(header, dict):
        raise FormatError(f"{where}: record header is not a JSON object")
    base = 8 + hlen
    base += _pad(base)
    a = _read_table(header, data, base, where)
    sid = _field(header, "scenario_id", (str, type(None)), where)
    ids = _field(header, "agent_ids", list, where)
    if not all(isinstance(i, str) for i in ids):
        raise FormatError(f"{where}: agent_ids holds a non-string", field="agent_ids")
    current = _field(header, "current_index", int, where)
    dt = _field(header, "dt", (int, float), where)
    sdc = _field(header, "sdc_index", int, where)
    src = _field(header, "source", dict, where)
    fr = _field(header, "frame", dict, where)
    incomplete = _field(header, "incomplete", list, where)
    fmt = _field(src, "format", str, where + " source")
    spath = _field(src, "path", str, where + " source")
    srec = _field(src, "record", (int, type(None)), where + " source")
    fname = _field(fr, "name", str, where + " frame")
    origin = _field(fr, "origin", list, where + " frame")
    if len(origin) not in (2, 3) or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in origin
    ):
        raise FormatError(f"{where}: frame origin is not 2 or 3 numbers", field="frame.origin")
    if not all(isinstance(v, str) for v in incomplete):
        raise FormatError(f"{where}: incomplete holds a non-string", field="incomplete")
    try:
        agents = Agents(
            ids=tuple(ids),
            types=a["agents.types"],
            position=a["agents.position"],
            heading=a["agents.heading"],
            velocity=a["agents.velocity"],
            size=a["agents.size"],
            valid=a["agents.valid"],
        )
        road_map = RoadMap(
            a["map.feature_ids"],
            a["map.kinds"],
            a["map.subtypes"],
            a["map.points"],
            a["map.point_offsets"],
            a["map.speed_limit"],
            a["map.edges"],
            a["map.edge_relations"],
        )
        signals = SignalStates(
            a["signals.lane_ids"], a["signals.lane_index"], a["signals.states"], a["signals.stop_points"]
        )
        return Scene(
            scenario_id=sid,
            agents=agents,
            map=road_map,
            signals=signals,
            current_index=current,
            dt=dt,
            sdc_index=sdc,
            tracks_to_predict=a["tracks_to_predict"],
            objects_of_interest=a["objects_of_interest"],
            source=SceneSource(fmt, spath, srec),
            frame=SceneFrame(fname, tuple(float(v) for v in origin)),  # type: ignore[arg-type]
            incomplete=tuple(incomplete),
        )
    except ProsimError:
        raise
    except MALFORMED as err:
        raise FormatError(
            f"{where}: record arrays are inconsistent ({type(err).__name__}: {str(err)[:160]})"
        ) from None


@dataclass(frozen=True)
class _Encoded:
    """One serialised scene on its way into a shard."""

    position: int  # in the dataset plan
    scenario_id: str | None
    data: bytes
    summary: dict[str, Any]


def _encode(position: int, scene: Scene) -> _Encoded:
    return _Encoded(position, scene.scenario_id, encode_scene(scene), scene.summary())


# --------------------------------------------------------------------------- shards
def _shard_name(k: int) -> str:
    return f"shard-{k:05d}"


def _write_shard(
    out_dir: Path, k: int, items: Sequence[_Encoded], skipped: Sequence[dict[str, Any]] = ()
) -> dict[str, Any]:
    """Write shard ``k`` (bin first, then its sidecar JSON, both atomic); return its sidecar dict."""
    shard_dir = out_dir / SHARD_DIR
    entries = []
    offset = 0
    crc = 0
    name = _shard_name(k)
    with atomic_write(shard_dir / f"{name}.bin", "wb") as fh:
        for it in items:
            data = it.data + b"\0" * _pad(len(it.data))
            fh.write(data)
            crc = crc32c.crc32c(data, crc)
            entries.append(
                {
                    "position": it.position,
                    "scenario_id": it.scenario_id,
                    "offset": offset,
                    "length": len(it.data),
                    "crc32c": crc32c.crc32c(it.data),
                    "summary": it.summary,
                }
            )
            offset += len(data)
    side = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "shard": k,
        "name": name,
        "bytes": offset,
        "crc32c": crc,
        "entries": entries,
    }
    if skipped:
        side["skipped"] = list(skipped)
    _publish(shard_dir / f"{name}.bin")
    atomic_write_bytes(shard_dir / f"{name}.json", _json_bytes(side))
    _publish(shard_dir / f"{name}.json")
    return side


def _read_sidecar(out_dir: Path, k: int) -> dict[str, Any] | None:
    """Sidecar of shard ``k`` if the shard is complete (sidecar present and bin of the stated size)."""
    side_path = out_dir / SHARD_DIR / f"{_shard_name(k)}.json"
    bin_path = out_dir / SHARD_DIR / f"{_shard_name(k)}.bin"
    try:
        side = json.loads(side_path.read_bytes())
    except FileNotFoundError:
        return None
    except ValueError:
        log.warning("%s: unreadable shard sidecar; the shard is rewritten", side_path)
        return None
    if not (
        isinstance(side, dict)
        and side.get("version") == FORMAT_VERSION
        and isinstance(side.get("bytes"), int)
        and isinstance(side.get("entries"), list)
        and all(
            isinstance(e, dict)
            and isinstance(e.get("scenario_id"), (str, type(None)))
            and isinstance(e.get("summary"), dict)
            for e in side["entries"]
        )
    ):
        log.warning("%s: malformed shard sidecar; the shard is rewritten", side_path)
        return None
    if not bin_path.exists() or bin_path.stat().st_size != side["bytes"]:
        return None
    return side


def _finalize(
    out_dir: Path,
    shard_size: int,
    sidecars: Sequence[dict[str, Any]],
    skipped: Sequence[dict[str, Any]] = (),
    sources: Sequence[dict[str, Any]] = (),
) -> None:
    """Write ``index.parquet`` and then ``manifest.json`` (the dataset is complete once it exists)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols: dict[str, list[Any]] = {
        k: []
        for k in (
            "scenario_id",
            "shard",
            "offset",
            "length",
            "crc32c",
            "source_format",
            "source_path",
            "source_record",
            "num_agents",
            "num_steps",
            "summary",
        )
    }
    for side in sidecars:
        for e in side["entries"]:
            s = e["summary"]
            cols["scenario_id"].append(e["scenario_id"])
            cols["shard"].append(side["shard"])
            cols["offset"].append(e["offset"])
            cols["length"].append(e["length"])
            cols["crc32c"].append(e["crc32c"])
            cols["source_format"].append(s["format"])
            cols["source_path"].append(s["path"])
            cols["source_record"].append(s["record"])
            cols["num_agents"].append(s["num_agents"])
            cols["num_steps"].append(s["num_steps"])
            cols["summary"].append(_json_bytes(s).decode())
    schema = pa.schema(
        [
            ("scenario_id", pa.string()),
            ("shard", pa.int32()),
            ("offset", pa.int64()),
            ("length", pa.int64()),
            ("crc32c", pa.uint32()),
            ("source_format", pa.string()),
            ("source_path", pa.string()),
            ("source_record", pa.int64()),
            ("num_agents", pa.int32()),
            ("num_steps", pa.int32()),
            ("summary", pa.string()),
        ]
    )
    table = pa.table(cols, schema=schema)
    with atomic_write(out_dir / INDEX, "wb") as fh:
        pq.write_table(table, fh, compression="zstd")
    _publish(out_dir / INDEX)
    manifest = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "num_scenes": table.num_rows,
        "shard_size": shard_size,
        "shards": [
            {"name": s["name"], "num_scenes": len(s["entries"]), "bytes": s["bytes"], "crc32c": s["crc32c"]}
            for s in sidecars
        ],
        "sources": list(sources),
        "skipped": list(skipped),
    }
    atomic_write_text(out_dir / MANIFEST, json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    _publish(out_dir / MANIFEST)


def _check_out_dir(out_dir: Path, kind: str) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise ProsimError("output path exists and is not a directory", path=out_dir)
    if out_dir.is_dir():
        foreign = [
            p.name
            for p in out_dir.iterdir()
            if p.name not in (MANIFEST, INDEX, PLAN, SHARD_DIR) and not p.name.startswith(".")
        ]
        if foreign:
            raise ProsimError(
                f"output directory holds other files ({', '.join(sorted(foreign)[:3])}); "
                f"expected an empty directory or a prosim cache for {kind}",
                path=out_dir,
            )


class CacheWriter:
    """Write scenes, in order, into a native cache directory (atomic, resumable).

    ``add(scene)`` buffers scenes and writes shard ``k`` once it holds ``shard_size`` scenes;
    ``close()`` writes the last shard, the index and the manifest. Use it as a context manager (on an
    exception the complete shards stay on disk and the manifest is not written).

    Resume: reopening a directory left by a killed writer keeps its complete shards.
    :attr:`num_stored` scenes are already on disk; a deterministic producer either skips generating
    them or adds them again (they are then checked against the stored scenario ids and not rewritten),
    and the finished dataset is identical to one written without interruption.
    """

    def __init__(self, out_dir: str | os.PathLike[str], shard_size: int = DEFAULT_SHARD_SIZE) -> None:
        if int(shard_size) < 1:
            raise ProsimError(f"shard_size must be >= 1, got {shard_size}", field="shard_size")
        self.out_dir = Path(out_dir)
        _check_out_dir(self.out_dir, "CacheWriter")
        if (self.out_dir / PLAN).exists():
            raise ProsimError(
                "directory holds a prosim convert output; write to a new directory", path=self.out_dir
            )
        self.shard_size = int(shard_size)
        self._sidecars: list[dict[str, Any]] = []
        manifest = self.out_dir / MANIFEST
        self._had_manifest = manifest.exists()
        if self._had_manifest:
            try:
                info = json.loads(manifest.read_text())
            except ValueError as err:
                raise FormatError(f"corrupt manifest ({err})", path=manifest) from None
            if info.get("shard_size") != self.shard_size:
                raise ProsimError(
                    f"existing cache has shard_size {info.get('shard_size')}, not {shard_size}",
                    path=self.out_dir,
                )
        k = 0
        while (side := _read_sidecar(self.out_dir, k)) is not None:
            if len(side["entries"]) != self.shard_size:  # a final, partial shard of a closed dataset
                break
            self._sidecars.append(side)
            k += 1
        self._stored_ids = [e["scenario_id"] for s in self._sidecars for e in s["entries"]]
        self._buffer: list[_Encoded] = []
        self._added = 0
        self._closed = False
        (self.out_dir / SHARD_DIR).mkdir(parents=True, exist_ok=True)
        if self._stored_ids:
            log.info("%s: resuming after %d stored scenes", self.out_dir, len(self._stored_ids))

    @property
    def num_stored(self) -> int:
        """Scenes already in complete shards when the writer was opened (a resumed run skips these)."""
        return len(self._stored_ids)

    @property
    def stored_scenario_ids(self) -> list[str | None]:
        """Scenario ids of the :attr:`num_stored` stored scenes, in dataset order."""
        return list(self._stored_ids)

    def __len__(self) -> int:
        """Scenes in the dataset so far (stored plus added)."""
        return max(self._added, self.num_stored)

    def add(self, scene: Scene) -> None:
        """Append ``scene`` (position ``len(self)``)."""
        if self._closed:
            raise ProsimError("CacheWriter is closed", path=self.out_dir)
        pos = self._added
        if pos < self.num_stored:
            if self._stored_ids[pos] != scene.scenario_id:
                raise ProsimError(
                    f"resumed writer: scene {pos} has scenario_id {scene.scenario_id!r} but the stored dataset "
                    f"has {self._stored_ids[pos]!r}; the producer is not deterministic or the directory holds "
                    f"another dataset",
                    path=self.out_dir,
                )
            self._added += 1
            return
        self._buffer.append(_encode(pos, scene))
        self._added = pos + 1
        if len(self._buffer) == self.shard_size:
            self._flush()

    def skip_stored(self) -> int:
        """Declare that the producer will not add the :attr:`num_stored` stored scenes again."""
        self._added = max(self._added, self.num_stored)
        return self.num_stored

    def _flush(self) -> None:
        if self._buffer:
            if self._had_manifest:  # appending to a finished dataset: it is incomplete until close()
                with contextlib.suppress(FileNotFoundError):
                    (self.out_dir / MANIFEST).unlink()
                self._had_manifest = False
            k = len(self._sidecars)
            self._sidecars.append(_write_shard(self.out_dir, k, self._buffer))
            self._buffer = []

    def close(self) -> None:
        """Write the last shard, the index and the manifest."""
        if self._closed:
            return
        if self._added < self.num_stored:
            raise ProsimError(
                f"resumed writer closed after {self._added} scenes but {self.num_stored} are "
                f"stored; add them again or call skip_stored()",
                path=self.out_dir,
            )
        self._flush()
        k = len(self._sidecars)
        while (self.out_dir / SHARD_DIR / f"{_shard_name(k)}.json").exists():  # stale shards of a longer run
            for suffix in (".json", ".bin"):
                with contextlib.suppress(FileNotFoundError):
                    (self.out_dir / SHARD_DIR / f"{_shard_name(k)}{suffix}").unlink()
            k += 1
        _finalize(self.out_dir, self.shard_size, self._sidecars)
        self._closed = True

    def __enter__(self) -> CacheWriter:
        return self

    def __exit__(self, exc_type: Any, *exc: object) -> None:
        if exc_type is None:
            self.close()


# --------------------------------------------------------------------------- convert
_WORKER_READERS: dict[tuple[str, str], SceneReader] = {}


def _worker_load(task: tuple[int, str, str, int]) -> tuple[int, _Encoded | None, str | None]:
    """Parse scene ``record`` of ``path`` (in a worker) and serialise it."""
    position, path, fmt, record = task
    try:
        reader = _WORKER_READERS.get((path, fmt))
        if reader is None:
            reader = _WORKER_READERS[(path, fmt)] = open_source(path, fmt)
        return position, _encode(position, reader.load(record)), None
    except ProsimError as err:
        return position, None, str(err)


def _plan(sources: Sequence[tuple[Path, str]], shard_size: int) -> dict[str, Any]:
    entries = []
    for path, fmt in sources:
        reader = open_source(path, fmt)
        size = path.stat().st_size if path.is_file() else None
        entries.append(
            {"path": os.path.abspath(path), "format": fmt, "num_scenes": len(reader), "bytes": size}
        )
    return {"format": FORMAT_NAME, "version": FORMAT_VERSION, "shard_size": shard_size, "sources": entries}


def convert(
    sources: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    *,
    workers: int = 1,
    progress: bool = True,
    format: str | None = None,
    shard_size: int = DEFAULT_SHARD_SIZE,
    on_error: ErrorPolicy | str = ErrorPolicy.RAISE,
) -> Path:
    """Convert every scene of ``sources`` into a native cache at ``out_dir``; return ``out_dir``.

    Args:
        sources: files or directories in any registered format (directories no reader recognises
            are searched for recognisable entries, see :func:`prosim.io.expand_sources`).
        out_dir: the dataset directory (created; a directory from an interrupted run is resumed).
        workers: parallel parsing processes (1 = in this process, 0 = one per CPU).
        progress: show a tqdm progress bar on stderr.
        format: force a reader for every source (default: detected per path).
        shard_size: scenes per shard.
        on_error: :class:`ErrorPolicy` for scenes that fail to parse.

    The scene order is the order of ``sources`` then of the scenes inside each source; sources are
    opened by absolute path (so ``source.path`` of the cached scenes is absolute). A killed run
    restarted with the same arguments continues with the incomplete shards and yields a dataset
    identical to an uninterrupted run. If ``out_dir`` holds a conversion of other sources, a
    :class:`ProsimError` is raised.
    """
    from tqdm import tqdm

    policy = ErrorPolicy(on_error)
    shard_size = int(shard_size)
    if shard_size < 1:
        raise ProsimError(f"shard_size must be >= 1, got {shard_size}", field="shard_size")
    out = Path(out_dir)
    _check_out_dir(out, "convert")
    expanded = expand_sources(sources, format)
    plan = _plan(expanded, shard_size)
    plan_path = out / PLAN
    if plan_path.exists():
        old = json.loads(plan_path.read_text())
        if old != plan:
            raise ProsimError(
                "output directory holds a conversion of other sources or settings; use a new --out directory",
                path=out,
            )
    elif (out / MANIFEST).exists() or (out / SHARD_DIR).exists():
        raise ProsimError(
            "output directory holds a cache not written by convert; use a new --out directory", path=out
        )
    else:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(plan_path, json.dumps(plan, indent=1, sort_keys=True) + "\n")
        _publish(plan_path)
    (out / SHARD_DIR).mkdir(exist_ok=True)

    tasks: list[tuple[int, str, str, int]] = []
    for entry in plan["sources"]:
        for r in range(entry["num_scenes"]):
            tasks.append((len(tasks), entry["path"], entry["format"], r))
    n_shards = (len(tasks) + shard_size - 1) // shard_size
    sidecars: dict[int, dict[str, Any]] = {}
    for k in range(n_shards):
        side = _read_sidecar(out, k)
        if side is not None:
            sidecars[k] = side
    todo = [t for t in tasks if t[0] // shard_size not in sidecars]
    if sidecars:
        log.info("%s: resuming, %d of %d shards already complete", out, len(sidecars), n_shards)

    nproc = (os.cpu_count() or 1) if int(workers) == 0 else max(1, int(workers))
    bar = tqdm(
        total=len(tasks),
        initial=len(tasks) - len(todo),
        unit="scene",
        desc="convert",
        disable=not progress,
        dynamic_ncols=True,
    )
    pending: dict[int, list[_Encoded]] = {}
    pending_skips: dict[int, list[dict[str, Any]]] = {}
    remaining = {k: 0 for k in range(n_shards)}
    for t in todo:
        remaining[t[0] // shard_size] += 1

    def consume(result: tuple[int, _Encoded | None, str | None]) -> None:
        position, item, error = result
        k = position // shard_size
        if item is None:
            task = tasks[position]
            if policy is ErrorPolicy.RAISE:
                raise ProsimError(
                    f"{error} (converting scene {position}; shards written so far are kept, "
                    f"rerun to resume or pass --on-error skip)"
                )
            log.warning("skipping scene %d of %s: %s", task[3], task[1], error)
            pending_skips.setdefault(k, []).append(
                {"position": position, "path": task[1], "record": task[3], "error": error}
            )
        else:
            pending.setdefault(k, []).append(item)
        remaining[k] -= 1
        bar.update(1)
        if remaining[k] == 0:
            items = sorted(pending.pop(k, []), key=lambda e: e.position)
            sidecars[k] = _write_shard(out, k, items, pending_skips.pop(k, []))

    try:
        if nproc == 1 or len(todo) <= 1:
            for task in todo:
                consume(_worker_load(task))
        else:
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(min(nproc, len(todo))) as pool:
                for result in pool.imap(_worker_load, todo, chunksize=1):
                    consume(result)
    finally:
        bar.close()
    for k in range(n_shards):  # shards whose every scene was skipped
        if k not in sidecars:
            sidecars[k] = _write_shard(out, k, [])
    ordered = [sidecars[k] for k in range(n_shards)]
    skipped = [s for side in ordered for s in side.get("skipped", [])]
    _finalize(out, shard_size, ordered, skipped=skipped, sources=plan["sources"])
    return out


# --------------------------------------------------------------------------- reader
_SHARD_NAME = re.compile(r"shard-\d{5}")
_MISSING = object()
_NONE = type(None)
#: keys and types of a stored ``Scene.summary()``
_SUMMARY_FIELDS: dict[str, tuple[type, ...]] = {
    "scenario_id": (str, _NONE),
    "format": (str,),
    "path": (str,),
    "record": (int, _NONE),
    "num_agents": (int,),
    "agents_by_type": (dict,),
    "num_steps": (int,),
    "dt": (int, float),
    "current_index": (int,),
    "sdc_id": (str, _NONE),
    "map_features": (dict,),
    "lanes_with_signal_states": (int,),
    "incomplete": (list,),
}


def _read_manifest(manifest: Path) -> dict[str, Any]:
    """The checked manifest: format, version, ``num_scenes`` and one ``{name, num_scenes, bytes,
    crc32c}`` per shard (names must be the writer's ``shard-NNNNN``)."""
    try:
        info = json.loads(manifest.read_bytes())
    except RecursionError:
        raise FormatError("corrupt manifest (nested too deeply)", path=manifest) from None
    except (OSError, ValueError) as err:
        raise FormatError(f"corrupt manifest ({str(err)[:160]})", path=manifest) from None
    if not isinstance(info, dict):
        raise FormatError("manifest is not a JSON object", path=manifest)
    if info.get("format") != FORMAT_NAME:
        raise FormatError(
            f"manifest format is {str(info.get('format'))[:40]!r}; expected {FORMAT_NAME!r}",
            path=manifest,
            field="format",
        )
    if info.get("version") != FORMAT_VERSION:
        raise FormatError(
            f"native cache version {str(info.get('version'))[:20]}; this prosim reads version "
            f"{FORMAT_VERSION} (reconvert the sources)",
            path=manifest,
            field="version",
        )

    def count(value: Any) -> bool:
        return isinstance(value, int) and not isinstance(value, bool) and value >= 0

    if not count(info.get("num_scenes")):
        raise FormatError("num_scenes is not a count", path=manifest, field="num_scenes")
    shards = info.get("shards")
    if not isinstance(shards, list):
        raise FormatError("shards is not a list", path=manifest, field="shards")
    for k, sh in enumerate(shards):
        if not (
            isinstance(sh, dict)
            and isinstance(sh.get("name"), str)
            and _SHARD_NAME.fullmatch(sh["name"])
            and count(sh.get("bytes"))
            and count(sh.get("crc32c"))
            and count(sh.get("num_scenes"))
        ):
            raise FormatError(
                "shard entry is not {name: shard-NNNNN, num_scenes, bytes, crc32c}",
                path=manifest,
                field=f"shards[{k}]",
            )
    if sum(sh["num_scenes"] for sh in shards) != info["num_scenes"]:
        raise FormatError(
            "the shards' num_scenes do not add up to num_scenes", path=manifest, field="num_scenes"
        )
    return info


def is_native_cache(path: str | os.PathLike[str]) -> bool:
    """True for a directory that is (or is becoming) a native cache."""
    p = Path(path)
    return p.is_dir() and ((p / MANIFEST).is_file() or (p / PLAN).is_file())


@register
class NativeDataset(SceneReader):
    """Random access to a native cache directory (reader format ``prosim``).

    ``len``, ``load(i)``, ``find(scenario_id)``, ``scenario_ids``, ``summaries()``. Shards are
    memory-mapped and a load wraps the record's arrays without copying them (the returned scene's
    arrays are read-only views). Safe to use from DataLoader worker processes: shards are mapped
    again after a fork, and pickling the reader drops its mappings.

    Args:
        path: the cache directory.
        verify: check each record's CRC32C on load (about 20 us per MB with a hardware CRC; shard
            sizes are always checked on open).
    """

    name: ClassVar[str] = "prosim"
    priority: ClassVar[int] = 10

    @classmethod
    def detect(cls, path: Path) -> bool:
        return is_native_cache(path)

    def __init__(self, path: Path | str, verify: bool = True) -> None:
        super().__init__(Path(path))
        self.verify = verify
        manifest = self.path / MANIFEST
        if not manifest.is_file():
            if (self.path / PLAN).is_file():
                raise FormatError(
                    "incomplete native cache (the conversion did not finish); rerun the same "
                    "prosim convert command to resume it",
                    path=self.path,
                )
            raise FormatError(f"not a native cache: {MANIFEST} missing", path=self.path)
        info = _read_manifest(manifest)
        self.manifest = info
        self._shard_paths = [self.path / SHARD_DIR / f"{s['name']}.bin" for s in info["shards"]]
        self._shard_crc = [int(s["crc32c"]) for s in info["shards"]]
        for p, s in zip(self._shard_paths, info["shards"]):
            if not p.is_file() or p.stat().st_size != s["bytes"]:
                raise FormatError(
                    f"shard has {p.stat().st_size if p.is_file() else 'no'} bytes; the manifest "
                    f"says {s['bytes']}",
                    path=p,
                )
        import pyarrow as pa
        import pyarrow.parquet as pq

        index = self.path / INDEX
        try:
            table = pq.read_table(index, columns=["scenario_id", "shard", "offset", "length", "crc32c"])
            self._ids: list[str | None] = table.column("scenario_id").to_pylist()
            self._shard = table.column("shard").to_numpy().astype(np.int64)
            self._offset = table.column("offset").to_numpy().astype(np.int64)
            self._length = table.column("length").to_numpy().astype(np.int64)
            self._crc = table.column("crc32c").to_numpy().astype(np.int64)
        except (OSError, pa.ArrowException, KeyError, TypeError, ValueError) as err:
            raise FormatError(
                f"unreadable index ({type(err).__name__}: {str(err)[:160]})", path=index
            ) from None
        if table.num_rows != info["num_scenes"]:
            raise FormatError(
                f"index has {table.num_rows} rows; the manifest says {info['num_scenes']}", path=index
            )
        bad = np.flatnonzero(
            (self._shard < 0)
            | (self._shard >= len(self._shard_paths))
            | (self._offset < 0)
            | (self._length < 8)
            | (self._crc < 0)
        )
        if bad.size:
            raise FormatError(
                "index row points outside the shards (bad shard, offset or length)",
                path=index,
                record=int(bad[0]),
            )
        if not all(i is None or isinstance(i, str) for i in self._ids):
            raise FormatError("index scenario_id column is not text", path=index, field="scenario_id")
        self._by_id: dict[str, int] | None = None
        self._maps: dict[int, memoryview] = {}
        self._pid = os.getpid()

    def __len__(self) -> int:
        return len(self._ids)

    @property
    def scenario_ids(self) -> list[str | None]:
        """Scenario id of every scene (None where the source has none), in dataset order."""
        return list(self._ids)

    def scenario_id(self, index: int) -> str | None:
        return self._ids[index]

    def _map(self, shard: int) -> memoryview:
        if self._pid != os.getpid():  # forked (DataLoader worker): map the shards again in this process
            self._maps = {}
            self._pid = os.getpid()
        view = self._maps.get(shard)
        if view is None:
            with open(self._shard_paths[shard], "rb") as fh:
                size = os.fstat(fh.fileno()).st_size
                mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
            view = memoryview(mm)
            if self.verify and crc32c.crc32c(view) != self._shard_crc[shard]:
                self._explain_shard_crc(shard, view)
            self._maps[shard] = view
        return view

    def _explain_shard_crc(self, shard: int, view: memoryview) -> None:
        """The shard's bytes differ from the manifest's CRC32C: fine if a damaged record explains it
        (that record fails its own CRC when loaded, the others stay readable); an error if every
        record still matches the index, i.e. the index and the shard were changed together."""
        rows = np.flatnonzero(self._shard == shard)
        for i in rows:
            off, length = int(self._offset[i]), int(self._length[i])
            if off + length > len(view) or crc32c.crc32c(view[off : off + length]) != int(self._crc[i]):
                log.warning(
                    "%s: shard CRC32C mismatch explained by damaged record %d", self._shard_paths[shard], i
                )
                return
        raise FormatError(
            "shard CRC32C differs from the manifest's while every record matches the index (the "
            "shard and index were changed together, or the padding is damaged; reconvert)",
            path=self._shard_paths[shard],
            field=f"manifest.shards[{shard}].crc32c",
        )

    def read_record(self, index: int) -> memoryview:
        """The raw record bytes of scene ``index`` (a read-only view of the memory-mapped shard)."""
        n = len(self)
        if not 0 <= index < n:
            raise IndexError(f"{self.path}: scene index {index} outside [0, {n})")
        shard, offset, length = int(self._shard[index]), int(self._offset[index]), int(self._length[index])
        view = self._map(shard)
        if offset + length > len(view):
            raise FormatError(
                f"truncated shard: record ends at byte {offset + length} of {len(view)}",
                path=self._shard_paths[shard],
                record=index,
            )
        data = view[offset : offset + length]
        if self.verify and crc32c.crc32c(data) != int(self._crc[index]):
            raise FormatError(
                "record CRC32C mismatch (the shard is damaged; reconvert)",
                path=self._shard_paths[shard],
                record=index,
            )
        return data

    def load(self, index: int) -> Scene:
        data = self.read_record(index)
        try:
            scene = decode_scene(data, where=f"scene {index}")
        except ProsimError as err:
            raise err.with_context(path=self._shard_paths[int(self._shard[index])], record=index) from None
        if scene.scenario_id != self._ids[index]:
            raise FormatError(
                f"the index names scenario {self._ids[index]!s:.40} but the record holds "
                f"{scene.scenario_id!s:.40}; the index was edited or belongs to another cache "
                "(reconvert)",
                path=self.path / INDEX,
                record=index,
                field="scenario_id",
            )
        return scene

    def find(self, scenario_id: str) -> Scene:
        if self._by_id is None:
            self._by_id = {}
            for i, sid in enumerate(self._ids):
                if sid is not None:
                    self._by_id.setdefault(sid, i)
        i = self._by_id.get(str(scenario_id))
        if i is None:
            raise ProsimError(
                f"no scene with scenario_id {scenario_id!r} (has {len(self)} scenes)", path=self.path
            )
        return self.load(i)

    def summaries(self) -> list[dict[str, Any]]:
        """``Scene.summary()`` of every scene, in dataset order (read from the index, no scene is loaded)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        try:
            col = pq.read_table(self.path / INDEX, columns=["summary"]).column("summary").to_pylist()
        except (OSError, pa.ArrowException, KeyError) as err:
            raise FormatError(
                f"unreadable summaries ({type(err).__name__})", path=self.path / INDEX, field="summary"
            ) from None
        out = []
        for i, text in enumerate(col):
            try:
                out.append(json.loads(text))
            except (TypeError, ValueError, RecursionError) as err:
                raise FormatError(
                    f"the summary is not JSON ({type(err).__name__})",
                    path=self.path / INDEX,
                    record=i,
                    field="summary",
                ) from None
        for i, d in enumerate(out):
            if not isinstance(d, dict):
                raise FormatError(
                    "the summary is not a JSON object", path=self.path / INDEX, record=i, field="summary"
                )
            for key, kinds in _SUMMARY_FIELDS.items():
                v = d.get(key, _MISSING)
                if v is _MISSING or not isinstance(v, kinds) or (isinstance(v, bool) and bool not in kinds):
                    what = "missing" if v is _MISSING else f"a {type(v).__name__}"
                    raise FormatError(
                        f"the summary's {key} is {what}; expected {'/'.join(k.__name__ for k in kinds)}",
                        path=self.path / INDEX,
                        record=i,
                        field=f"summary.{key}",
                    )
        return out

    def close(self) -> None:
        """Drop the shard mappings (scenes already loaded keep theirs alive)."""
        self._maps = {}

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_maps"] = {}
        return state

    def __iter__(self) -> Iterator[Scene]:
        for i in range(len(self)):
            yield self.load(i)
