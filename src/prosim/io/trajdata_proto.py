"""trajdata's ``VectorizedMap`` protobuf schema, built at runtime from descriptors.

No ``protoc`` step and no trajdata dependency: the message classes are generated from a
``FileDescriptorProto`` assembled here, field for field compatible with the public
``NVlabs/trajdata`` ``src/trajdata/proto/vectorized_map.proto`` (package ``trajdata``):

* ``VectorizedMap``: ``name`` (1), ``elements`` (2, repeated ``MapElement``), ``max_pt`` (3),
  ``min_pt`` (4), ``shifted_origin`` (5).
* ``MapElement``: ``id`` (1, bytes) and the oneof ``element_data``: ``road_lane`` (2),
  ``road_area`` (3), ``ped_crosswalk`` (4), ``ped_walkway`` (5).
* ``Point``: ``x``, ``y``, ``z`` (doubles, metres).
* ``Polyline``: ``dx_mm``, ``dy_mm``, ``dz_mm`` (repeated sint32, millimetre deltas; the first
  entry is the first point's offset from ``shifted_origin``), ``h_rad`` (repeated double).
* ``RoadLane``: ``center`` (1), ``left_boundary`` (2), ``right_boundary`` (3), ``entry_lanes`` (4),
  ``exit_lanes`` (5), ``adjacent_lanes_left`` (6), ``adjacent_lanes_right`` (7) (ids as bytes).
* ``RoadArea``: ``exterior_polygon`` (1), ``interior_holes`` (2). ``PedCrosswalk`` /
  ``PedWalkway``: ``polygon`` (1).

Use :data:`VectorizedMap` (a generated message class) and :func:`decode_polyline`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

_PACKAGE = "trajdata"
_FILE = "prosim_trajdata_vectorized_map.proto"

_F = descriptor_pb2.FieldDescriptorProto
_OPT, _REP = _F.LABEL_OPTIONAL, _F.LABEL_REPEATED


def _msg(
    fdp: descriptor_pb2.FileDescriptorProto,
    name: str,
    fields: list[tuple[str, int, int, int, str | None]],
    oneof: dict[str, str] | None = None,
    proto3_optional: tuple[str, ...] = (),
) -> None:
    """Add message ``name`` with ``fields`` = (name, number, type, label, message type or None)."""
    msg = fdp.message_type.add(name=name)
    oneofs: dict[str, int] = {}
    for oname in dict.fromkeys((oneof or {}).values()):
        oneofs[oname] = len(msg.oneof_decl)
        msg.oneof_decl.add(name=oname)
    for fname, number, ftype, label, type_name in fields:
        field = msg.field.add(name=fname, number=number, type=ftype, label=label)
        if type_name:
            field.type_name = f".{_PACKAGE}.{type_name}"
        if oneof and fname in oneof:
            field.oneof_index = oneofs[oneof[fname]]
        if fname in proto3_optional:  # proto3 `optional`: a synthetic one-field oneof
            field.proto3_optional = True
            field.oneof_index = len(msg.oneof_decl)
            msg.oneof_decl.add(name=f"_{fname}")


def _build() -> dict[str, Any]:
    fdp = descriptor_pb2.FileDescriptorProto(name=_FILE, package=_PACKAGE, syntax="proto3")
    msg_t, dbl, s32, byt, st = _F.TYPE_MESSAGE, _F.TYPE_DOUBLE, _F.TYPE_SINT32, _F.TYPE_BYTES, _F.TYPE_STRING
    _msg(
        fdp,
        "VectorizedMap",
        [
            ("name", 1, st, _OPT, None),
            ("elements", 2, msg_t, _REP, "MapElement"),
            ("max_pt", 3, msg_t, _OPT, "Point"),
            ("min_pt", 4, msg_t, _OPT, "Point"),
            ("shifted_origin", 5, msg_t, _OPT, "Point"),
        ],
    )
    data = "element_data"
    _msg(
        fdp,
        "MapElement",
        [
            ("id", 1, byt, _OPT, None),
            ("road_lane", 2, msg_t, _OPT, "RoadLane"),
            ("road_area", 3, msg_t, _OPT, "RoadArea"),
            ("ped_crosswalk", 4, msg_t, _OPT, "PedCrosswalk"),
            ("ped_walkway", 5, msg_t, _OPT, "PedWalkway"),
        ],
        oneof={"road_lane": data, "road_area": data, "ped_crosswalk": data, "ped_walkway": data},
    )
    _msg(fdp, "Point", [("x", 1, dbl, _OPT, None), ("y", 2, dbl, _OPT, None), ("z", 3, dbl, _OPT, None)])
    _msg(
        fdp,
        "Polyline",
        [
            ("dx_mm", 1, s32, _REP, None),
            ("dy_mm", 2, s32, _REP, None),
            ("dz_mm", 3, s32, _REP, None),
            ("h_rad", 4, dbl, _REP, None),
        ],
    )
    _msg(
        fdp,
        "RoadLane",
        [
            ("center", 1, msg_t, _OPT, "Polyline"),
            ("left_boundary", 2, msg_t, _OPT, "Polyline"),
            ("right_boundary", 3, msg_t, _OPT, "Polyline"),
            ("entry_lanes", 4, byt, _REP, None),
            ("exit_lanes", 5, byt, _REP, None),
            ("adjacent_lanes_left", 6, byt, _REP, None),
            ("adjacent_lanes_right", 7, byt, _REP, None),
        ],
        proto3_optional=("left_boundary", "right_boundary"),
    )
    _msg(
        fdp,
        "RoadArea",
        [("exterior_polygon", 1, msg_t, _OPT, "Polyline"), ("interior_holes", 2, msg_t, _REP, "Polyline")],
    )
    _msg(fdp, "PedCrosswalk", [("polygon", 1, msg_t, _OPT, "Polyline")])
    _msg(fdp, "PedWalkway", [("polygon", 1, msg_t, _OPT, "Polyline")])
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    names = [
        "VectorizedMap",
        "MapElement",
        "Point",
        "Polyline",
        "RoadLane",
        "RoadArea",
        "PedCrosswalk",
        "PedWalkway",
    ]
    return {n: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"{_PACKAGE}.{n}")) for n in names}


_CLASSES = _build()
VectorizedMap: Any = _CLASSES["VectorizedMap"]
MapElement: Any = _CLASSES["MapElement"]
Polyline: Any = _CLASSES["Polyline"]
RoadLane: Any = _CLASSES["RoadLane"]


def decode_polyline_mm(polyline: Any) -> np.ndarray:
    """``[n, 3]`` int64 point offsets in millimetres from the map's ``shifted_origin``.

    ``dx_mm``/``dy_mm``/``dz_mm`` are deltas (the first from the origin), so this is their cumulative
    sum; a missing ``dz_mm`` means z = 0. Raises ``ValueError`` if the lengths disagree.
    """
    dx, dy, dz = polyline.dx_mm, polyline.dy_mm, polyline.dz_mm
    n = len(dx)
    if len(dy) != n:
        raise ValueError(f"polyline has {n} dx_mm but {len(dy)} dy_mm values")
    if len(dz) == n:
        deltas = np.array((dx, dy, dz), dtype=np.int64)
    elif len(dz) == 0:
        deltas = np.zeros((3, n), np.int64)
        deltas[:2] = np.array((dx, dy), dtype=np.int64)
    else:
        raise ValueError(f"polyline has {n} dx_mm but {len(dz)} dz_mm values")
    return np.cumsum(deltas, axis=1).T


def decode_polyline(polyline: Any, origin: np.ndarray) -> np.ndarray:
    """``[n, 3]`` float64 points (metres, the map's world frame) of a ``Polyline``:
    ``origin`` (the map's ``shifted_origin``) plus the cumulative millimetre deltas."""
    return decode_polyline_mm(polyline) * 1e-3 + np.asarray(origin, dtype=np.float64).reshape(1, 3)
