"""Arrow tables of one row per (track, time step) -> dense ``[A, T]`` arrays.

Shared by the adapters whose sources are long tables: AV2 (``scenario_*.parquet``, one row per
(``track_id``, ``timestep``)) and trajdata (``agent_data_dt*.feather``, one row per (``agent_id``,
``scene_ts``)). Each adapter decides which slot a track gets (the order of agents) and how many steps
a scene has; :class:`TrackRows` then checks the rows and scatters columns into dense arrays, with
errors that name the file, the track and the step::

    rows = TrackRows(slot, step, ids, num_steps, path, track_label="track", track_column="track_id",
                     step_column="timestep")
    rows.check_unique()                              # one row per (track, step)
    x = rows.column(table, "position_x")             # [N] float64, finite
    valid, heading = rows.valid(), rows.dense(h)     # [A, T] bool, [A, T] (0 where no row)
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from pyarrow import feather

from prosim.errors import FormatError

__all__ = ["MAX_STEPS", "ArrowFile", "TrackRows", "encode_strings", "read_table"]

#: Sanity bound on the number of time steps of one scene (a larger step index is corrupt input).
MAX_STEPS = 100_000


class ArrowFile(enum.Enum):
    """On-disk container of an Arrow table; the value is how errors name it."""

    PARQUET = "Parquet"
    FEATHER = "Arrow/Feather"


def read_table(path: Path, kind: ArrowFile, columns: Sequence[str]) -> pa.Table:
    """Read and fully validate the table in ``path``, which must hold every name in ``columns``.

    Raises:
        FormatError: the file is missing, unreadable or truncated (corrupt buffers fail here, not
            later), or lacks one of ``columns`` (all missing ones are named).
    """
    try:
        if kind is ArrowFile.PARQUET:
            table = pq.read_table(path)
        else:
            table = feather.read_table(path, memory_map=False)
        table.validate(full=True)
    except FileNotFoundError:
        raise FormatError("missing file", path=path) from None
    except (pa.ArrowException, OSError, ValueError) as err:
        raise FormatError(f"not a readable {kind.value} file (truncated?): {err}", path=path) from None
    names = set(table.column_names)
    missing = [c for c in columns if c not in names]
    if missing:
        raise FormatError(f"missing columns {missing}; expected {list(columns)}", path=path)
    return table


def encode_strings(column: pa.ChunkedArray | pa.Array, name: str, path: Path) -> tuple[list[str], np.ndarray]:
    """Dictionary-encode a column of ids (any type, read as strings), without pandas.

    Returns:
        ``values``: the distinct values as ``str``, sorted; ``codes``: ``[N]`` int64 index into
        ``values`` of each row (equal strings share one code, even in a pre-encoded column whose
        dictionary repeats a value).

    Raises:
        FormatError: a null value (names the column ``name`` and the first null row).
    """
    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    if not pa.types.is_dictionary(arr.type):
        if not (pa.types.is_string(arr.type) or pa.types.is_large_string(arr.type)):
            arr = arr.cast(pa.string())
        arr = arr.dictionary_encode()
    if arr.null_count:
        row = int(np.flatnonzero(~arr.is_valid().to_numpy(zero_copy_only=False))[0])
        raise FormatError(f"null {name} at row {row}; expected a value in every row", path=path)
    values = [str(v) for v in arr.dictionary.to_pylist()]
    codes = arr.indices.to_numpy(zero_copy_only=False).astype(np.int64, copy=False)
    uniq = sorted(set(values))
    position = {v: i for i, v in enumerate(uniq)}
    remap = np.array([position[v] for v in values], np.int64)
    return uniq, remap[codes] if codes.size else codes


@dataclass(frozen=True)
class TrackRows:
    """Where each of the ``N`` rows of a long table lands in dense ``[A, T]`` arrays.

    Attributes:
        slot: ``[N]`` int64 track (agent) index of each row, in ``[0, A)``.
        step: ``[N]`` int64 time step of each row, in ``[0, T)``.
        ids: ``[A]`` track ids in slot order (errors name tracks by these).
        num_steps: ``T``.
        path: the file the rows come from (named by every error).
        track_label: what errors call a track (``"track"``, ``"agent"``).
        track_column: the table's track id column (``"track_id"``).
        step_column: the table's step column (``"timestep"``); errors name steps by it.
    """

    slot: np.ndarray
    step: np.ndarray
    ids: Sequence[str]
    num_steps: int
    path: Path
    track_label: str = "track"
    track_column: str = "track_id"
    step_column: str = "timestep"

    @property
    def num_tracks(self) -> int:
        """``A``."""
        return len(self.ids)

    def check_unique(self) -> None:
        """Raise :class:`FormatError` naming the first (track, step) that has more than one row."""
        key = np.sort(self.slot * self.num_steps + self.step)
        repeated = key[1:][key[1:] == key[:-1]]
        if repeated.size:
            dup = int(repeated[0])
            raise FormatError(
                f"duplicate rows for {self.track_label} {self.ids[dup // self.num_steps]!r} at "
                f"{self.step_column} {dup % self.num_steps}; expected one row per ({self.track_column}, "
                f"{self.step_column})",
                path=self.path,
            )

    def column(self, table: pa.Table, name: str) -> np.ndarray:
        """Column ``name`` as ``[N]`` float64; a :class:`FormatError` naming the value, track, step and
        row of its first non-finite (or null) entry."""
        arr = table.column(name).to_numpy().astype(np.float64, copy=False)
        bad = ~np.isfinite(arr)
        if bad.any():
            r = int(np.flatnonzero(bad)[0])
            raise FormatError(
                f"non-finite {name} {float(arr[r])} for {self.track_label} {self.ids[int(self.slot[r])]!r} at "
                f"{self.step_column} {int(self.step[r])} (row {r}); expected finite numbers",
                path=self.path,
            )
        return arr

    def valid(self) -> np.ndarray:
        """``[A, T]`` bool: True where a row exists."""
        out = np.zeros((self.num_tracks, self.num_steps), bool)
        out[self.slot, self.step] = True
        return out

    def dense(self, *columns: np.ndarray, channels: int | None = None) -> np.ndarray:
        """Scatter ``[N]`` per-row columns into a float64 array, zeros where a (track, step) has no row.

        One column and no ``channels``: ``[A, T]``. Otherwise ``[A, T, C]`` with ``C = channels`` (default
        ``len(columns)``); column ``k`` fills channel ``k`` and channels past the columns stay 0 (e.g.
        ``dense(x, y, channels=3)`` for 2-D positions with z = 0).
        """
        if len(columns) == 1 and channels is None:
            out = np.zeros((self.num_tracks, self.num_steps))
            out[self.slot, self.step] = columns[0]
            return out
        out = np.zeros((self.num_tracks, self.num_steps, channels or len(columns)))
        out[self.slot, self.step, : len(columns)] = np.stack(columns, axis=1)
        return out
