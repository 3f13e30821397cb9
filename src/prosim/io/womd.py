"""WOMD ``Scenario`` protos in TFRecord files (the official Waymo Open Motion Dataset format).

Files: ``*.tfrecord`` or sharded ``*.tfrecord-00000-of-00150``, one serialised
``waymo.open_dataset.Scenario`` per record. Opening a file indexes its record headers only
(:class:`prosim.io.tfrecord.TFRecordFile`); :meth:`WomdScenarioReader.load` reads and converts one
record; :meth:`WomdScenarioReader.scenario_id` reads a record's id without decoding tracks or map.

Conversion to the scene model (:func:`scenario_to_scene`):

* agents: one per ``Track`` in source order; id = ``str(track.id)``; ``TYPE_UNSET`` -> ``OTHER``; per
  step box centre (x, y, z), heading, (vx, vy), (length, width, height), ``valid``;
* timing: ``current_index = current_time_index``, ``sdc_index = sdc_track_index``,
  ``tracks_to_predict`` = their ``track_index``, ``objects_of_interest`` = the agent indices of the
  listed track ids, ``dt`` = the mean step of ``timestamps_seconds`` rounded to 1 ms (WOMD timestamps
  jitter by tens of microseconds around 10 Hz);
* map: every ``MapFeature`` with its source id: lanes (``LaneType``; ``speed_limit_mph`` converted to
  m/s, NaN where absent or 0; entry/exit lanes -> ENTRY/EXIT edges; left/right neighbours ->
  LEFT_NEIGHBOR/RIGHT_NEIGHBOR edges), road lines (``RoadLineType``), road edges (``RoadEdgeType``),
  crosswalks / speed bumps / driveways (polygons, a repeated closing point dropped), stop signs (the
  position as one point, plus STOP_CONTROLS edges to the lanes they control). Edges to ids that are
  not in the map are dropped (WOMD maps are cropped);
* signals: ``dynamic_map_states`` -> ``[L, T]`` WOMD lane states (lanes in order of first
  appearance, UNKNOWN where a step does not list the lane) and each lane's stop point.

Everything is in the WOMD global frame translated to the SDC at ``current_index``
(``frame.name == "womd_global"``).

Speed: the record is decoded with a wire-compatible view of the schema
(:data:`prosim.io.womd_proto.ScenarioWire`) that exposes every ``ObjectState`` and ``MapPoint`` as raw
bytes; records in the two layouts WOMD writes (all ten fields, or ``center_z`` + ``valid=false``) are
decoded in bulk with numpy, any other layout falls back to the protobuf parser record by record.

Errors: a payload that is not a Scenario, inconsistent lengths (states vs ``timestamps_seconds``,
``dynamic_map_states``), out-of-range indices or enums, duplicate ids, and non-finite coordinates each
raise a one-line :class:`prosim.errors.FormatError` naming the file, the record and the field. Map
features with no (or an unknown) ``feature_data`` kind are skipped and listed in ``Scene.incomplete``.
"""

from __future__ import annotations

import logging
import math
import os
import re
from collections.abc import Callable, Sequence
from itertools import chain
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf.message import DecodeError

from prosim.errors import FormatError, ProsimError
from prosim.io import womd_proto
from prosim.io._common import TFRecordSceneReader, drop_closing_point, first_appearance
from prosim.io.registry import register
from prosim.io.tfrecord import read_first_record
from prosim.scene import MapBuilder, Scene, SceneSource, make_scene
from prosim.scene.types import AgentType, MapFeatureKind, MapRelation, SignalState

__all__ = ["FRAME_NAME", "MPH_TO_MPS", "WomdScenarioReader", "is_tfrecord_name", "scenario_to_scene"]

log = logging.getLogger(__name__)

MPH_TO_MPS = 0.44704
FRAME_NAME = "womd_global"
#: Largest accepted |coordinate| in metres; beyond it a value is corrupt (and float32 would overflow).
MAX_COORDINATE = 1e8
_TFRECORD_NAME = re.compile(r"\.tfrecords?(-\d+-of-\d+)?$")

#: WOMD Track.ObjectType -> AgentType (TYPE_UNSET is read as OTHER).
_OBJECT_TYPE = np.array(
    [AgentType.OTHER, AgentType.VEHICLE, AgentType.PEDESTRIAN, AgentType.CYCLIST, AgentType.OTHER],
    dtype=np.int8,
)
_MAX_LANE_TYPE, _MAX_LINE_TYPE, _MAX_EDGE_TYPE = 3, 8, 2
_MAX_SIGNAL_STATE = int(max(SignalState))

# --- bulk decoding of fixed-size submessages -------------------------------------------------------
# ObjectState and MapPoint hold only fixed64 / fixed32 numbers and a bool, so a serialised record's
# layout (which fields, in which order) fixes every byte offset. Records are grouped by length; the
# layout of one record per group is read from its tag bytes, and every record of the group whose tag
# bytes sit at the same offsets has exactly that layout (parsing is deterministic from byte 0), so the
# group decodes with one numpy structured view. Records with any other structure (unknown or repeated
# fields, multi-byte varints) go through the protobuf parser one by one.
_WIRE_SIZE = {1: 8, 5: 4, 0: 1}  # fixed64, fixed32, one-byte varint (a bool)
_NP_FORMAT = {"double": "<f8", "float": "<f4", "bool": "u1"}


class _FixedMessage:
    """A message of fixed-size scalar fields: ``{field number: (name, wire type, numpy format)}``."""

    def __init__(self, cls: Any, fields: Sequence[tuple[str, int, str]]) -> None:
        self.cls = cls
        self.names = [name for name, _, _ in fields]
        self.fields = {
            num: (name, {"double": 1, "float": 5, "bool": 0}[kind], _NP_FORMAT[kind])
            for name, num, kind in fields
        }
        self._layouts: dict[bytes, tuple[np.dtype, np.ndarray, np.ndarray, np.ndarray]] = {}

    def layout(self, blob: bytes) -> tuple[np.dtype, np.ndarray, np.ndarray, np.ndarray] | None:
        """``(dtype, tag offsets, tag bytes, varint offsets)`` of ``blob``'s structure, or None."""
        pos, seen = 0, set()
        names, formats, offsets, tag_pos, tags, varints = [], [], [], [], [], []
        while pos < len(blob):
            tag = blob[pos]
            spec = self.fields.get(tag >> 3)
            if tag >= 0x80 or spec is None or spec[1] != (tag & 7) or (tag >> 3) in seen:
                return None
            seen.add(tag >> 3)
            name, wire, fmt = spec
            size = _WIRE_SIZE[wire]
            if pos + 1 + size > len(blob) or (wire == 0 and blob[pos + 1] >= 0x80):
                return None
            tag_pos.append(pos)
            tags.append(tag)
            if wire == 0:
                varints.append(pos + 1)
            names.append(name)
            formats.append(fmt)
            offsets.append(pos + 1)
            pos += 1 + size
        key = bytes(tags) + bytes(tag_pos)
        cached = self._layouts.get(key)
        if cached is None:
            if len(self._layouts) >= 64:  # corrupt inputs can show many layouts: keep the cache small
                self._layouts.clear()
            dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": len(blob)})
            cached = (
                dtype,
                np.array(tag_pos, np.int64),
                np.array(tags, np.uint8),
                np.array(varints, np.int64),
            )
            self._layouts[key] = cached
        return cached

    def decode(
        self, blobs: Sequence[bytes], where: Any, label: Callable[[int], tuple[str, str]]
    ) -> dict[str, np.ndarray]:
        """Decode serialised messages -> ``{name: [n] float64}`` (absent fields are 0, as in proto2).

        ``label(i)`` names message ``i`` for errors: ``(description, field path)``.
        """
        n = len(blobs)
        out = {name: np.zeros(n, np.float64) for name in self.names}
        if n == 0:
            return out
        lengths = np.fromiter(map(len, blobs), dtype=np.int64, count=n)
        slow: list[int] = []
        distinct = np.unique(lengths).tolist()
        for length in distinct:
            if length == 0:
                continue  # an empty message: every field default
            if len(distinct) == 1:
                group, picked = np.arange(n), blobs
            else:
                group = np.flatnonzero(lengths == length)
                picked = [blobs[i] for i in group.tolist()]
            block = np.frombuffer(b"".join(picked), dtype=np.uint8).reshape(group.size, length)
            todo = np.arange(group.size)
            for _ in range(8):  # at most a few layouts per length; the rest go the slow way
                if todo.size == 0:
                    break
                lay = self.layout(picked[int(todo[0])])
                if lay is None:
                    slow.append(int(group[todo[0]]))
                    todo = todo[1:]
                    continue
                dtype, tag_pos, tags, varints = lay
                rows = block[todo]
                ok = (rows[:, tag_pos] == tags).all(axis=1)
                if varints.size:
                    ok &= (rows[:, varints] < 0x80).all(axis=1)
                rec = (rows if ok.all() else np.ascontiguousarray(rows[ok])).view(dtype).reshape(-1)
                idx = group[todo[ok]]
                for name in dtype.names:
                    out[name][idx] = rec[name]
                todo = todo[~ok]
            slow.extend(group[todo].tolist())
        for i in slow:
            try:
                msg = self.cls.FromString(blobs[i])
            except DecodeError as err:
                what, field = label(i)
                raise where(
                    f"{what}: {self.cls.DESCRIPTOR.name} does not decode ({_why(err)})", field
                ) from None
            for name in self.names:
                out[name][i] = getattr(msg, name)
        return out


_STATE = _FixedMessage(
    womd_proto.ObjectState,
    (
        ("center_x", 2, "double"),
        ("center_y", 3, "double"),
        ("center_z", 4, "double"),
        ("length", 5, "float"),
        ("width", 6, "float"),
        ("height", 7, "float"),
        ("heading", 8, "float"),
        ("velocity_x", 9, "float"),
        ("velocity_y", 10, "float"),
        ("valid", 11, "bool"),
    ),
)
_POINT = _FixedMessage(womd_proto.MapPoint, (("x", 1, "double"), ("y", 2, "double"), ("z", 3, "double")))


def _decode_points(blobs: Sequence[bytes], where: Any, label: Callable[[int], tuple[str, str]]) -> np.ndarray:
    """Decode serialised MapPoints -> ``[n, 3]`` float64."""
    p = _POINT.decode(blobs, where, label)
    return np.stack([p["x"], p["y"], p["z"]], axis=-1)


def _why(err: Exception) -> str:
    """A protobuf decode error in the public message names (the wire views mirror them)."""
    return (
        str(err).replace(f"{womd_proto.WIRE_PACKAGE}.", f"{womd_proto.WOMD_PACKAGE}.")
        or "corrupt wire format"
    )


# --- conversion -----------------------------------------------------------------------------------
class _Where:
    """Builds FormatErrors located at one file / record."""

    def __init__(self, path: str | os.PathLike[str] | None, record: int | None) -> None:
        self.path, self.record = path, record

    def __call__(self, message: str, field: str | None = None) -> FormatError:
        return FormatError(message, path=self.path, record=self.record, field=field)


_POLYGON_KINDS = {
    "crosswalk": MapFeatureKind.CROSSWALK,
    "speed_bump": MapFeatureKind.SPEED_BUMP,
    "driveway": MapFeatureKind.DRIVEWAY,
}


def _first_bad(mask: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(mask)[0])


def _tracks(wire: Any, num_steps: int, where: _Where) -> dict[str, Any]:
    tracks = wire.tracks
    a = len(tracks)
    ids = np.fromiter((t.id for t in tracks), dtype=np.int64, count=a)
    raw_types = np.fromiter((t.object_type for t in tracks), dtype=np.int64, count=a)
    counts = np.fromiter((len(t.states) for t in tracks), dtype=np.int64, count=a)
    bad = np.flatnonzero(counts != num_steps)
    if bad.size:
        i = int(bad[0])
        raise where(
            f"track {i} (id {ids[i]}) has {counts[i]} states, expected {num_steps} "
            f"(one per timestamps_seconds entry)",
            f"tracks[{i}].states",
        )
    bad = np.flatnonzero((raw_types < 0) | (raw_types > 4))
    if bad.size:
        i = int(bad[0])
        raise where(
            f"track {i} (id {ids[i]}) has object_type {raw_types[i]}, expected 0..4",
            f"tracks[{i}].object_type",
        )
    uniq, first = np.unique(ids, return_index=True)
    if uniq.size != a:
        dup = int(np.setdiff1d(np.arange(a), first)[0])
        raise where(
            f"duplicate track id {ids[dup]} (track {dup}); track ids must be unique", f"tracks[{dup}].id"
        )
    st = _STATE.decode(
        list(chain.from_iterable(t.states for t in tracks)),
        where,
        lambda i: (
            f"track {i // num_steps} (id {ids[i // num_steps]}) step {i % num_steps}",
            f"tracks[{i // num_steps}].states[{i % num_steps}]",
        ),
    )
    shape = (a, num_steps)
    valid = st["valid"].reshape(shape) != 0
    position = np.stack([st["center_x"], st["center_y"], st["center_z"]], axis=-1).reshape(a, num_steps, 3)
    velocity = np.stack([st["velocity_x"], st["velocity_y"]], axis=-1).reshape(a, num_steps, 2)
    size = np.stack([st["length"], st["width"], st["height"]], axis=-1).reshape(a, num_steps, 3)
    heading = st["heading"].reshape(shape)
    for name, arr in (("center", position), ("heading", heading), ("velocity", velocity), ("size", size)):
        finite = np.isfinite(arr) if arr.ndim == 2 else np.isfinite(arr).all(axis=-1)
        bad_mask = valid & ~finite
        if bad_mask.any():
            i, t = _first_bad(bad_mask)
            raise where(
                f"track {i} (id {ids[i]}) step {t}: non-finite {name} "
                f"{np.asarray(arr[i, t]).tolist()}; expected finite numbers at valid steps",
                f"tracks[{i}].states[{t}]",
            )
    bad_mask = valid & (np.abs(position) > MAX_COORDINATE).any(axis=-1)
    if bad_mask.any():
        i, t = _first_bad(bad_mask)
        raise where(
            f"track {i} (id {ids[i]}) step {t}: center {position[i, t].tolist()} is out of range "
            f"(|coordinate| > {MAX_COORDINATE:g} m)",
            f"tracks[{i}].states[{t}]",
        )
    bad_mask = valid & (size < 0).any(axis=-1)
    if bad_mask.any():
        i, t = _first_bad(bad_mask)
        raise where(
            f"track {i} (id {ids[i]}) step {t}: negative box size {size[i, t].tolist()}",
            f"tracks[{i}].states[{t}]",
        )
    return {
        "ids": ids,
        "types": _OBJECT_TYPE[raw_types],
        "position": position,
        "heading": heading,
        "velocity": velocity,
        "size": size,
        "valid": valid,
    }


def _map(wire: Any, where: _Where) -> tuple[MapBuilder, list[str]]:
    builder = MapBuilder()
    incomplete: list[str] = []
    entries: list[tuple[int, MapFeatureKind, int, float, int]] = []  # (id, kind, subtype, speed, #points)
    blobs: list[bytes] = []
    edges: list[tuple[int, int, MapRelation]] = []
    polygons: list[bool] = []
    skipped = 0
    for j, feat in enumerate(wire.map_features):
        kind = feat.WhichOneof("feature_data")
        fid = int(feat.id)
        if kind is None:
            skipped += 1
            continue
        sub = getattr(feat, kind)
        if kind == "lane":
            if not 0 <= sub.type <= _MAX_LANE_TYPE:
                raise where(
                    f"map feature {j} (id {fid}): lane type {sub.type}, expected 0..3",
                    f"map_features[{j}].lane.type",
                )
            mph = sub.speed_limit_mph
            speed = mph * MPH_TO_MPS if sub.HasField("speed_limit_mph") and mph > 0 else float("nan")
            if math.isinf(speed):
                raise where(
                    f"map feature {j} (id {fid}): speed limit {mph} mph is not finite",
                    f"map_features[{j}].lane.speed_limit_mph",
                )
            entries.append((fid, MapFeatureKind.LANE, int(sub.type), speed, len(sub.polyline)))
            blobs.extend(sub.polyline)
            edges.extend((fid, int(e), MapRelation.ENTRY) for e in sub.entry_lanes)
            edges.extend((fid, int(e), MapRelation.EXIT) for e in sub.exit_lanes)
            edges.extend((fid, int(nb.feature_id), MapRelation.LEFT_NEIGHBOR) for nb in sub.left_neighbors)
            edges.extend((fid, int(nb.feature_id), MapRelation.RIGHT_NEIGHBOR) for nb in sub.right_neighbors)
            polygons.append(False)
        elif kind in ("road_line", "road_edge"):
            top = _MAX_LINE_TYPE if kind == "road_line" else _MAX_EDGE_TYPE
            if not 0 <= sub.type <= top:
                raise where(
                    f"map feature {j} (id {fid}): {kind} type {sub.type}, expected 0..{top}",
                    f"map_features[{j}].{kind}.type",
                )
            k = MapFeatureKind.ROAD_LINE if kind == "road_line" else MapFeatureKind.ROAD_EDGE
            entries.append((fid, k, int(sub.type), float("nan"), len(sub.polyline)))
            blobs.extend(sub.polyline)
            polygons.append(False)
        elif kind == "stop_sign":
            if not sub.HasField("position"):
                raise where(
                    f"map feature {j} (id {fid}): stop sign without a position",
                    f"map_features[{j}].stop_sign.position",
                )
            entries.append((fid, MapFeatureKind.STOP_SIGN, 0, float("nan"), 1))
            blobs.append(sub.position)
            edges.extend((fid, int(lane), MapRelation.STOP_CONTROLS) for lane in sub.lane)
            polygons.append(False)
        else:
            entries.append((fid, _POLYGON_KINDS[kind], 0, float("nan"), len(sub.polygon)))
            blobs.extend(sub.polygon)
            polygons.append(True)
    if skipped:
        incomplete.append(f"skipped {skipped} map feature(s) with no or an unknown feature_data kind")
    ids = [e[0] for e in entries]
    if len(set(ids)) != len(ids):
        seen: set[int] = set()
        dup = next(i for i in ids if i in seen or seen.add(i))  # type: ignore[func-returns-value]
        raise where(f"duplicate map feature id {dup}; map feature ids must be unique", "map_features.id")
    point_offsets = np.cumsum([e[4] for e in entries])

    def point_label(i: int) -> tuple[str, str]:
        f = int(np.searchsorted(point_offsets, i, side="right"))
        return (
            f"map feature id {entries[f][0]} point {i - (point_offsets[f - 1] if f else 0)}",
            "map_features",
        )

    points = _decode_points(blobs, where, point_label)
    offsets = np.zeros(len(entries) + 1, np.int64)
    np.cumsum([e[4] for e in entries], out=offsets[1:])
    bad = ~(np.isfinite(points) & (np.abs(points) <= MAX_COORDINATE)).all(axis=1)
    if bad.any():
        f = int(np.searchsorted(offsets, int(np.flatnonzero(bad)[0]), side="right") - 1)
        raise where(
            f"map feature id {entries[f][0]}: non-finite or out-of-range point "
            f"{points[np.flatnonzero(bad)[0]].tolist()}; expected finite coordinates within "
            f"{MAX_COORDINATE:g} m",
            "map_features",
        )
    for f, (fid, kind, subtype, speed, _) in enumerate(entries):
        pts = points[offsets[f] : offsets[f + 1]]
        if polygons[f]:
            pts = drop_closing_point(pts)
        builder.add(fid, kind, pts, subtype=subtype, speed_limit=speed)
    for src, dst, rel in edges:
        builder.connect(src, dst, rel)
    return builder, incomplete


def _signals(wire: Any, num_steps: int, where: _Where) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    dyn = wire.dynamic_map_states
    if len(dyn) == 0:
        return None
    if len(dyn) != num_steps:
        raise where(
            f"{len(dyn)} dynamic_map_states, expected {num_steps} (one per timestamps_seconds entry)",
            "dynamic_map_states",
        )
    flat = [ls for step in dyn for ls in step.lane_states]
    if not flat:
        return None
    n = len(flat)
    step_of = np.repeat(
        np.arange(num_steps), np.fromiter((len(s.lane_states) for s in dyn), np.int64, num_steps)
    )
    lanes = np.fromiter((ls.lane for ls in flat), np.int64, n)
    state = np.fromiter((ls.state for ls in flat), np.int64, n)
    has_stop = np.fromiter((ls.HasField("stop_point") for ls in flat), bool, n)
    bad = np.flatnonzero((state < 0) | (state > _MAX_SIGNAL_STATE))
    if bad.size:
        i = int(bad[0])
        raise where(
            f"step {step_of[i]}: lane {lanes[i]} has signal state {state[i]}, expected 0..8",
            f"dynamic_map_states[{step_of[i]}].lane_states",
        )
    lane_ids, _, row = first_appearance(lanes)  # lanes in order of first appearance
    states = np.zeros((lane_ids.size, num_steps), np.int8)
    states[row, step_of] = state
    stops = np.zeros((lane_ids.size, 3), np.float64)
    with_stop = np.flatnonzero(has_stop)
    if with_stop.size:
        rows, pick = np.unique(row[with_stop], return_index=True)  # each lane's first stop point
        blobs = [flat[i].stop_point for i in with_stop[pick].tolist()]
        stops[rows] = _decode_points(
            blobs, where, lambda i: (f"lane {lane_ids[rows[i]]} stop point", "dynamic_map_states.stop_point")
        )
    ok = (np.isfinite(stops) & (np.abs(stops) <= MAX_COORDINATE)).all(axis=1)
    if not ok.all():
        r = int(np.flatnonzero(~ok)[0])
        raise where(
            f"lane {lane_ids[r]}: non-finite or out-of-range signal stop point {stops[r].tolist()}",
            "dynamic_map_states.stop_point",
        )
    return lane_ids, states, stops


def _dt(timestamps: np.ndarray, where: _Where) -> float:
    if timestamps.size < 2:
        return 0.1
    steps = np.diff(timestamps)
    if not (np.isfinite(timestamps).all() and (steps > 0).all()):
        i = int(np.flatnonzero(~(np.isfinite(steps) & (steps > 0)))[0])
        raise where(
            f"timestamps_seconds must increase; step {i + 1} goes from {timestamps[i]} to "
            f"{timestamps[i + 1]}",
            "timestamps_seconds",
        )
    dt = round(float(timestamps[-1] - timestamps[0]) / (timestamps.size - 1), 3)
    return dt if dt > 0 else float(np.mean(steps))


def scenario_to_scene(
    payload: bytes,
    *,
    path: str | os.PathLike[str] | None = None,
    record: int | None = None,
    format_name: str = "womd",
) -> Scene:
    """Convert one serialised WOMD ``Scenario`` to a :class:`Scene` (see the module docstring).

    Args:
        payload: the serialised ``waymo.open_dataset.Scenario``.
        path, record: where it came from (for :class:`SceneSource` and error messages).

    Raises:
        FormatError: not a Scenario, inconsistent lengths, bad indices / enums, non-finite values.
    """
    where = _Where(path, record)
    try:
        wire = womd_proto.ScenarioWire.FromString(payload)
    except DecodeError as err:
        raise where(f"payload is not a WOMD Scenario protobuf ({_why(err)})") from None
    timestamps = np.asarray(wire.timestamps_seconds, dtype=np.float64)
    num_tracks = len(wire.tracks)
    if num_tracks == 0 or timestamps.size == 0:
        missing = "tracks" if num_tracks == 0 else "timestamps_seconds"
        raise where(f"payload is not a WOMD Scenario: it has no {missing}", missing)
    t = int(timestamps.size)
    current = int(wire.current_time_index)
    if not 0 <= current < t:
        raise where(f"current_time_index {current} outside [0, {t})", "current_time_index")
    sdc = int(wire.sdc_track_index)
    if not 0 <= sdc < num_tracks:
        raise where(f"sdc_track_index {sdc} outside [0, {num_tracks})", "sdc_track_index")
    dt = _dt(timestamps, where)
    tr = _tracks(wire, t, where)
    predict = [int(p.track_index) for p in wire.tracks_to_predict]
    bad = [k for k in predict if not 0 <= k < num_tracks]
    if bad:
        raise where(f"track_index {bad[0]} outside [0, {num_tracks})", "tracks_to_predict")
    index_of = {int(i): k for k, i in enumerate(tr["ids"].tolist())}
    interest = []
    for oid in wire.objects_of_interest:
        if int(oid) not in index_of:
            raise where(f"object id {int(oid)} is not a track id", "objects_of_interest")
        interest.append(index_of[int(oid)])
    builder, incomplete = _map(wire, where)
    signals = _signals(wire, t, where)
    lane_ids, states, stops = signals if signals is not None else (None, None, None)
    scene = make_scene(
        scenario_id=wire.scenario_id if wire.HasField("scenario_id") else None,
        agent_ids=[str(i) for i in tr["ids"].tolist()],
        agent_types=tr["types"],
        position=tr["position"],
        heading=tr["heading"],
        velocity=tr["velocity"],
        size=tr["size"],
        valid=tr["valid"],
        current_index=current,
        sdc_index=sdc,
        source=SceneSource(format_name, str(path) if path is not None else "<bytes>", record),
        frame_name=FRAME_NAME,
        map_builder=builder,
        signal_lane_ids=lane_ids,
        signal_states=states,
        signal_stop_points=stops,
        tracks_to_predict=predict,
        objects_of_interest=interest,
        dt=dt,
        incomplete=incomplete,
    )
    if builder.dropped_references:
        log.debug(
            "%s record %s: %d map edge(s) reference features outside the map",
            path,
            record,
            builder.dropped_references,
        )
    return scene


# --- detection and the reader ----------------------------------------------------------------------
def is_tfrecord_name(path: Path) -> bool:
    """``x.tfrecord``, ``x.tfrecords`` or a shard such as ``x.tfrecord-00000-of-00150``."""
    return bool(_TFRECORD_NAME.search(path.name))


def _looks_like_scenario(payload: bytes) -> bool:
    try:
        wire = womd_proto.ScenarioWire.FromString(payload)
    except DecodeError:
        return False
    return len(wire.tracks) > 0 and len(wire.timestamps_seconds) > 0


@register
class WomdScenarioReader(TFRecordSceneReader):
    """WOMD Scenario TFRecords: random access by record index (see the module docstring).

    Detection: a file named like a TFRecord (``.tfrecord``, ``.tfrecords``, ``-00000-of-00150``
    shards) unless its first record is a WOMD tf.Example (then :mod:`prosim.io.womd_example` claims
    it), so that a broken or non-Scenario file gets a precise error from :meth:`load` rather than
    "unknown format"; or any other file whose first record is a valid TFRecord holding a Scenario.
    """

    name = "womd"
    suffixes = (".tfrecord", ".tfrecords")
    priority = 40

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self._ids: dict[int, str | None] = {}

    @classmethod
    def detect(cls, path: Path) -> bool:
        path = Path(path)
        if not path.is_file():
            return False
        if is_tfrecord_name(path):
            try:
                first = read_first_record(path)
            except ProsimError:
                return True  # broken framing: claim it so that opening reports where
            return first is None or not womd_proto.is_womd_example(first)
        try:
            first = read_first_record(path, max_bytes=256 << 20)
        except ProsimError:
            return False
        return first is not None and _looks_like_scenario(first)

    def proto(self, index: int) -> Any:
        """Record ``index`` as a full ``waymo.open_dataset.Scenario`` message (every field)."""
        return womd_proto.parse_scenario(self.payload(index), self.path, index)

    def scenario_id(self, index: int) -> str | None:
        """The scenario id of record ``index``, read without decoding tracks or map."""
        if index not in self._ids:
            try:
                header = womd_proto.ScenarioHeader.FromString(self.payload(index))
            except DecodeError as err:
                raise FormatError(
                    f"payload is not a WOMD Scenario protobuf ({_why(err)})", path=self.path, record=index
                ) from None
            self._ids[index] = header.scenario_id if header.HasField("scenario_id") else None
        return self._ids[index]

    def load(self, index: int) -> Scene:
        """Record ``index`` as a :class:`Scene` (raises :class:`FormatError` naming the record)."""
        return scenario_to_scene(self.payload(index), path=self.path, record=index, format_name=self.name)
