"""WOMD tf.Example motion records (``tf_example/*.tfrecord-*``), read without TensorFlow.

Each TFRecord record is a serialised ``tensorflow.Example`` with the fixed-size features of the WOMD
motion tutorial (``A`` = 128 agent slots, 10 past + 1 current + 80 future steps, 20000 roadgraph
samples, 16 traffic-light slots):

* ``state/id``, ``state/type`` (float), ``state/is_sdc``, ``state/tracks_to_predict``,
  ``state/objects_of_interest``: ``[A]``;
* ``state/{past,current,future}/{x,y,z,bbox_yaw,velocity_x,velocity_y,length,width,height,valid,
  timestamp_micros}``: ``[A, 10|1|80]``, concatenated to ``T = 91`` steps (``current_index`` = 10);
* ``roadgraph_samples/{xyz [N,3], dir [N,3], type [N], id [N], valid [N]}``;
* ``traffic_light_state/{past,current,future}/{id,state,valid,x,y,z}``: ``[10|1|80, K]`` (a slot's
  lane changes from step to step, so states are regrouped by lane id), plus ``timestamp_micros``;
* ``scenario/id`` (bytes).

Conversion: agent slots with ``state/id >= 0`` become agents (id = the integer id as a string, the
WOMD type with 0 read as OTHER); the SDC is the ``is_sdc`` slot; ``dt`` comes from the per-step
timestamps (rounded to 1 ms). Valid roadgraph samples are grouped by ``(id, type)`` (in order of first
appearance, points in sample order) into polylines, mapped by type code: 0-3 lane centres
(undefined / freeway / surface street / bike), 5-13 road lines (``RoadLineType`` = code - 5), 14-16
road edges (unknown / boundary / median), 17 stop sign (its first sample is the point), 18 crosswalk,
19 speed bump, 20 driveway (polygons, a repeated closing point dropped). The format has no lane
connectivity and no speed limits (NaN). Polylines of other codes are skipped and listed in
``Scene.incomplete``. Traffic lights become ``[L, T]`` WOMD lane states with each lane's first
observed stop point.

Errors (missing features, wrong value counts, out-of-range enums, no SDC, non-finite values) raise a
one-line :class:`prosim.errors.FormatError` naming the file, the record and the feature.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from prosim.errors import FormatError, ProsimError
from prosim.io import womd_proto
from prosim.io._common import TFRecordSceneReader, drop_closing_point, first_appearance
from prosim.io.registry import register
from prosim.io.tfrecord import read_first_record
from prosim.io.womd import FRAME_NAME, MAX_COORDINATE, is_tfrecord_name
from prosim.io.womd_proto import WOMD_EXAMPLE_MARKER_KEYS, is_womd_example
from prosim.scene import MapBuilder, Scene, SceneSource, make_scene
from prosim.scene.types import AgentType, MapFeatureKind, SignalState

__all__ = ["ROADGRAPH_TYPES", "WomdExampleReader", "example_to_scene", "is_womd_example"]

_AGENT_TYPE = np.array(
    [AgentType.OTHER, AgentType.VEHICLE, AgentType.PEDESTRIAN, AgentType.CYCLIST, AgentType.OTHER],
    dtype=np.int8,
)
_PERIODS = ("past", "current", "future")
_STATE_KEYS = ("x", "y", "z", "bbox_yaw", "velocity_x", "velocity_y", "length", "width", "height", "valid")

#: roadgraph_samples/type code -> (kind, subtype).
ROADGRAPH_TYPES: dict[int, tuple[MapFeatureKind, int]] = {
    0: (MapFeatureKind.LANE, 0),
    1: (MapFeatureKind.LANE, 1),
    2: (MapFeatureKind.LANE, 2),
    3: (MapFeatureKind.LANE, 3),
    **{code: (MapFeatureKind.ROAD_LINE, code - 5) for code in range(5, 14)},
    14: (MapFeatureKind.ROAD_EDGE, 0),
    15: (MapFeatureKind.ROAD_EDGE, 1),
    16: (MapFeatureKind.ROAD_EDGE, 2),
    17: (MapFeatureKind.STOP_SIGN, 0),
    18: (MapFeatureKind.CROSSWALK, 0),
    19: (MapFeatureKind.SPEED_BUMP, 0),
    20: (MapFeatureKind.DRIVEWAY, 0),
}
_POLYGONS = (MapFeatureKind.CROSSWALK, MapFeatureKind.SPEED_BUMP, MapFeatureKind.DRIVEWAY)
_MARKER_KEYS = WOMD_EXAMPLE_MARKER_KEYS


class _Features:
    """Typed access to one Example's features with located errors."""

    def __init__(self, example: Any, path: str | os.PathLike[str] | None, record: int | None) -> None:
        self.map = example.features.feature
        self.path, self.record = path, record

    def error(self, message: str, key: str | None = None) -> FormatError:
        return FormatError(message, path=self.path, record=self.record, field=key)

    def has(self, key: str) -> bool:
        return key in self.map

    def get(self, key: str, kind: str, count: int | None = None) -> np.ndarray:
        if key not in self.map:
            raise self.error("missing feature; expected a WOMD tf.Example motion record", key)
        feature = self.map[key]
        have = feature.WhichOneof("kind")
        if have != kind:
            raise self.error(f"feature is {have or 'empty'}, expected {kind}", key)
        dtype = np.float64 if kind == "float_list" else np.int64
        values = np.array(getattr(feature, kind).value, dtype=dtype)
        if count is not None and values.size != count:
            raise self.error(f"feature has {values.size} values, expected {count}", key)
        return values


def _steps(
    feats: _Features, prefix: str, key: str, kind: str, rows: int, steps: dict[str, int], slot_major: bool
) -> np.ndarray:
    """Concatenate ``{prefix}/{past,current,future}/{key}`` along time -> ``[rows, T]``."""
    parts = []
    for period in _PERIODS:
        arr = feats.get(f"{prefix}/{period}/{key}", kind, rows * steps[period])
        parts.append(arr.reshape(rows, steps[period]) if slot_major else arr.reshape(steps[period], rows).T)
    return np.concatenate(parts, axis=1)


def _step_counts(feats: _Features, prefix: str, key: str, rows: int) -> dict[str, int]:
    steps = {}
    for period in _PERIODS:
        name = f"{prefix}/{period}/{key}"
        n = feats.get(name, "float_list").size
        if rows == 0 or n % rows:
            raise feats.error(f"feature has {n} values, not a multiple of {rows} slots", name)
        steps[period] = n // rows
    if steps["current"] != 1:
        raise feats.error(
            f"expected 1 current step per slot, got {steps['current']}", f"{prefix}/current/{key}"
        )
    return steps


def _dt(feats: _Features, micros: np.ndarray, valid: np.ndarray) -> float:
    """Seconds per step from ``[A, T]`` timestamps in microseconds at valid steps."""
    t = micros.shape[1]
    observed = np.where(valid, micros, -1).max(axis=0)  # [T] a step's timestamp from any valid agent
    have = np.flatnonzero(observed >= 0)
    if have.size < 2:
        return 0.1
    span = (observed[have[-1]] - observed[have[0]]) / 1e6 / (have[-1] - have[0])
    dt = round(float(span), 3)
    if not (np.isfinite(dt) and dt > 0):
        raise feats.error(f"timestamps do not increase over {t} steps", "state/*/timestamp_micros")
    return dt


def _signals(feats: _Features, steps: dict[str, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    prefix = "traffic_light_state"
    if not feats.has(f"{prefix}/current/state"):
        return None
    k = feats.get(f"{prefix}/current/state", "int64_list").size
    if k == 0:
        return None
    for period in _PERIODS:
        name = f"{prefix}/{period}/state"
        n = feats.get(name, "int64_list").size
        if n != steps[period] * k:
            raise feats.error(f"feature has {n} values, expected {steps[period]} steps x {k} slots", name)
    ids = _steps(feats, prefix, "id", "int64_list", k, steps, slot_major=False)  # [K, T]
    state = _steps(feats, prefix, "state", "int64_list", k, steps, slot_major=False)
    valid = _steps(feats, prefix, "valid", "int64_list", k, steps, slot_major=False) > 0
    xyz = np.stack([_steps(feats, prefix, c, "float_list", k, steps, slot_major=False) for c in "xyz"], -1)
    valid &= ids >= 0
    if not valid.any():
        return None
    bad = valid & ((state < 0) | (state > int(max(SignalState))))
    if bad.any():
        s, t = (int(i) for i in np.argwhere(bad)[0])
        raise feats.error(
            f"slot {s} step {t}: signal state {state[s, t]}, expected 0..8", f"{prefix}/*/state"
        )
    # time-major order of observations, so "first appearance" and "first stop point" follow time
    tt, ss = np.nonzero(valid.T)
    lane = ids[ss, tt]
    lanes, first, row = first_appearance(lane)  # lanes in order of first appearance
    states = np.zeros((lanes.size, valid.shape[1]), np.int8)
    states[row, tt] = state[ss, tt]
    stops = xyz[ss[first], tt[first]]
    if not (np.isfinite(stops) & (np.abs(stops) <= MAX_COORDINATE)).all():
        raise feats.error("non-finite or out-of-range traffic-light stop point", f"{prefix}/*/x")
    return lanes, states, stops


def _roadgraph(feats: _Features) -> tuple[MapBuilder, list[str]]:
    xyz = feats.get("roadgraph_samples/xyz", "float_list")
    if xyz.size % 3:
        raise feats.error(f"feature has {xyz.size} values, not a multiple of 3", "roadgraph_samples/xyz")
    n = xyz.size // 3
    xyz = xyz.reshape(n, 3)
    rid = feats.get("roadgraph_samples/id", "int64_list", n)
    rtype = feats.get("roadgraph_samples/type", "int64_list", n)
    rvalid = feats.get("roadgraph_samples/valid", "int64_list", n) > 0
    builder = MapBuilder()
    incomplete: list[str] = []
    sel = np.flatnonzero(rvalid)
    if sel.size == 0:
        return builder, incomplete
    bad = sel[~(np.isfinite(xyz[sel]) & (np.abs(xyz[sel]) <= MAX_COORDINATE)).all(axis=1)]
    if bad.size:
        raise feats.error(
            f"sample {int(bad[0])} (id {int(rid[bad[0]])}): non-finite or out-of-range point "
            f"{xyz[bad[0]].tolist()}",
            "roadgraph_samples/xyz",
        )
    key = np.stack([rid[sel], rtype[sel]], axis=1)
    _, first, group = first_appearance(key)  # [S] polyline number, by first appearance
    order = np.argsort(group, kind="stable")  # samples grouped, sample order kept inside a group
    counts = np.bincount(group, minlength=first.size)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    pts = xyz[sel[order]]
    heads = sel[first]  # first sample of each polyline, in polyline order
    unknown: dict[int, int] = {}
    used_ids: set[int] = set()
    for g in range(first.size):
        fid, code = int(rid[heads[g]]), int(rtype[heads[g]])
        spec = ROADGRAPH_TYPES.get(code)
        if spec is None:
            unknown[code] = unknown.get(code, 0) + 1
            continue
        kind, subtype = spec
        poly = pts[offsets[g] : offsets[g + 1]]
        if kind == MapFeatureKind.STOP_SIGN:
            poly = poly[:1]
        elif kind in _POLYGONS:
            poly = drop_closing_point(poly)
        if fid in used_ids:
            raise feats.error(
                f"roadgraph id {fid} has samples of two type codes; expected one per id",
                "roadgraph_samples/type",
            )
        used_ids.add(fid)
        builder.add(fid, kind, poly, subtype=subtype)
    if unknown:
        incomplete.append(
            "skipped roadgraph polylines of unknown type code(s) "
            + ", ".join(f"{c} (x{k})" for c, k in sorted(unknown.items()))
        )
    return builder, incomplete


def _scenario_id(features: Any) -> str | None:
    """``scenario/id`` of an Example's feature map (first value, UTF-8), or None where absent."""
    if "scenario/id" not in features or not features["scenario/id"].bytes_list.value:
        return None
    return features["scenario/id"].bytes_list.value[0].decode("utf-8", errors="replace")


def example_to_scene(
    payload: bytes,
    *,
    path: str | os.PathLike[str] | None = None,
    record: int | None = None,
    format_name: str = "womd_example",
) -> Scene:
    """Convert one serialised WOMD motion ``tf.Example`` to a :class:`Scene` (see the module docstring).

    Raises:
        FormatError: not a WOMD tf.Example, missing or mis-sized features, bad values.
    """
    example = womd_proto.parse_example(payload, path, record)
    feats = _Features(example, path, record)
    if not all(feats.has(k) for k in _MARKER_KEYS):
        missing = next(k for k in _MARKER_KEYS if not feats.has(k))
        raise feats.error("payload is not a WOMD tf.Example motion record (missing feature)", missing)
    slot_ids = feats.get("state/id", "float_list")
    a = slot_ids.size
    if a == 0:
        raise feats.error("no agent slots", "state/id")
    types = feats.get("state/type", "float_list", a)
    is_sdc = feats.get("state/is_sdc", "int64_list", a) > 0
    predict = (
        feats.get("state/tracks_to_predict", "int64_list", a) > 0
        if feats.has("state/tracks_to_predict")
        else np.zeros(a, bool)
    )
    interest = (
        feats.get("state/objects_of_interest", "int64_list", a) > 0
        if feats.has("state/objects_of_interest")
        else np.zeros(a, bool)
    )
    steps = _step_counts(feats, "state", "x", a)
    cols = {}
    for key in _STATE_KEYS:
        kind = "int64_list" if key == "valid" else "float_list"
        cols[key] = _steps(feats, "state", key, kind, a, steps, slot_major=True)
    micros = _steps(feats, "state", "timestamp_micros", "int64_list", a, steps, slot_major=True)

    keep = np.flatnonzero(slot_ids >= 0)
    if keep.size == 0:
        raise feats.error("no agent slot has an id >= 0", "state/id")
    if not np.array_equal(slot_ids[keep], np.round(slot_ids[keep])):
        raise feats.error("agent ids must be integers", "state/id")
    sdc_slots = np.flatnonzero(is_sdc[keep])
    if sdc_slots.size != 1:
        raise feats.error(f"{sdc_slots.size} agents marked is_sdc, expected exactly 1", "state/is_sdc")
    raw_types = types[keep]
    if not np.isin(raw_types, np.arange(5)).all():
        bad = raw_types[~np.isin(raw_types, np.arange(5))][0]
        raise feats.error(f"agent type {bad}, expected 0..4", "state/type")
    valid = cols["valid"][keep] > 0
    position = np.stack([cols["x"][keep], cols["y"][keep], cols["z"][keep]], axis=-1)
    velocity = np.stack([cols["velocity_x"][keep], cols["velocity_y"][keep]], axis=-1)
    size = np.stack([cols["length"][keep], cols["width"][keep], cols["height"][keep]], axis=-1)
    heading = cols["bbox_yaw"][keep]
    ids = slot_ids[keep].astype(np.int64)
    for name, arr in (
        ("x/y/z", position),
        ("bbox_yaw", heading),
        ("velocity", velocity),
        ("length/width/height", size),
    ):
        finite = np.isfinite(arr) if arr.ndim == 2 else np.isfinite(arr).all(axis=-1)
        bad_mask = valid & ~finite
        if bad_mask.any():
            i, t = (int(v) for v in np.argwhere(bad_mask)[0])
            raise feats.error(
                f"agent id {ids[i]} step {t}: non-finite {name}; expected finite numbers at valid steps",
                f"state/*/{name}",
            )
    far = valid & (np.abs(position) > MAX_COORDINATE).any(axis=-1)
    if far.any():
        i, t = (int(v) for v in np.argwhere(far)[0])
        raise feats.error(
            f"agent id {ids[i]} step {t}: position {position[i, t].tolist()} out of range "
            f"(|coordinate| > {MAX_COORDINATE:g} m)",
            "state/*/x",
        )
    if (valid & (size < 0).any(axis=-1)).any():
        i, t = (int(v) for v in np.argwhere(valid & (size < 0).any(axis=-1))[0])
        raise feats.error(
            f"agent id {ids[i]} step {t}: negative box size {size[i, t].tolist()}", "state/*/length"
        )
    if len(set(ids.tolist())) != ids.size:
        raise feats.error("duplicate agent ids", "state/id")
    dt = _dt(feats, micros[keep], valid)
    builder, incomplete = _roadgraph(feats)
    signals = _signals(feats, steps)
    lane_ids, states, stops = signals if signals is not None else (None, None, None)
    return make_scene(
        scenario_id=_scenario_id(feats.map),
        agent_ids=[str(i) for i in ids.tolist()],
        agent_types=_AGENT_TYPE[raw_types.astype(np.int64)],
        position=position,
        heading=heading,
        velocity=velocity,
        size=size,
        valid=valid,
        current_index=steps["past"],
        sdc_index=int(sdc_slots[0]),
        source=SceneSource(format_name, str(path) if path is not None else "<bytes>", record),
        frame_name=FRAME_NAME,
        map_builder=builder,
        signal_lane_ids=lane_ids,
        signal_states=states,
        signal_stop_points=stops,
        tracks_to_predict=np.flatnonzero(predict[keep]).tolist(),
        objects_of_interest=np.flatnonzero(interest[keep]).tolist(),
        dt=dt,
        incomplete=incomplete,
    )


@register
class WomdExampleReader(TFRecordSceneReader):
    """WOMD tf.Example motion TFRecords (see the module docstring).

    Detection: a TFRecord-named file whose first record is a tf.Example with the WOMD motion features.
    """

    name = "womd_example"
    suffixes = (".tfrecord", ".tfrecords")
    priority = 35

    @classmethod
    def detect(cls, path: Path) -> bool:
        path = Path(path)
        if not (path.is_file() and is_tfrecord_name(path)):
            return False
        try:
            first = read_first_record(path)
        except ProsimError:
            return False
        return first is not None and is_womd_example(first)

    def scenario_id(self, index: int) -> str | None:
        return _scenario_id(womd_proto.parse_example(self.payload(index), self.path, index).features.feature)

    def load(self, index: int) -> Scene:
        return example_to_scene(self.payload(index), path=self.path, record=index, format_name=self.name)
