"""A restricted unpickler for untrusted ``.pkl`` / ``.dill`` scene files.

Unpickling a file as it is runs whatever callable the file names (``os.system`` via ``__reduce__``,
for example). :func:`restricted_load` instead resolves every global through an allow-list
(:data:`DEFAULT_ALLOWED`) that maps the few names the supported formats use to plain, checked
constructors, and refuses every other global with :class:`~prosim.errors.UnsafePickleError` naming
the file and the global. Nothing outside the allow-list is imported, and neither trajdata nor dill
is needed.

Only plain data comes out:

* **numpy** (``numpy.core.multiarray._reconstruct`` / ``scalar``, also under ``numpy._core``;
  ``numpy.ndarray`` (only as ``_reconstruct``'s class), ``numpy.dtype``,
  ``numpy.core.numeric._frombuffer``): arrays and scalars of numeric, bool, string (``U`` / ``S``),
  void, datetime and structured dtypes. A pickled dtype is rebuilt from a checked description, never
  from the file's raw dtype state: object dtypes (``O``, also inside fields or sub-arrays) are
  refused, every field must lie inside the item (``0 <= offset``, ``offset + field size <=
  itemsize``), and the file's dtype flags are ignored. Array state is checked before numpy sees it:
  the data must be bytes of exactly ``prod(shape) * itemsize``.
* ``_codecs.encode`` with a text codec (protocol-2 pickles spell bytes that way).
* builtins that only build values: ``set``, ``frozenset``, ``complex``, ``slice``, ``range``,
  ``bytearray``, ``int``, ``float``, ``str``, ``bytes``, ``bool``, ``list``, ``dict``, ``tuple``,
  each with the size limits below.
* ``collections.OrderedDict`` and ``collections.defaultdict`` (:class:`DefaultDictStandIn`, a plain
  ``dict`` that records its factory and never calls it).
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

State (the pickle ``BUILD`` opcode) is applied to fresh instances only: the globals the file names
are constructor objects and frozen stand-in classes that refuse state and attribute writes, so no
file can change a class or a shared object for the rest of the process.

Limits (:class:`PickleLimits`, per file): the file size; the bytes of one array, ``bytes``,
``bytearray`` or ``str`` built by a constructor; the length of one container or ``range``; the total
bytes all constructors build; and the loaded value's nesting depth and *expanded* size (the value
walked as a tree, a shared reference counted every time it is reached -- what ``np.asarray`` or a
JSON dump of it would materialise). Reference cycles are refused. A file over a limit raises
:class:`~prosim.errors.UnsafePickleError`; nothing over the limits is allocated first.
"""

from __future__ import annotations

import _compat_pickle
import contextvars
import io
import math
import os
import pathlib
import pickle
import re
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import IntEnum
from typing import IO, Any

import numpy as np

from prosim.errors import FormatError, ProsimError, UnsafePickleError

__all__ = [
    "DEFAULT_ALLOWED",
    "DEFAULT_LIMITS",
    "DefaultDictStandIn",
    "GlobalRef",
    "PartialStandIn",
    "PickleLimits",
    "RecordStandIn",
    "RestrictedUnpickler",
    "TrajdataAgentType",
    "restricted_load",
]

_MIB = 1 << 20


@dataclass(frozen=True)
class PickleLimits:
    """Size limits of one :func:`restricted_load` call.

    Attributes:
        max_file_bytes: largest pickle file (or byte string) read, bytes.
        max_object_bytes: largest single array, ``bytes``, ``bytearray`` or ``str`` a constructor
            builds, bytes (an array's element count is bounded by the same number).
        max_items: longest single container or ``range`` a constructor builds, items.
        max_total_bytes: all bytes the constructors build for one file together, bytes (a container
            item counts 8 bytes, a dict item 64).
        max_depth: deepest nesting of containers / records in the loaded value.
        max_expanded_items: the loaded value walked as a tree, shared references counted each time
            they are reached, an array counting its elements and a string ``len // 8 + 1``.
    """

    max_file_bytes: int = 256 * _MIB
    max_object_bytes: int = 128 * _MIB
    max_items: int = 10_000_000
    max_total_bytes: int = 256 * _MIB
    max_depth: int = 64
    max_expanded_items: int = 64_000_000


#: The limits :func:`restricted_load` applies unless given others.
DEFAULT_LIMITS = PickleLimits()


class _Budget:
    """What the constructors of one load have built so far (bytes), against its limits."""

    def __init__(self, limits: PickleLimits) -> None:
        self.limits = limits
        self.total = 0

    def charge(self, nbytes: int, what: str) -> None:
        if nbytes > self.limits.max_object_bytes:
            raise UnsafePickleError(
                f"pickle builds {what} of {nbytes} bytes, over the limit of "
                f"{self.limits.max_object_bytes} bytes for one object"
            )
        self.total += nbytes
        if self.total > self.limits.max_total_bytes:
            raise UnsafePickleError(
                f"pickle builds more than {self.limits.max_total_bytes} bytes in all "
                f"(last: {what}); refused as a memory bomb"
            )

    def items(self, n: int, what: str, item_bytes: int = 8) -> None:
        if n > self.limits.max_items:
            raise UnsafePickleError(
                f"pickle builds {what} of {n} items, over the limit of {self.limits.max_items}"
            )
        self.charge(n * item_bytes, what)


_BUDGET: contextvars.ContextVar[_Budget] = contextvars.ContextVar("prosim_pickle_budget")


def _budget() -> _Budget:
    try:
        return _BUDGET.get()
    except LookupError:  # a constructor called outside restricted_load: default limits, fresh total
        return _Budget(DEFAULT_LIMITS)


class _Constructor:
    """A global the file may name: calls a checked builder; refuses state and attribute writes.

    The unpickler hands these out instead of the real classes and functions, so a ``BUILD`` opcode
    on a global (which would set attributes process-wide) raises instead.
    """

    __slots__ = ("_build", "qualname")

    def __init__(self, qualname: str, build: Callable[..., Any]) -> None:
        object.__setattr__(self, "qualname", qualname)
        object.__setattr__(self, "_build", build)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self._build(*args, **kwargs)

    def __setstate__(self, state: Any) -> None:
        raise UnsafePickleError(
            f"pickle tried to set state on the global {self.qualname}; state is only "
            "applied to fresh instances"
        )

    def __setattr__(self, name: str, value: Any) -> None:
        raise UnsafePickleError(f"pickle tried to set {name!r} on the global {self.qualname}")

    def __delattr__(self, name: str) -> None:
        raise UnsafePickleError(f"pickle tried to delete {name!r} on the global {self.qualname}")

    def __reduce__(self) -> Any:
        raise TypeError(f"{self.qualname} constructor is not picklable")

    def __repr__(self) -> str:
        return f"<restricted {self.qualname}>"


class _FrozenType(type):
    """Metaclass of the stand-in record classes: their attributes cannot be set after creation."""

    def __setattr__(cls, name: str, value: Any) -> None:
        raise UnsafePickleError(f"pickle tried to set {name!r} on the class {cls.__name__}")

    def __delattr__(cls, name: str) -> None:
        raise UnsafePickleError(f"pickle tried to delete {name!r} on the class {cls.__name__}")


class _InstanceOnly:
    """Descriptor for ``__setstate__``: the method on instances; on the class itself (a ``BUILD``
    whose target is the class) a function that refuses."""

    def __init__(self, fn: Callable[..., Any]) -> None:
        self.fn = fn

    def __get__(self, obj: Any, owner: type) -> Any:
        if obj is None:
            name = getattr(owner, "global_name", "") or owner.__name__

            def refuse(*args: Any, **kwargs: Any) -> None:
                raise UnsafePickleError(
                    f"pickle tried to set state on the class {name}; state is only applied to fresh instances"
                )

            return refuse
        return self.fn.__get__(obj, owner)


def _plain_state(state: Any) -> dict[str, Any]:
    """Attribute names and values of a pickled instance state (dunder names refused)."""
    out: dict[str, Any] = {}
    if isinstance(state, tuple) and len(state) == 2 and (state[0] is None or isinstance(state[0], dict)):
        state, slots = state  # (dict state, slot state)
        if isinstance(slots, dict):
            out.update(_plain_state(slots))
    if isinstance(state, dict):
        for k, v in state.items():
            key = str(k) if isinstance(k, (str, int)) else None
            if key is None or (key.startswith("__") and key.endswith("__")):
                what = repr(k[:60]) if isinstance(k, str) else f"key of type {type(k).__name__}"
                raise UnsafePickleError(f"pickle state sets the attribute {what}, which is not allowed")
            out[key] = v
    elif state is not None:
        out["state"] = state
    return out


class TrajdataAgentType(IntEnum):
    """Stand-in for ``trajdata.data_structures.agent.AgentType``."""

    UNKNOWN = 0
    VEHICLE = 1
    PEDESTRIAN = 2
    BICYCLE = 3
    MOTORCYCLE = 4


class RecordStandIn(metaclass=_FrozenType):
    """A plain attribute object standing in for a pickled class instance.

    ``args`` holds the positional constructor arguments (``NEWOBJ`` / ``REDUCE``), the pickled state
    dict becomes attributes. ``global_name`` (class attribute) is the ``module.name`` it replaces.
    Named-tuple records (trajdata ``*SceneRecord``) are indexable through ``args``. The class itself
    is frozen (see :class:`_FrozenType`); state only ever reaches an instance's ``__dict__``.
    """

    global_name: str = ""

    def __new__(cls, *args: Any, **kwargs: Any) -> RecordStandIn:
        obj = super().__new__(cls)
        obj.__dict__["args"] = tuple(args)
        obj.__dict__.update(_plain_state(kwargs))
        return obj

    def __init__(self, *args: Any, **kwargs: Any) -> None:  # state arrives via __setstate__
        pass

    def _setstate(self, state: Any) -> None:
        self.__dict__.update(_plain_state(state))

    __setstate__ = _InstanceOnly(_setstate)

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
    """A reference to a global function the file names; calling it raises. Immutable."""

    __slots__ = ("module", "name")

    def __init__(self, module: str, name: str) -> None:
        object.__setattr__(self, "module", module)
        object.__setattr__(self, "name", name)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        raise UnsafePickleError(f"pickle tried to call {self.module}.{self.name}, which is not allowed")

    def __setstate__(self, state: Any) -> None:
        raise UnsafePickleError(f"pickle tried to set state on the global {self.module}.{self.name}")

    def __setattr__(self, name: str, value: Any) -> None:
        raise UnsafePickleError(f"pickle tried to set {name!r} on the global {self.module}.{self.name}")

    def __repr__(self) -> str:
        return f"<GlobalRef {self.module}.{self.name}>"


_RECORD_CLASSES: dict[str, type[RecordStandIn]] = {}


def _record(module: str, name: str) -> type[RecordStandIn]:
    key = f"{module}.{name}"
    cls = _RECORD_CLASSES.get(key)
    if cls is None:
        cls = _FrozenType(name, (RecordStandIn,), {"global_name": key, "__module__": __name__})
        _RECORD_CLASSES[key] = cls
    return cls


# ---------------------------------------------------------------------------------------- builtins
def _length(x: Any, what: str) -> int:
    """Item count of a constructor argument (a ``range`` without materialising it)."""
    try:
        return len(x)
    except OverflowError:
        raise UnsafePickleError(f"pickle builds {what} from a range too long to count") from None
    except TypeError:
        raise UnsafePickleError(
            f"pickle builds {what} from a {type(x).__name__}, which is not allowed"
        ) from None


def _bytes_like(kind: type, *args: Any) -> Any:
    what = kind.__name__
    if args and isinstance(args[0], bool):
        n = int(args[0])
    elif args and isinstance(args[0], int):
        n = args[0]
        if n < 0:
            raise UnsafePickleError(f"pickle builds {what} of negative size")
    elif args and isinstance(args[0], str):
        n = 4 * len(args[0])
    elif args:
        n = _length(args[0], what)
    else:
        n = 0
    _budget().charge(n, what)
    return kind(*args)


def _container(kind: type, item_bytes: int = 8) -> Callable[..., Any]:
    def build(*args: Any, **kwargs: Any) -> Any:
        n = sum(_length(a, kind.__name__) for a in args[:1]) + len(kwargs)
        _budget().items(n, kind.__name__, item_bytes)
        return kind(*args, **kwargs)

    return build


def _range(*args: Any) -> range:
    if not all(isinstance(a, int) for a in args):
        raise UnsafePickleError("pickle builds a range of non-integers")
    r = range(*args)
    _budget().items(_length(r, "range"), "range", 0)
    return r


def _str(*args: Any) -> str:
    if args and not isinstance(args[0], (str, int, float, bool, bytes, bytearray, type(None))):
        raise UnsafePickleError(f"pickle builds a str from a {type(args[0]).__name__}, which is not allowed")
    if args and isinstance(args[0], (str, bytes, bytearray)):
        _budget().charge(4 * len(args[0]), "str")
    return str(*args)


def _scalar_of(kind: type) -> Callable[..., Any]:
    def build(*args: Any) -> Any:
        for a in args:
            if not isinstance(a, (str, bytes, bytearray, int, float, complex, type(None))):
                raise UnsafePickleError(f"pickle builds {kind.__name__} from a {type(a).__name__}")
        return kind(*args)

    return build


def _codecs_encode(text: str, encoding: str = "utf-8") -> bytes:
    """``_codecs.encode`` as protocol-2 pickles use it for bytes (text codecs only)."""
    if not isinstance(text, str) or not isinstance(encoding, str):
        raise UnsafePickleError("global _codecs.encode called with something other than (str, codec)")
    if encoding.lower().replace("_", "-") not in ("latin1", "latin-1", "utf-8", "utf8", "ascii"):
        raise UnsafePickleError(f"global _codecs.encode with codec {encoding[:40]!r} is not allowed")
    _budget().charge(4 * len(text), "bytes")
    return text.encode(encoding)


def _pure_path(kind: type) -> Callable[..., Any]:
    def build(*parts: Any) -> Any:
        if not all(isinstance(p, (str, pathlib.PurePath)) for p in parts):
            raise UnsafePickleError("pickle builds a path from something other than strings")
        return kind(*parts)

    return build


def _dill_load_type(name: Any) -> Any:
    if name == "PartialType":
        return _PARTIAL
    shown = repr(name[:40]) if isinstance(name, str) else type(name).__name__
    raise UnsafePickleError(f"global dill._dill._load_type({shown}) is not allowed")


_PARTIAL = _Constructor("functools.partial", PartialStandIn)


# ------------------------------------------------------------------------------------------- numpy
#: dtype strings ``numpy.dtype(obj, align, copy)`` may name: numeric, bool, bytes / str / void
#: (with a size), datetime / timedelta. No object (``O``) or variable-width string (``T``) dtypes.
_DTYPE_OBJ = re.compile(r"[<>|=]?(?:b1|\?|[iu][1248]|f(?:2|4|8|16)|c(?:8|16|32)|[USV]\d{0,9}|[Mm]8)")
_MAX_NDIM = 32
_MAX_DTYPE_NESTING = 8


class _DTypeStandIn:
    """A pickled ``numpy.dtype`` before it is checked: the constructor argument and the file's state.

    :meth:`resolve` builds the real dtype from a checked description (the file's raw state never
    reaches numpy). Arrays and scalars resolve it when they are built; a dtype stored as a value
    stays this stand-in (``.resolve()`` gives the dtype).
    """

    __slots__ = ("_resolved", "obj", "state")

    def __init__(self, obj: str) -> None:
        self.obj, self.state, self._resolved = obj, None, None

    def __setstate__(self, state: Any) -> None:
        self.state, self._resolved = state, None

    def resolve(self, depth: int = 0) -> np.dtype:
        if self._resolved is None:
            if depth > _MAX_DTYPE_NESTING:
                raise UnsafePickleError("pickle nests dtypes too deeply (or in a cycle)")
            dt = _build_dtype(self.obj, self.state, depth)
            if dt.hasobject or dt.kind == "O":
                raise UnsafePickleError("pickle builds an object dtype, which is not allowed")
            self._resolved = dt
        return self._resolved

    def __repr__(self) -> str:
        return f"<pickled dtype {self.obj!r}>"


def _as_dtype(value: Any, depth: int = 0) -> np.dtype:
    if isinstance(value, _DTypeStandIn):
        return value.resolve(depth + 1)
    raise UnsafePickleError(f"pickle gives a {type(value).__name__} where a numpy dtype belongs")


def _nonneg_int(value: Any, what: str, limit: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= limit:
        raise UnsafePickleError(f"pickle gives {what} that is not an integer in [0, {limit}]")
    return value


def _shape(value: Any, limit: int) -> tuple[int, ...]:
    if not isinstance(value, tuple) or len(value) > _MAX_NDIM:
        raise UnsafePickleError(
            f"pickle gives an array shape that is not a tuple of at most {_MAX_NDIM} ints"
        )
    return tuple(_nonneg_int(d, "an array dimension", limit) for d in value)


def _build_dtype(obj: str, state: Any, depth: int) -> np.dtype:
    limit = _budget().limits.max_object_bytes
    if state is None:
        return np.dtype(obj)
    if not isinstance(state, tuple) or len(state) not in (8, 9):
        raise UnsafePickleError("pickle gives a dtype state that is not numpy's 8- or 9-tuple")
    _ver, byteorder, subarray, names, fields, elsize, _align, _flags = state[:8]
    kind = obj.lstrip("<>|=")[:1]
    if names is not None:
        if kind != "V" or not isinstance(names, tuple) or not isinstance(fields, dict):
            raise UnsafePickleError("pickle gives a structured dtype without a void base, names and fields")
        itemsize = _nonneg_int(elsize, "a structured dtype's itemsize", limit)
        formats, offsets, titles = [], [], []
        for name in names:
            entry = fields.get(name) if isinstance(name, str) else None
            if not isinstance(entry, tuple) or len(entry) not in (2, 3):
                raise UnsafePickleError("pickle gives a structured dtype whose names and fields disagree")
            sub = _as_dtype(entry[0], depth)
            off = _nonneg_int(entry[1], "a field offset", limit)
            if off + sub.itemsize > itemsize:
                raise UnsafePickleError(
                    f"pickle gives field {name[:40]!r} at offset {off} with size "
                    f"{sub.itemsize}, outside the {itemsize}-byte item"
                )
            title = entry[2] if len(entry) == 3 else None
            if title is not None and not isinstance(title, str):
                raise UnsafePickleError("pickle gives a field title that is not a string")
            formats.append(sub)
            offsets.append(off)
            titles.append(title)
        spec: dict[str, Any] = {
            "names": list(names),
            "formats": formats,
            "offsets": offsets,
            "itemsize": itemsize,
        }
        if any(t is not None for t in titles):
            spec["titles"] = titles
        return np.dtype(spec)
    if subarray is not None:
        if not isinstance(subarray, tuple) or len(subarray) != 2:
            raise UnsafePickleError("pickle gives a sub-array dtype that is not (base, shape)")
        base = _as_dtype(subarray[0], depth)
        shape = _shape(subarray[1], limit)
        if base.itemsize * math.prod(shape) > limit:
            raise UnsafePickleError("pickle gives a sub-array dtype over the size limit")
        return np.dtype((base, shape))
    if kind in "USV":
        size = _nonneg_int(elsize, "a string dtype's itemsize", limit) if elsize != -1 else None
        if size is None:
            dt = np.dtype(obj)
        else:
            dt = np.dtype(f"{kind}{size // 4 if kind == 'U' else size}")
    elif kind in "Mm":
        meta = state[8] if len(state) == 9 else None
        if isinstance(meta, tuple) and len(meta) == 2 and isinstance(meta[1], tuple):
            meta = meta[1]
        if not (
            isinstance(meta, tuple)
            and len(meta) >= 2
            and isinstance(meta[0], bytes)
            and re.fullmatch(rb"[a-zA-Z]{1,8}", meta[0])
        ):
            raise UnsafePickleError("pickle gives a datetime dtype without a valid unit")
        num = _nonneg_int(meta[1], "a datetime unit multiple", 1 << 30)
        dt = np.dtype(f"{kind}8[{num}{meta[0].decode()}]")
    else:
        dt = np.dtype(obj)
    if byteorder in ("<", ">") and dt.byteorder != "|":
        dt = dt.newbyteorder(byteorder)
    elif byteorder not in ("<", ">", "|", "="):
        raise UnsafePickleError("pickle gives a dtype byte order that is not one of < > | =")
    return dt


def _dtype(obj: Any, align: Any = False, copy: Any = False) -> _DTypeStandIn:
    if not isinstance(obj, str) or not _DTYPE_OBJ.fullmatch(obj):
        shown = repr(obj[:20]) if isinstance(obj, str) else f"a {type(obj).__name__}"
        raise UnsafePickleError(
            f"pickle builds numpy.dtype({shown}); only numeric, bool, string, void "
            "and datetime dtypes are allowed (no object dtypes)"
        )
    return _DTypeStandIn(obj)


def _checked_data(dt: np.dtype, shape: tuple[int, ...], data: Any, what: str) -> None:
    if not isinstance(data, (bytes, bytearray, memoryview, pickle.PickleBuffer)):
        raise UnsafePickleError(
            f"pickle gives {what} data as a {type(data).__name__} (object arrays "
            "are not allowed); expected bytes"
        )
    budget = _budget()
    count = math.prod(shape)
    nbytes = count * dt.itemsize
    if count > budget.limits.max_object_bytes:
        raise UnsafePickleError(f"pickle builds {what} of {count} elements, over the limit")
    size = memoryview(data).nbytes
    if size != nbytes:
        raise UnsafePickleError(
            f"pickle gives {what} of shape {list(shape)[:8]} and itemsize {dt.itemsize} "
            f"with {size} data bytes; expected {nbytes}"
        )
    budget.charge(nbytes, what)


class _SafeArray(np.ndarray):
    """The array ``_reconstruct`` hands the unpickler: its ``__setstate__`` checks the state first."""

    def __setstate__(self, state: Any) -> None:
        if not isinstance(state, tuple) or len(state) not in (4, 5):
            raise UnsafePickleError("pickle gives an array state that is not numpy's 4- or 5-tuple")
        shape, dtype, fortran, data = state[-4:]
        limit = _budget().limits.max_object_bytes
        shp = _shape(shape, limit)
        dt = _as_dtype(dtype)
        _checked_data(dt, shp, data, "an array")
        np.ndarray.__setstate__(self, (1, shp, dt, bool(fortran), data))

    def __reduce__(self) -> Any:  # pickles as a plain ndarray
        return self.view(np.ndarray).__reduce__()


def _ndarray_global(*args: Any, **kwargs: Any) -> Any:
    raise UnsafePickleError(
        "pickle calls numpy.ndarray directly; it may only be named as the class of numpy's _reconstruct"
    )


_NDARRAY = _Constructor("numpy.ndarray", _ndarray_global)


def _reconstruct(cls: Any, shape: Any = None, typecode: Any = None) -> np.ndarray:
    if cls is not _NDARRAY:
        raise UnsafePickleError(
            f"pickle reconstructs an array of class {getattr(cls, 'qualname', type(cls).__name__)}; "
            "only numpy.ndarray is allowed"
        )
    return np.ndarray.__new__(_SafeArray, (0,), np.int8)


def _scalar(dtype: Any, data: Any = None) -> Any:
    dt = _as_dtype(dtype)
    if isinstance(data, str):
        data = data.encode("latin1")
    _checked_data(dt, (), data, "a numpy scalar")
    return np.frombuffer(bytes(data), dtype=dt, count=1)[0]


def _frombuffer(buf: Any, dtype: Any, shape: Any, order: Any = "C") -> np.ndarray:
    dt = _as_dtype(dtype)
    shp = _shape(shape, _budget().limits.max_object_bytes)
    if order not in ("C", "F"):
        raise UnsafePickleError("pickle gives an array order other than 'C' or 'F'")
    _checked_data(dt, shp, buf, "an array")
    return np.frombuffer(buf, dtype=dt).reshape(shp, order=order).view(_SafeArray)


def _numpy_entries() -> dict[tuple[str, str], Any]:
    out: dict[tuple[str, str], Any] = {
        ("numpy", "ndarray"): _NDARRAY,
        ("numpy", "dtype"): _Constructor("numpy.dtype", _dtype),
    }
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        out[(mod, "_reconstruct")] = _Constructor(f"{mod}._reconstruct", _reconstruct)
        out[(mod, "scalar")] = _Constructor(f"{mod}.scalar", _scalar)
    for mod in ("numpy.core.numeric", "numpy._core.numeric"):
        out[(mod, "_frombuffer")] = _Constructor(f"{mod}._frombuffer", _frombuffer)
    return out


def _default_allowed() -> dict[tuple[str, str], Any]:
    import builtins

    table = _numpy_entries()
    builders: dict[str, Callable[..., Any]] = {
        "set": _container(set),
        "frozenset": _container(frozenset),
        "list": _container(list),
        "tuple": _container(tuple),
        "dict": _container(dict, 64),
        "range": _range,
        "str": _str,
        "bytearray": lambda *a: _bytes_like(bytearray, *a),
        "bytes": lambda *a: _bytes_like(bytes, *a),
        "complex": _scalar_of(complex),
        "int": _scalar_of(int),
        "float": _scalar_of(float),
        "bool": _scalar_of(bool),
        "slice": _scalar_of(slice),
    }
    for name, build in builders.items():
        assert hasattr(builtins, name)
        table[("builtins", name)] = _Constructor(f"builtins.{name}", build)
    table[("_codecs", "encode")] = _Constructor("_codecs.encode", _codecs_encode)
    table[("collections", "OrderedDict")] = _Constructor(
        "collections.OrderedDict", _container(OrderedDict, 64)
    )
    table[("collections", "defaultdict")] = _Constructor("collections.defaultdict", DefaultDictStandIn)
    for name, cls in (
        ("PosixPath", pathlib.PurePosixPath),
        ("PurePosixPath", pathlib.PurePosixPath),
        ("WindowsPath", pathlib.PureWindowsPath),
        ("PureWindowsPath", pathlib.PureWindowsPath),
        ("Path", pathlib.PurePosixPath),
    ):
        table[("pathlib", name)] = _Constructor(f"pathlib.{name}", _pure_path(cls))
    table[("dill._dill", "_load_type")] = _Constructor("dill._dill._load_type", _dill_load_type)
    td = "trajdata.data_structures"
    for mod, name in (
        (f"{td}.scene_metadata", "Scene"),
        (f"{td}.scene_metadata", "SceneMetadata"),
        (f"{td}.scene", "Scene"),
        (f"{td}.scene", "SceneMetadata"),
        (f"{td}.environment", "EnvMetadata"),
        (f"{td}.scene_tag", "SceneTag"),
        (f"{td}.agent", "AgentMetadata"),
        (f"{td}.agent", "FixedExtent"),
        (f"{td}.agent", "VariableExtent"),
    ):
        table[(mod, name)] = _record(mod, name)
    table[(f"{td}.agent", "AgentType")] = _Constructor(f"{td}.agent.AgentType", TrajdataAgentType)
    for name in (
        "WaymoSceneRecord",
        "NuscSceneRecord",
        "LyftSceneRecord",
        "EUPedsRecord",
        "NuPlanSceneRecord",
        "Argoverse2Record",
        "InteractionRecord",
        "SDDPedsRecord",
    ):
        table[("trajdata.dataset_specific.scene_records", name)] = _record(
            "trajdata.dataset_specific.scene_records", name
        )
    table[("trajdata.dataset_specific.waymo.waymo_dataset", "const_lambda")] = GlobalRef(
        "trajdata.dataset_specific.waymo.waymo_dataset", "const_lambda"
    )
    return table


#: ``(module, name) -> object`` the unpickler resolves; everything else is refused. The values are
#: checked constructors (:class:`_Constructor`), frozen record classes and :class:`GlobalRef`\ s.
DEFAULT_ALLOWED: Mapping[tuple[str, str], Any] = _default_allowed()


class RestrictedUnpickler(pickle.Unpickler):
    """``pickle.Unpickler`` whose ``find_class`` only resolves the ``allowed`` table.

    Use it through :func:`restricted_load`, which also applies the size limits and the final checks
    of the loaded value (depth, expanded size, cycles).
    """

    def __init__(
        self,
        file: IO[bytes],
        *,
        path: str | None = None,
        allowed: Mapping[tuple[str, str], Any] | None = None,
    ) -> None:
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
                f"pickle names the global {module[:80]}.{name[:80]}, which the restricted unpickler refuses "
                f"(only numpy arrays, plain builtins and known metadata records are allowed)",
                path=self._path,
            ) from None

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError("pickle uses persistent ids, which are not allowed", path=self._path)


def _children(obj: Any) -> list[Any] | None:
    """The values ``obj`` holds (None for a leaf)."""
    if isinstance(obj, (list, tuple, set, frozenset)):
        return list(obj)
    if isinstance(obj, dict):
        return [*obj.keys(), *obj.values()]
    if isinstance(obj, RecordStandIn):
        return list(obj.__dict__.values())
    if isinstance(obj, PartialStandIn):
        return [obj.func, obj.args, obj.keywords]
    return None


def _weight(obj: Any) -> int:
    if isinstance(obj, (str, bytes, bytearray)):
        return len(obj) // 8 + 1
    if isinstance(obj, np.ndarray):
        return max(1, obj.size)
    if isinstance(obj, range):
        return max(1, len(obj))
    return 1


def _plain_arrays(obj: Any) -> None:
    """Swap the checked arrays in ``obj``'s mutable slots for plain ``ndarray`` views."""
    if isinstance(obj, list):
        for i, v in enumerate(obj):
            if type(v) is _SafeArray:
                obj[i] = v.view(np.ndarray)
    elif isinstance(obj, dict):
        for k, v in obj.items():
            if type(v) is _SafeArray:
                obj[k] = v.view(np.ndarray)
    elif isinstance(obj, (RecordStandIn, PartialStandIn)):
        for k, v in obj.__dict__.items():
            if type(v) is _SafeArray:
                obj.__dict__[k] = v.view(np.ndarray)


_SCALAR_TYPES = frozenset(
    {int, float, bool, complex, type(None), np.float64, np.float32, np.int64, np.int32, np.bool_}
)
_CONTAINER_TYPES = frozenset({list, tuple, dict, set, frozenset, OrderedDict, DefaultDictStandIn})


def _check_value(root: Any, limits: PickleLimits) -> Any:
    """Refuse a loaded value that nests too deeply, expands past the limit or holds a cycle;
    swap checked arrays for plain ones. Iterative (no recursion), linear in the distinct objects."""
    if type(root) is _SafeArray:
        return root.view(np.ndarray)
    if _children(root) is None:
        return root
    max_depth, max_size = limits.max_depth, limits.max_expanded_items
    scalars, containers = _SCALAR_TYPES, _CONTAINER_TYPES
    done: dict[int, tuple[int, int]] = {}  # id -> (height, expanded size)
    on_path: set[int] = {id(root)}
    # frame: [obj, children, next index, height, size]
    stack: list[list[Any]] = [[root, _children(root), 0, 1, 1]]
    while stack:
        frame = stack[-1]
        kids, i, height, size = frame[1], frame[2], frame[3], frame[4]
        n = len(kids)
        descend = None
        while i < n:
            child = kids[i]
            i += 1
            t = type(child)
            if t in scalars:
                size += 1
                continue
            if t is str or t is bytes:
                size += len(child) // 8 + 1
                continue
            cid = id(child)
            if cid in done:
                h, s = done[cid]
                height = max(height, h + 1)
                size += s
            elif (t is tuple or t is list) and scalars.issuperset(map(type, child)):
                size += len(child) + 1  # a flat row of numbers: no need to walk it
                height = max(height, 2)
            elif t in containers or isinstance(
                child, (RecordStandIn, PartialStandIn, list, tuple, dict, set, frozenset)
            ):
                if cid in on_path:
                    raise UnsafePickleError("pickle holds a reference cycle, which plain data does not")
                descend = child
                break
            else:
                size += _weight(child)
            if size > max_size:
                break
        frame[2], frame[3], frame[4] = i, height, size
        if size > max_size:
            raise UnsafePickleError(
                f"pickle's value expands to more than {max_size} items "
                "(shared references counted each time); refused as a memory bomb"
            )
        if descend is not None:
            if len(stack) >= max_depth:
                raise UnsafePickleError(f"pickle nests containers deeper than {max_depth} levels")
            on_path.add(id(descend))
            stack.append([descend, _children(descend), 0, 1, 1])
            continue
        obj = frame[0]
        stack.pop()
        on_path.discard(id(obj))
        _plain_arrays(obj)
        done[id(obj)] = (height, size)
        if stack:
            parent = stack[-1]
            parent[3] = max(parent[3], height + 1)
            parent[4] += size
    return root


def _short(err: BaseException) -> str:
    text = str(err)
    return text if len(text) <= 200 else text[:200] + "..."


def restricted_load(
    source: str | os.PathLike[str] | bytes | bytearray | memoryview | IO[bytes],
    *,
    path: str | os.PathLike[str] | None = None,
    allowed: Mapping[tuple[str, str], Any] | None = None,
    limits: PickleLimits = DEFAULT_LIMITS,
) -> Any:
    """Unpickle ``source`` (a path, the bytes, or a binary file) through the allow-list.

    Args:
        source: a file path, the pickle bytes, or an open binary file.
        path: the file name used in error messages (default: ``source`` when it is a path).
        allowed: the ``(module, name) -> object`` table to resolve (default :data:`DEFAULT_ALLOWED`).
        limits: the size limits (default :data:`DEFAULT_LIMITS`).

    Raises:
        UnsafePickleError: the pickle names a global outside ``allowed``, builds an object dtype, an
            out-of-bounds field, state on a class, or data over ``limits`` (nothing is called).
        FormatError: the file is unreadable, truncated or not a pickle.
    """
    where: str | None = None if path is None else os.fspath(path)
    if isinstance(source, (str, os.PathLike)):
        where = os.fspath(path if path is not None else source)
        try:
            with open(source, "rb") as handle:
                data = handle.read(limits.max_file_bytes + 1)
        except OSError as err:
            raise FormatError(f"cannot read pickle: {err.strerror or err}", path=where) from None
    elif isinstance(source, (bytes, bytearray, memoryview)):
        data = bytes(source[: limits.max_file_bytes + 1])
    else:
        data = source.read(limits.max_file_bytes + 1)
    if len(data) > limits.max_file_bytes:
        raise UnsafePickleError(f"pickle is larger than {limits.max_file_bytes} bytes", path=where)
    token = _BUDGET.set(_Budget(limits))
    try:
        value = RestrictedUnpickler(io.BytesIO(data), path=where, allowed=allowed).load()
        return _check_value(value, limits)
    except ProsimError as err:
        raise err.with_context(path=where) from None
    except RecursionError:
        raise FormatError("not a valid pickle: nested too deeply", path=where) from None
    except MemoryError:
        raise UnsafePickleError("pickle needs more memory than is available; refused", path=where) from None
    except EOFError as err:
        raise FormatError(f"truncated pickle: {_short(err) or 'ran out of input'}", path=where) from None
    except Exception as err:  # noqa: BLE001 - any failure while parsing untrusted bytes is a format error
        raise FormatError(f"not a valid pickle: {type(err).__name__}: {_short(err)}", path=where) from None
    finally:
        _BUDGET.reset(token)
