"""Scene loading of ``prosim eval --data``: a lazily loaded, LRU-cached list of the scenes of its sources."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from prosim.errors import ConfigError, ProsimError
from prosim.scene import Scene


class SceneList(Sequence[Scene]):
    """The selected scenes of one or more readers, loaded on access (a few kept in an LRU cache).

    An evaluation touches each scene a few times (realism, then controllability, per policy), so a large
    dataset is never held in memory at once; ``cache_size`` should be at least the batch size.
    """

    def __init__(self, entries: Sequence[tuple[Any, int]], cache_size: int = 16) -> None:
        self._entries = list(entries)
        self._cache: dict[int, Scene] = {}
        self._cache_size = max(1, int(cache_size))

    def __len__(self) -> int:
        return len(self._entries)

    def location(self, index: int) -> str:
        """Where scene ``index`` comes from, without loading it: ``<source file name>#<index in it>``."""
        reader, k = self._entries[index]
        return f"{Path(reader.path).name}#{k}"

    def __getitem__(self, index: Any) -> Any:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        i = int(index)
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(index)
        scene = self._cache.pop(i, None)
        if scene is None:
            reader, k = self._entries[i]
            scene = reader.load(k)
        self._cache[i] = scene  # most recently used last
        while len(self._cache) > self._cache_size:
            self._cache.pop(next(iter(self._cache)))
        return scene


def load_scenes(
    paths: Sequence[str | os.PathLike[str]],
    max_scenes: int | None = None,
    format: str | None = None,
    held_out: int | None = None,
    cache_size: int = 16,
) -> SceneList:
    """Scenes of every source in ``paths`` (expanded by :func:`prosim.io.expand_sources`), in order, loaded lazily.

    Args:
        max_scenes: keep only the first ``max_scenes`` (after the ``held_out`` selection); None = all.
        held_out: keep only the last ``held_out`` scenes of the concatenated sources, the split that
            ``prosim train`` holds out with ``data.holdout`` (``prosim.train.data.split_indices``).
        cache_size: scenes kept in memory (see :class:`SceneList`).
    """
    from prosim.io.registry import expand_sources, open_source

    if not paths:
        raise ConfigError("no dataset given", field="--data")
    if max_scenes is not None and max_scenes < 1:
        raise ConfigError(f"--max-scenes must be >= 1, got {max_scenes}", field="--max-scenes")
    readers = [open_source(p, fmt) for p, fmt in expand_sources(paths, format)]
    total = sum(len(r) for r in readers)
    start = 0
    if held_out is not None:
        if not 1 <= held_out <= total:
            raise ConfigError(
                f"--held-out {held_out} must be between 1 and the dataset's {total} scenes",
                field="--held-out",
            )
        start = total - held_out
    stop = total if max_scenes is None else min(total, start + max_scenes)
    entries: list[tuple[Any, int]] = []
    offset = 0
    for reader in readers:
        n = len(reader)
        entries += [(reader, i) for i in range(max(0, start - offset), min(n, stop - offset))]
        offset += n
    if not entries:
        raise ProsimError(
            "the dataset holds no scenes", path=", ".join(str(p) for p in paths), field="--data"
        )
    return SceneList(entries, cache_size)


def scene_name(scene: Scene, index: int) -> str:
    """The scenario id, or ``scene<index>`` when the source has none."""
    return scene.scenario_id if scene.scenario_id else f"scene{index}"
