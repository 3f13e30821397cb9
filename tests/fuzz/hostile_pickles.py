"""Hostile pickles for the restricted unpickler: the audit's cases of issue 13 and more.

:func:`hostile_pickles` returns ``{case name: pickle bytes}``. Every case must give a
:class:`prosim.errors.ProsimError` from :func:`prosim.io.safe_pickle.restricted_load` (or load as
harmless plain data, for the cases in :data:`HARMLESS`), without a signal and within bounded memory.
Generating the bytes runs nothing hostile: the objects below only describe what to write.
"""

from __future__ import annotations

import pickle
import struct

import numpy as np

#: Cases that may load (as inert plain data) instead of raising; they must still not crash.
HARMLESS = frozenset({"dtype_flags_claim_objects", "huge_reconstruct_shape", "nested_dtype_cycle"})
#: Cases that are merely broken (any project error will do); all others must be refused as unsafe.
MALFORMED = frozenset(
    {
        "truncated",
        "empty",
        "garbage",
        "stack_underflow",
        "huge_frame",
        "binbytes8_huge",
        "long_int_text",
        "extension_code",
        "newobj_on_dtype",
        "newobj_on_ndarray",
        "scalar_short_data",
    }
)


class _Reduce:
    """An object that pickles as ``func(*args)`` (+ ``state`` via BUILD)."""

    def __init__(self, func: object, args: tuple, state: object = None) -> None:
        self.func, self.args, self.state = func, args, state

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (self.func, self.args) if self.state is None else (self.func, self.args, self.state)


def _reconstruct() -> object:
    return np.ndarray.__reduce__(np.zeros(1))[0]  # numpy._core.multiarray._reconstruct


def _array(dtype: object, shape: tuple, data: bytes) -> _Reduce:
    """An array pickled the way numpy does, with an arbitrary dtype / data."""
    return _Reduce(_reconstruct(), (np.ndarray, (0,), b"b"), (1, shape, dtype, False, data))


def _dtype(obj: str, state: tuple) -> _Reduce:
    return _Reduce(np.dtype, (obj, False, True), state)


def _scenarionet(position: object) -> dict:
    """A ScenarioNet ScenarioDescription whose one track position is ``position``."""
    return {
        "id": "x",
        "version": "v",
        "length": 1,
        "map_features": {},
        "dynamic_map_states": {},
        "metadata": {"sdc_id": "a", "dataset": "waymo", "scenario_id": "x"},
        "tracks": {
            "a": {
                "type": "VEHICLE",
                "state": {
                    "position": position,
                    "heading": np.zeros(1),
                    "velocity": np.zeros((1, 2)),
                    "valid": np.ones(1),
                    "length": np.ones(1),
                    "width": np.ones(1),
                    "height": np.ones(1),
                },
            }
        },
    }


def _build_on_global(module: str, name: str, attr: str) -> bytes:
    """GLOBAL module.name, then BUILD with slot state {attr: None}: sets the attribute on the global."""
    key = attr.encode()
    return (
        b"\x80\x02c"
        + module.encode()
        + b"\n"
        + name.encode()
        + b"\n"
        + b"N}X"
        + struct.pack("<I", len(key))
        + key
        + b"Ns\x86b."
    )


def _nested_lists(depth: int) -> bytes:
    return b"\x80\x02" + b"]" * depth + b"a" * (depth - 1) + b"."


def hostile_pickles() -> dict[str, bytes]:
    """The hostile cases, by name."""
    dumps = pickle.dumps
    cases: dict[str, bytes] = {}
    # 1. memory corruption: object arrays from raw bytes, fields outside the item
    pointer = struct.pack("<Q", 0x4141414141)
    cases["ndarray_object_dtype_from_bytes"] = dumps(
        _scenarionet(_Reduce(np.ndarray, ((1,), np.dtype("O"), pointer))), protocol=2
    )
    cases["reconstruct_object_dtype_raw"] = dumps(
        _scenarionet(_array(_dtype("O8", (3, "|", None, None, None, -1, -1, 63)), (1,), pointer)), protocol=2
    )
    plain = dumps(np.zeros(1, np.int64), protocol=2)
    cases["patched_int_array_to_object"] = plain.replace(b"i8", b"O8", 1).replace(b"\x00" * 8, pointer, 1)
    cases["field_offset_past_item"] = dumps(
        _array(
            _dtype("V8", (3, "|", None, ("a",), {"a": (np.dtype("f8"), 1 << 20)}, 8, 1, 16)), (1,), b"\0" * 8
        )
    )
    cases["field_negative_offset"] = dumps(
        _array(_dtype("V8", (3, "|", None, ("a",), {"a": (np.dtype("f8"), -64)}, 8, 1, 16)), (1,), b"\0" * 8)
    )
    cases["object_field_in_struct"] = dumps(
        _array(_dtype("V8", (3, "|", None, ("a",), {"a": (np.dtype("O"), 0)}, 8, 1, 63)), (1,), pointer)
    )
    cases["object_subarray"] = dumps(
        _array(_dtype("V16", (3, "|", (np.dtype("O"), (2,)), None, None, 16, 8, 63)), (1,), pointer * 2)
    )
    cases["dtype_flags_claim_objects"] = dumps(
        _array(_dtype("V8", (3, "|", None, None, None, 8, 1, 63)), (1,), pointer)
    )
    cases["itemsize_lies_about_data"] = dumps(
        _array(_dtype("V8", (3, "|", None, None, None, 1 << 30, 1, 0)), (1,), pointer)
    )
    cases["object_array_list_state"] = dumps(np.array([1, "a", None], dtype=object), protocol=2)
    cases["frombuffer_object_dtype"] = dumps(
        _Reduce(np.ndarray.__reduce_ex__(np.zeros(1), 5)[0], (pointer, np.dtype("O"), (1,), "C")), protocol=5
    )
    cases["scalar_object_dtype"] = dumps(
        _Reduce(np.float64(1).__reduce__()[0], (np.dtype("O"), pointer)), protocol=2
    )
    cases["scalar_short_data"] = dumps(
        _Reduce(np.float64(1).__reduce__()[0], (np.dtype("f8"), b"\0")), protocol=2
    )
    cases["string_dtype_T"] = dumps(_Reduce(np.dtype, ("T", False, True)), protocol=2)
    cases["nested_dtype_cycle"] = b"".join(
        [
            b"\x80\x02cnumpy\ndtype\nq\x00X\x03\x00\x00\x00V16\x89\x88\x87Rq\x01",
            b"(K\x03X\x01\x00\x00\x00|N(X\x01\x00\x00\x00atq\x02}X\x01\x00\x00\x00ah\x01K\x00\x86sK\x10K\x01K\x10tb.",
        ]
    )
    # 2. state on classes and shared globals (process-wide changes)
    cases["build_on_purepath_class"] = _build_on_global("pathlib", "PurePosixPath", "__fspath__")
    cases["build_on_path_class"] = _build_on_global("pathlib", "Path", "joinpath")
    cases["build_on_record_class"] = _build_on_global(
        "trajdata.data_structures.agent", "AgentMetadata", "global_name"
    )
    cases["build_on_const_lambda"] = _build_on_global(
        "trajdata.dataset_specific.waymo.waymo_dataset", "const_lambda", "name"
    )
    cases["build_on_numpy_dtype_global"] = _build_on_global("numpy", "dtype", "__repr__")
    cases["build_on_reconstruct_global"] = _build_on_global(
        "numpy._core.multiarray", "_reconstruct", "__defaults__"
    )
    cases["record_dunder_state"] = (
        b"\x80\x02ctrajdata.data_structures.agent\nAgentMetadata\n)\x81}X\x09\x00\x00\x00__class__Ns b."
    ).replace(b" ", b"")
    # 3. memory bombs
    cases["bytearray_3gb"] = dumps(_Reduce(bytearray, (3_000_000_000,)), protocol=2)
    cases["bytes_3gb"] = dumps(_Reduce(bytes, (3_000_000_000,)), protocol=3)
    cases["list_of_range"] = dumps(_Reduce(list, (range(300_000_000),)), protocol=2)
    cases["set_of_range"] = dumps(_Reduce(frozenset, (range(300_000_000),)), protocol=2)
    cases["range_as_track_state"] = dumps(_scenarionet(range(300_000_000)), protocol=2)
    cases["range_overflow"] = dumps(range(10**30), protocol=2)
    cases["huge_reconstruct_shape"] = dumps(
        _Reduce(_reconstruct(), (np.ndarray, (1 << 40,), b"b")), protocol=2
    )
    cases["huge_array_shape_little_data"] = dumps(_array(np.dtype("f8"), (1 << 40,), b"\0" * 8), protocol=2)
    cases["zero_itemsize_huge_count"] = dumps(_array(np.dtype("V0"), (1 << 40,), b""), protocol=2)
    row = [0.0] * 1000
    nest: object = row
    for _ in range(4):
        nest = [nest] * 1000
    cases["shared_reference_bomb"] = dumps(_scenarionet(nest), protocol=4)
    copies = b"cbuiltins\nbytearray\nh\x01\x85Ra" * 300  # 300 copies of one 4 MB bytearray
    cases["copy_budget_bomb"] = (
        b"\x80\x02]q\x00cbuiltins\nbytearray\nJ"
        + struct.pack("<i", 4_000_000)
        + b"\x85Rq\x01a"
        + copies
        + b"."
    )
    cases["deep_nesting"] = _nested_lists(200_000)
    cyc: list = []
    cyc.append(cyc)
    cases["reference_cycle"] = dumps(cyc, protocol=2)
    # 4. code execution and odd opcodes
    cases["os_system"] = b"cos\nsystem\n(Vtrue\ntR."
    cases["builtins_eval"] = b"cbuiltins\neval\n(V1+1\ntR."
    cases["inst_subprocess"] = b"(isubprocess\ncall\nVls\n."
    cases["getattr_chain"] = b"cbuiltins\ngetattr\n(cbuiltins\nobject\nV__subclasses__\ntR."
    cases["newobj_on_dtype"] = b"\x80\x02cnumpy\ndtype\nX\x01\x00\x00\x00O\x85\x81."
    cases["newobj_on_ndarray"] = b"\x80\x02cnumpy\nndarray\nJ\x00\x00\x00\x40\x85\x85\x81."
    cases["persistent_id"] = b"\x80\x02P1\n."
    cases["extension_code"] = b"\x80\x02\x82\x01."
    cases["dill_code_type"] = b"cdill._dill\n_load_type\n(VCodeType\ntR."
    cases["codecs_rot13"] = b"c_codecs\nencode\n(Vabc\nVrot13\ntR."
    cases["long_int_text"] = b"I" + b"9" * 5000 + b"\n."
    cases["truncated"] = plain[: len(plain) // 2]
    cases["empty"] = b""
    cases["garbage"] = b"\x80\x05\xff\xfe\xfd"
    cases["stack_underflow"] = b"\x80\x02a."
    cases["huge_frame"] = b"\x80\x04\x95" + struct.pack("<Q", 1 << 62) + b"N."
    cases["binbytes8_huge"] = b"\x80\x04\x8e" + struct.pack("<Q", 1 << 62) + b"."
    return cases
