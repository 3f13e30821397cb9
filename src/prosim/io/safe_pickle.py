"""A restricted unpickler for untrusted ``.pkl`` / ``.dill`` scene files.

Unpickling a file as it is runs whatever callable the file names (``os.system`` via ``__reduce__``,
for example). :func:`restricted_load` instead resolves every global through an allow-list
(:data:`DEFAULT_ALLOWED`) that maps the few names the supported formats use to plain stand-ins, and
refuses every other global with :class:`~prosim.errors.UnsafePickleError` naming the file and the
global. Nothing outside the allow-list is imported, and neither trajdata nor dill is needed.

What is allowed (and what each becomes):

* numpy array / scalar reconstruction (``numpy.core.multiarray._reconstruct`` and ``scalar``, also
  under ``numpy._core``; ``numpy.ndarray``, ``numpy.dtype``, ``numpy.core.numeric._frombuffer``):
  the real numpy functions, which only build arrays.
* ``_codecs.encode`` with a text codec (protocol-2 pickles spell bytes that way).
* builtins that only build values: ``set``, ``frozenset``, ``complex``, ``slice``, ``range``,
  ``bytearray``, ``int``, ``float``, ``str``, ``bytes``, ``bool``, ``list``, ``dict``, ``tuple``.
* ``collections.OrderedDict`` (real) and ``collections.defaultdict`` (:class:`DefaultDictStandIn`, a
  plain ``dict`` that records its factory and never calls it).
* ``pathlib.PosixPath`` / ``WindowsPath`` / ``Path``: the *pure* path classes (no file access).
* dill's ``dill._dill._load_type`` for the single type name ``"PartialType"`` (dill's spelling of
  ``functools.partial``), which becomes :class:`PartialStandIn` (records func/args/keywords, never
  calls anything). Other ``_load_type`` names are refused.
* trajdata's metadata records (``trajdata.data_structures.scene_metadata.Scene`` and
  ``SceneMetadata``, ``environment.EnvMetadata``, ``scene_tag.SceneTag``, ``agent.AgentMetadata``,
  ``agent.FixedExtent`` / ``VariableExtent``, ``dataset_specific.scene_records.*SceneRecord``):
  :class:`RecordStandIn` subclasses (attribute bags; constructor arguments are kept in ``args``);
  ``agent.AgentType`` becomes the :class:`TrajdataAgentType` ``IntEnum``.
* trajdata's ``const_lambda`` helper (only ever stored inside a partial): a :class:`GlobalRef`, which
  refuses to be called.
"""

from __future__ import annotations

import _compat_pickle
import io
import os
import pathlib
import pickle
from collections import OrderedDict
from enum import IntEnum
from typing import IO, Any, Mapping

import numpy as np

from prosim.errors import FormatError, UnsafePickleError

__all__ = [
    "DEFAULT_ALLOWED", "DefaultDictStandIn", "GlobalRef", "PartialStandIn", "RecordStandIn",
    "RestrictedUnpickler", "TrajdataAgentType", "restricted_load",
]


class TrajdataAgentType(IntEnum):
    """Stand-in for ``trajdata.data_structures.agent.AgentType``."""

    UNKNOWN = 0
    VEHICLE = 1
    PEDESTRIAN = 2
    BICYCLE = 3
    MOTORCYCLE = 4


class RecordStandIn:
    """A plain attribute object standing in for a pickled class instance.

    ``args`` holds the positional constructor arguments (``NEWOBJ`` / ``REDUCE``), the pickled state
    dict becomes attributes. ``global_name`` (class attribute) is the ``module.name`` it replaces.
    Named-tuple records (trajdata ``*SceneRecord``) are indexable through ``args``.
    """

    global_name: str = ""

    def __new__(cls, *args: Any, **kwargs: Any) -> "RecordStandIn":
        obj = super().__new__(cls)
        obj.__dict__["args"] = tuple(args)
        obj.__dict__.update(kwargs)
        return obj

    def __init__(self, *args: Any, **kwargs: Any) -> None:  # state arrives via __setstate__
        pass

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2 and (state[0] is None or isinstance(state[0], dict)):
            state, slots = state  # (dict state, slot state)
            if isinstance(slots, dict):
                self.__dict__.update({str(k): v for k, v in slots.items()})
        if isinstance(state, dict):
            self.__dict__.update({str(k): v for k, v in state.items()})
        elif state is not None:
            self.__dict__["state"] = state

    def __getitem__(self, index: int) -> Any:
        return self.__dict__["args"][index]

    def __len__(self) -> int:
        return len(self.__dict__["args"])

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter(self.__dict__["args"])

    def __repr__(self) -> str:
        fields = {k: v for k, v in self.__dict__.items() if k != "args"}
        return f"<{self.global_name} args={self.__dict__['args']!r} {fields!r}>"


class DefaultDictStandIn(dict):  # type: ignore[type-arg]
    """``collections.defaultdict`` stand-in: a plain dict; the factory is recorded, never called."""

    def __init__(self, default_factory: Any = None, *args: Any) -> None:
        super().__init__(*args)
        self.default_factory = default_factory

    def __reduce__(self) -> Any:  # pickles as a plain dict
        return (dict, (dict(self),))


class PartialStandIn:
    """dill's ``PartialType`` (``functools.partial``) stand-in: records, never calls."""

    def __init__(self, func: Any = None, *args: Any, **keywords: Any) -> None:
        self.func, self.args, self.keywords = func, args, keywords

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 4:
            self.func, self.args, self.keywords, _ = state
            self.args = tuple(self.args or ())
            self.keywords = dict(self.keywords or {})


class GlobalRef:
    """A reference to a global function the file names; calling it raises."""

    def __init__(self, module: str, name: str) -> None:
        self.module, self.name = module, name

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        raise UnsafePickleError(f"pickle tried to call {self.module}.{self.name}, which is not allowed")

    def __repr__(self) -> str:
        return f"<GlobalRef {self.module}.{self.name}>"


_RECORD_CLASSES: dict[str, type[RecordStandIn]] = {}


def _record(module: str, name: str) -> type[RecordStandIn]:
    key = f"{module}.{name}"
    cls = _RECORD_CLASSES.get(key)
    if cls is None:
        cls = type(name, (RecordStandIn,), {"global_name": key, "__module__": __name__})
        _RECORD_CLASSES[key] = cls
    return cls


def _dill_load_type(name: str) -> type:
    if name == "PartialType":
        return PartialStandIn
    raise UnsafePickleError(f"global dill._dill._load_type({name!r}) is not allowed")


def _codecs_encode(text: str, encoding: str = "utf-8") -> bytes:
    """``_codecs.encode`` as protocol-2 pickles use it for bytes (text codecs only)."""
    if encoding.lower().replace("_", "-") not in ("latin1", "latin-1", "utf-8", "utf8", "ascii"):
        raise UnsafePickleError(f"global _codecs.encode with codec {encoding!r} is not allowed")
    return str(text).encode(encoding)


def _numpy_entries() -> dict[tuple[str, str], Any]:
    import importlib

    try:  # numpy >= 2 keeps the implementation under numpy._core
        core = importlib.import_module("numpy._core.multiarray")
        numeric = importlib.import_module("numpy._core.numeric")
    except ImportError:  # pragma: no cover - numpy 1.x
        core = importlib.import_module("numpy.core.multiarray")
        numeric = importlib.import_module("numpy.core.numeric")
    out: dict[tuple[str, str], Any] = {("numpy", "ndarray"): np.ndarray, ("numpy", "dtype"): np.dtype}
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        out[(mod, "_reconstruct")] = core._reconstruct
        out[(mod, "scalar")] = core.scalar
    if hasattr(numeric, "_frombuffer"):
        for mod in ("numpy.core.numeric", "numpy._core.numeric"):
            out[(mod, "_frombuffer")] = numeric._frombuffer
    return out


def _default_allowed() -> dict[tuple[str, str], Any]:
    table = _numpy_entries()
    for name in ("set", "frozenset", "complex", "slice", "range", "bytearray", "int", "float", "str",
                 "bytes", "bool", "list", "dict", "tuple"):
        table[("builtins", name)] = getattr(__import__("builtins"), name)
    table[("_codecs", "encode")] = _codecs_encode
    table[("collections", "OrderedDict")] = OrderedDict
    table[("collections", "defaultdict")] = DefaultDictStandIn
    for name, cls in (("PosixPath", pathlib.PurePosixPath), ("PurePosixPath", pathlib.PurePosixPath),
                      ("WindowsPath", pathlib.PureWindowsPath), ("PureWindowsPath", pathlib.PureWindowsPath),
                      ("Path", pathlib.PurePosixPath)):
        table[("pathlib", name)] = cls
    table[("dill._dill", "_load_type")] = _dill_load_type
    td = "trajdata.data_structures"
    for mod, name in ((f"{td}.scene_metadata", "Scene"), (f"{td}.scene_metadata", "SceneMetadata"),
                      (f"{td}.scene", "Scene"), (f"{td}.scene", "SceneMetadata"),
                      (f"{td}.environment", "EnvMetadata"), (f"{td}.scene_tag", "SceneTag"),
                      (f"{td}.agent", "AgentMetadata"), (f"{td}.agent", "FixedExtent"),
                      (f"{td}.agent", "VariableExtent")):
        table[(mod, name)] = _record(mod, name)
    table[(f"{td}.agent", "AgentType")] = TrajdataAgentType
    for name in ("WaymoSceneRecord", "NuscSceneRecord", "LyftSceneRecord", "EUPedsRecord",
                 "NuPlanSceneRecord", "Argoverse2Record", "InteractionRecord", "SDDPedsRecord"):
        table[("trajdata.dataset_specific.scene_records", name)] = _record(
            "trajdata.dataset_specific.scene_records", name)
    table[("trajdata.dataset_specific.waymo.waymo_dataset", "const_lambda")] = GlobalRef(
        "trajdata.dataset_specific.waymo.waymo_dataset", "const_lambda")
    return table


#: ``(module, name) -> object`` the unpickler resolves; everything else is refused.
DEFAULT_ALLOWED: Mapping[tuple[str, str], Any] = _default_allowed()


class RestrictedUnpickler(pickle.Unpickler):
    """``pickle.Unpickler`` whose ``find_class`` only resolves the ``allowed`` table."""

    def __init__(self, file: IO[bytes], *, path: str | None = None,
                 allowed: Mapping[tuple[str, str], Any] | None = None) -> None:
        super().__init__(file)
        self._path = path
        self._allowed = DEFAULT_ALLOWED if allowed is None else allowed

    def find_class(self, module: str, name: str) -> Any:
        # Python 2 names (protocol < 3 pickles), mapped as pickle's own find_class does (fix_imports);
        # this only renames the lookup key, nothing is imported.
        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        elif module in _compat_pickle.IMPORT_MAPPING:
            module = _compat_pickle.IMPORT_MAPPING[module]
        try:
            return self._allowed[(module, name)]
        except (KeyError, TypeError):
            raise UnsafePickleError(
                f"pickle names the global {module}.{name}, which the restricted unpickler refuses "
                f"(only numpy arrays, plain builtins and known metadata records are allowed)",
                path=self._path) from None

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError("pickle uses persistent ids, which are not allowed", path=self._path)


def restricted_load(source: str | os.PathLike[str] | bytes | bytearray | memoryview | IO[bytes], *,
                    path: str | os.PathLike[str] | None = None,
                    allowed: Mapping[tuple[str, str], Any] | None = None) -> Any:
    """Unpickle ``source`` (a path, the bytes, or a binary file) through the allow-list.

    Args:
        source: a file path, the pickle bytes, or an open binary file.
        path: the file name used in error messages (default: ``source`` when it is a path).
        allowed: the ``(module, name) -> object`` table to resolve (default :data:`DEFAULT_ALLOWED`).

    Raises:
        UnsafePickleError: the pickle names a global outside ``allowed`` (nothing is called).
        FormatError: the file is truncated or not a pickle.
    """
    if isinstance(source, (str, os.PathLike)):
        where = os.fspath(path if path is not None else source)
        try:
            with open(source, "rb") as handle:
                data = handle.read()
        except OSError as err:
            raise FormatError(f"cannot read pickle: {err.strerror or err}", path=where) from None
        stream: IO[bytes] = io.BytesIO(data)
    elif isinstance(source, (bytes, bytearray, memoryview)):
        where = None if path is None else os.fspath(path)
        stream = io.BytesIO(bytes(source))
    else:
        where = None if path is None else os.fspath(path)
        stream = source
    try:
        return RestrictedUnpickler(stream, path=where, allowed=allowed).load()
    except UnsafePickleError as err:
        raise err.with_context(path=where) from None
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, IndexError, KeyError, AttributeError,
            OverflowError, MemoryError, UnicodeDecodeError) as err:
        kind = "truncated pickle" if isinstance(err, EOFError) else "not a valid pickle"
        raise FormatError(f"{kind}: {type(err).__name__}: {err}", path=where) from None
