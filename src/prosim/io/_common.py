"""Helpers shared by the scene-format adapters: source layouts, JSON files, located errors, ids,
polygon rings, and the base of the one-scene-per-TFRecord-record readers."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from prosim.errors import FormatError, ProsimError
from prosim.io.registry import SceneReader
from prosim.io.tfrecord import TFRecordFile

__all__ = [
    "MALFORMED",
    "TFRecordSceneReader",
    "close_ring",
    "dataset_dirs",
    "drop_closing_point",
    "first_appearance",
    "malformed_input",
    "read_json",
    "stable_id",
    "stack_signals",
    "xyz_points",
]

#: Exceptions that malformed (but safely parsed) input raises inside a converter (RecursionError:
#: input nested deeper than any scene is; MemoryError: sizes no real scene has).
MALFORMED: tuple[type[Exception], ...] = (
    KeyError,
    TypeError,
    ValueError,
    IndexError,
    AttributeError,
    OverflowError,
    RecursionError,
    MemoryError,
)


def dataset_dirs(path: Path, is_dataset: Callable[[Path], bool]) -> Iterator[Path]:
    """The dataset directories a source path names, lazily: ``path`` itself when ``is_dataset(path)``,
    else (``path`` a directory) its subdirectories that are datasets, in name order; none otherwise.

    This is the "one dataset directory, or a directory of them" layout of AV2, ScenarioNet and
    trajdata sources; ``any(dataset_dirs(p, ...))`` is a cheap detection test.
    """
    if is_dataset(path):
        yield path
    elif path.is_dir():
        for sub in sorted(path.iterdir()):
            if is_dataset(sub):
                yield sub


@contextmanager
def malformed_input(path: Path, what: str, also: tuple[type[BaseException], ...] = ()) -> Iterator[None]:
    """Make every error escaping the block one line naming ``path``.

    A :class:`ProsimError` without a file gets ``path``; an exception of :data:`MALFORMED` (or
    ``also``) becomes ``FormatError("<what> (<ExceptionType>: <message>)")``, e.g. ``what`` =
    ``"not a GPUDrive scenario"``. Anything else (a bug) propagates unchanged.
    """
    try:
        yield
    except ProsimError as err:
        raise err.with_context(path=path) from None
    except MALFORMED + also as err:
        text = str(err)
        text = text if len(text) <= 200 else text[:197] + "..."
        raise FormatError(f"{what} ({type(err).__name__}: {text})", path=path) from None


def read_json(path: Path, what: str | None = None) -> Any:
    """The parsed JSON document in ``path``.

    Raises:
        FormatError: unreadable file, or invalid JSON (with the line and column of the problem);
            ``what`` (e.g. ``"map"``) names the document in the message.
    """
    try:
        with open(path, "rb") as handle:
            return json.loads(handle.read())
    except RecursionError:
        subject = f"{what} is" if what else "JSON is"
        raise FormatError(f"{subject} nested too deeply to be a scene file", path=path) from None
    except json.JSONDecodeError as err:
        subject = f"{what} is not" if what else "not"
        raise FormatError(
            f"{subject} valid JSON (truncated?): {err.msg} at line {err.lineno} column {err.colno}", path=path
        ) from None
    except (OSError, UnicodeDecodeError) as err:
        raise FormatError(f"cannot read {what + ' ' if what else ''}JSON: {err}", path=path) from None
    except ValueError as err:  # e.g. an integer with more digits than Python converts
        raise FormatError(
            f"{what + ' is ' if what else ''}not valid JSON: {str(err)[:120]}", path=path
        ) from None


def xyz_points(points: Any, field: str, path: Path) -> np.ndarray:
    """``[n, 3]`` float64 from a JSON list of ``{"x", "y", "z"?}`` objects (z = 0 where absent).

    Raises:
        FormatError: not such a list (names ``path`` and ``field``). Values are not checked for
            finiteness: callers decide (e.g. sentinels at invalid steps).
    """
    try:
        return np.array([[p["x"], p["y"], p.get("z", 0.0)] for p in points], dtype=np.float64).reshape(-1, 3)
    except (KeyError, TypeError, ValueError, AttributeError):
        raise FormatError("expected a list of {x, y[, z]} points", path=path, field=field) from None


def stack_signals(
    lane_ids: list[int], rows: list[np.ndarray], stops: list[np.ndarray], num_steps: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-lane signal lists as the scene's arrays: ``[L]`` int64 lane ids, ``[L, T]`` int8 states
    (``rows``, each ``[T]``), ``[L, 3]`` float64 stop points; ``L = 0`` gives empty arrays of those
    shapes."""
    if not lane_ids:
        return np.zeros(0, np.int64), np.zeros((0, num_steps), np.int8), np.zeros((0, 3))
    return np.array(lane_ids, np.int64), np.stack(rows), np.stack(stops)


def stable_id(text: str) -> int:
    """A stable non-negative 62-bit int64 id of ``text`` (BLAKE2b, 8 bytes little-endian, >> 2), for
    source ids that are not numbers."""
    return int.from_bytes(hashlib.blake2b(text.encode(), digest_size=8).digest(), "little") >> 2


def first_appearance(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Group ``keys`` by value, groups numbered in order of first appearance (vectorised).

    Args:
        keys: ``[N]`` values, or ``[N, K]`` rows (a row is one key).

    Returns:
        ``values`` ``[G]`` (or ``[G, K]``): the distinct keys, in order of first appearance;
        ``first`` ``[G]``: index in ``keys`` of each group's first occurrence (ascending);
        ``group`` ``[N]``: group number of each key, so ``values[group]`` equals ``keys``.
    """
    axis = 0 if keys.ndim == 2 else None
    uniq, first, inverse = np.unique(keys, axis=axis, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty(order.size, np.int64)
    rank[order] = np.arange(order.size)
    return uniq[order], first[order], rank[inverse.reshape(-1)]


def drop_closing_point(points: np.ndarray) -> np.ndarray:
    """``points`` ``[n, D]`` without its last point when that repeats the first (polygons are stored
    open); unchanged otherwise."""
    if points.shape[0] > 1 and np.array_equal(points[0], points[-1]):
        return points[:-1]
    return points


def close_ring(points: np.ndarray) -> np.ndarray:
    """``points`` ``[n, D]`` with the first point appended when the last differs (a closed ring);
    unchanged otherwise (also for fewer than two points)."""
    if points.shape[0] > 1 and not np.array_equal(points[0], points[-1]):
        return np.concatenate([points, points[:1]], axis=0)
    return points


class TFRecordSceneReader(SceneReader):
    """Base of the readers of TFRecord files holding one serialised scene per record (WOMD Scenario,
    WOMD tf.Example): opening indexes the record headers only; subclasses convert :meth:`payload`."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self._file = TFRecordFile(self.path)

    def __len__(self) -> int:
        return len(self._file)

    def payload(self, index: int) -> bytes:
        """The serialised message of record ``index`` (CRC-checked)."""
        return self._file.read(index)

    @property
    def offsets(self) -> np.ndarray:
        """``[N]`` int64 byte offset of each record's header in the file."""
        return self._file.offsets

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r}, records={len(self)})"
