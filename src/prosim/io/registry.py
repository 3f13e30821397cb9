"""Registry of scene-source adapters and format detection.

Each raw format is one small adapter class registered by name with :func:`register`. An adapter
opens a path (a file or a directory) and gives random access to the scenes in it:

.. code-block:: python

    @register
    class MyFormatReader(SceneReader):
        name = "myformat"            # the --format name
        suffixes = (".myf",)         # used by the default detect()

        @classmethod
        def detect(cls, path: Path) -> bool: ...   # cheap: suffix or a few header bytes
        def __init__(self, path: Path): ...       # index the file, do not parse every scene
        def __len__(self) -> int: ...
        def load(self, index: int) -> Scene: ... # parse one scene

Adapters raise :class:`prosim.errors.ProsimError` subclasses naming the file and record. Helpers the
adapters share live in :mod:`prosim.io._common` (dataset-directory layouts, JSON files, located
errors, ids, polygon rings, the TFRecord reader base) and :mod:`prosim.io._tables` (long Arrow tables
of (track, step) rows -> dense ``[A, T]`` arrays).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import ClassVar

from prosim.errors import ProsimError, UnknownFormatError
from prosim.scene import Scene

_ADAPTERS: dict[str, type[SceneReader]] = {}
_LOADED_BUILTINS = False


class SceneReader:
    """Random access to the scenes of one source path. Subclass and :func:`register`."""

    name: ClassVar[str] = ""
    suffixes: ClassVar[tuple[str, ...]] = ()
    #: lower numbers are tried first by :func:`detect_format`
    priority: ClassVar[int] = 50

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    @classmethod
    def detect(cls, path: Path) -> bool:
        return path.is_file() and any(path.name.endswith(s) for s in cls.suffixes)

    def __len__(self) -> int:
        raise NotImplementedError

    def load(self, index: int) -> Scene:
        raise NotImplementedError

    def scenario_id(self, index: int) -> str | None:
        """The scenario id of scene ``index`` (default: parse it)."""
        return self.load(index).scenario_id

    def __getitem__(self, index: int) -> Scene:
        n = len(self)
        if not -n <= index < n:
            raise IndexError(f"{self.path}: scene index {index} outside [0, {n})")
        return self.load(index % n)

    def __iter__(self) -> Iterator[Scene]:
        for i in range(len(self)):
            yield self.load(i)

    def find(self, scenario_id: str) -> Scene:
        """The scene with ``scenario_id``; a clear error if absent."""
        for i in range(len(self)):
            if self.scenario_id(i) == scenario_id:
                return self.load(i)
        raise ProsimError(
            f"no scene with scenario_id {scenario_id!r} (has {len(self)} scenes)", path=self.path
        )


def register(cls: type[SceneReader]) -> type[SceneReader]:
    """Class decorator: register ``cls`` under ``cls.name``."""
    if not cls.name:
        raise ValueError(f"{cls.__name__} has no name")
    _ADAPTERS[cls.name] = cls
    return cls


def _load_builtins() -> None:
    global _LOADED_BUILTINS
    if _LOADED_BUILTINS:
        return
    _LOADED_BUILTINS = True
    import importlib

    for module in ("womd", "womd_example", "trajdata", "scenarionet", "gpudrive", "av2", "cache"):
        try:
            importlib.import_module(f"prosim.io.{module}")
        except ModuleNotFoundError as err:  # an adapter module not written yet, or an optional dep
            if err.name != f"prosim.io.{module}":
                raise


def adapters() -> dict[str, type[SceneReader]]:
    """All registered adapters by name."""
    _load_builtins()
    return dict(_ADAPTERS)


def detect_format(path: str | os.PathLike[str]) -> str:
    """Name of the adapter that recognises ``path``; :class:`UnknownFormatError` if none does."""
    p = Path(path)
    if not p.exists():
        raise UnknownFormatError("no such file or directory", path=p)
    for cls in sorted(adapters().values(), key=lambda c: (c.priority, c.name)):
        if cls.detect(p):
            return cls.name
    raise UnknownFormatError(
        f"unknown scene format; expected one of {sorted(adapters())} (pass --format to force one)", path=p
    )


def open_source(path: str | os.PathLike[str], format: str | None = None) -> SceneReader:
    """Open ``path`` with the adapter ``format`` (default: detected)."""
    name = format or detect_format(path)
    table = adapters()
    if name not in table:
        raise UnknownFormatError(f"unknown format {name!r}; expected one of {sorted(table)}", path=path)
    return table[name](Path(path))


def expand_sources(
    sources: Iterable[str | os.PathLike[str]], format: str | None = None
) -> list[tuple[Path, str]]:
    """``(path, format)`` of every scene source: a path a reader recognises as is, or else, for a
    directory, every file or subdirectory under it that one recognises, searched recursively (sorted;
    hidden entries and others ignored). The one expansion behind ``prosim convert``, ``inspect``,
    ``eval --data`` and the data benchmark, so they all see the same scenes.

    With ``format`` given, each path is taken as is (it must exist). Raises
    :class:`prosim.errors.UnknownFormatError` for a path with nothing recognisable."""
    out: list[tuple[Path, str]] = []
    for src in sources:
        path = Path(src)
        if format is not None:
            if not path.exists():
                raise ProsimError("no such file or directory", path=path)
            out.append((path, format))
            continue
        try:
            out.append((path, detect_format(path)))
            continue
        except ProsimError:
            if not path.is_dir():
                raise
        found = _scan_dir(path)
        if not found:
            detect_format(path)  # raises the unknown-format error naming the directory
        out.extend(found)
    return out


def _scan_dir(path: Path) -> list[tuple[Path, str]]:
    found: list[tuple[Path, str]] = []
    for child in sorted(path.iterdir()):
        if child.name.startswith("."):
            continue
        try:
            found.append((child, detect_format(child)))
        except ProsimError:
            if child.is_dir():
                found.extend(_scan_dir(child))
    return found


def split_fragment(spec: str | os.PathLike[str]) -> tuple[Path, str | None]:
    """``"file.tfrecord#abc"`` -> (Path("file.tfrecord"), "abc"); no fragment -> None."""
    text = os.fspath(spec)
    if "#" in text and not Path(text).exists():
        path, _, frag = text.rpartition("#")
        return Path(path), frag or None
    return Path(text), None


def load_scene(spec: str | os.PathLike[str], format: str | None = None) -> Scene:
    """Load one scene: ``PATH`` (its first scene) or ``PATH#scenario_id`` or ``PATH#index``."""
    path, frag = split_fragment(spec)
    reader = open_source(path, format)
    if frag is None:
        if len(reader) == 0:
            raise ProsimError("source holds no scenes", path=path)
        return reader[0]
    if frag.isdigit() and int(frag) < len(reader):
        try:
            return reader.find(frag)
        except ProsimError:
            return reader[int(frag)]
    return reader.find(frag)


def iter_scenes(paths: Sequence[str | os.PathLike[str]], format: str | None = None) -> Iterator[Scene]:
    """Every scene of every path, lazily, in order."""
    for path in paths:
        yield from open_source(path, format)
