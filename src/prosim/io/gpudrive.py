"""Reader for GPUDrive / Nocturne scenario JSON (one WOMD scene per ``.json`` file).

Schema (``json.load``):

* ``name``, ``scenario_id`` (absent in Nocturne-era and synthetic files -> ``None``);
* ``objects``: ``[{"position": [{"x", "y", "z"?}] * T, "velocity": [{"x", "y"}] * T, "heading": [T],
  "valid": [T], "width", "length", "height"? (scalars), "type": "vehicle" | "pedestrian" | "cyclist",
  "id"?, "goalPosition", "mark_as_expert"}]``;
* ``roads``: ``[{"geometry": [{"x", "y", "z"?}], "type": "lane" | "road_line" | "road_edge" |
  "crosswalk" | "speed_bump" | "driveway" | "stop_sign", "map_element_id"?, "id"?}]``;
* ``tl_states``: ``{lane_id: {"state": [...], "time_index"?: [...], "x"/"y"/"z" or "stop_point"?}}``
  (empty in the published files);
* ``metadata``: ``{"sdc_track_index", "tracks_to_predict": [{"track_index", "difficulty"}],
  "objects_of_interest": [object ids]}``.

Translation:

* Invalid steps hold the sentinel -10000 in every field; ``valid`` decides, and invalid steps are
  zeroed. A *valid* step whose coordinates are the sentinel or non-finite is an error.
* Headings: GPUDrive's WOMD exports are radians; Nocturne's hand-made fixtures use degrees (e.g. a
  heading of 90 with velocity (0, 1)). A file whose valid headings exceed 2*pi in magnitude is read as
  degrees (logged); otherwise radians.
* Road subtypes come from ``map_element_id`` (GPUDrive's WOMD-derived ids: lanes 0-3 = WOMD lane
  types, road lines 5-13 = WOMD road-line types 0-8, road edges 14-16 = WOMD road-edge types 0-2);
  without it the subtype is UNKNOWN / UNDEFINED. The JSON has no lane connectivity or speed limits.
* Polygons (crosswalk, speed bump, driveway) drop a repeated closing point.
* Agent ids are the object ``id`` (the object index if absent); ``current_index`` = 10 (WOMD),
  clamped to the scene length; dt = 0.1 s.
* ``scenario_id``: the ``scenario_id`` field; Nocturne-era files have only ``name`` (the source
  TFRecord shard and record, e.g. ``tfrecord-00060-of-01000_450.json``), which is used without its
  ``.json`` suffix.
* SDC and evaluated agents:

  - GPUDrive's layout: ``metadata.sdc_track_index`` and ``metadata.tracks_to_predict`` index
    ``objects``.
  - **Files without an SDC** (the Nocturne layout: no metadata): the SDC is chosen, as no file says
    which object it is, as the vehicle valid at every step of the log that drives the longest path
    (ties: the lower index); without such a vehicle, the vehicle valid at the current step with the
    most valid steps; without vehicles, the object valid at the current step with the most valid
    steps. ``tracks_to_predict`` is then **every vehicle valid at the current step**, so an
    evaluation covers all of them (and never one pedestrian). The choice is logged.
  - **Files that keep the original WOMD track indices**: some GPUDrive exports copy
    ``sdc_track_index`` / ``tracks_to_predict`` from the original scenario, whose track list is
    longer than ``objects`` (tracks were dropped). An index past ``objects`` cannot be resolved
    from the file, so such a file is read as one without an SDC, except that GPUDrive's ordering is
    used first: its exports put the SDC last, so the last object is the SDC when it is a vehicle
    valid at the current step. Indices that do fit are not trusted either (they may name another
    object of the shorter list). The remapping is logged.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from prosim.errors import FormatError
from prosim.io._common import drop_closing_point, malformed_input, read_json, stack_signals, xyz_points
from prosim.io.registry import SceneReader, register
from prosim.scene import (
    AgentType,
    MapBuilder,
    MapFeatureKind,
    Scene,
    SceneSource,
    SignalState,
    make_scene,
)

log = logging.getLogger(__name__)

SENTINEL = -10000.0
CURRENT_INDEX = 10
DT = 0.1
_TYPES = {"vehicle": AgentType.VEHICLE, "pedestrian": AgentType.PEDESTRIAN, "cyclist": AgentType.CYCLIST}
_KINDS = {
    "lane": MapFeatureKind.LANE,
    "road_line": MapFeatureKind.ROAD_LINE,
    "road_edge": MapFeatureKind.ROAD_EDGE,
    "crosswalk": MapFeatureKind.CROSSWALK,
    "speed_bump": MapFeatureKind.SPEED_BUMP,
    "driveway": MapFeatureKind.DRIVEWAY,
    "stop_sign": MapFeatureKind.STOP_SIGN,
}
#: map_element_id offset per kind and number of subtypes
_SUBTYPE = {MapFeatureKind.LANE: (0, 4), MapFeatureKind.ROAD_LINE: (5, 9), MapFeatureKind.ROAD_EDGE: (14, 3)}
_POLYGONS = (MapFeatureKind.CROSSWALK, MapFeatureKind.SPEED_BUMP, MapFeatureKind.DRIVEWAY)
_SIGNALS: dict[str, SignalState] = {}
for _s in SignalState:
    _SIGNALS[_s.name.lower()] = _s
    _SIGNALS[f"lane_state_{_s.name.lower()}"] = _s
_SIGNALS.update(
    {
        "green": SignalState.GO,
        "yellow": SignalState.CAUTION,
        "red": SignalState.STOP,
        "traffic_light_green": SignalState.GO,
        "traffic_light_yellow": SignalState.CAUTION,
        "traffic_light_red": SignalState.STOP,
        "traffic_light_unknown": SignalState.UNKNOWN,
        "none": SignalState.UNKNOWN,
    }
)


def _is_scenario_json(path: Path) -> bool:
    """A ``.json`` file that starts like a GPUDrive scenario (AV2 ``log_map_archive_*.json`` maps are not)."""
    return not path.name.startswith("log_map_archive_") and _looks_like_gpudrive(path)


def _looks_like_gpudrive(path: Path) -> bool:
    try:
        with open(path, "rb") as handle:
            head = handle.read(4096)
    except OSError:
        return False
    text = head.lstrip()
    return text.startswith(b"{") and b'"objects"' in head


@register
class GPUDriveReader(SceneReader):
    """One scene per GPUDrive / Nocturne ``.json`` file (a directory: every such file, sorted)."""

    name: ClassVar[str] = "gpudrive"
    suffixes: ClassVar[tuple[str, ...]] = (".json",)
    priority: ClassVar[int] = 55

    @classmethod
    def detect(cls, path: Path) -> bool:
        path = Path(path)
        if path.is_file():
            return path.suffix == ".json" and _is_scenario_json(path)
        return path.is_dir() and any(_is_scenario_json(p) for p in sorted(path.glob("*.json"))[:8])

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        p = Path(path)
        #: ``(file, reason)`` of the ``.json`` files of a directory that are not scenes (e.g. an eval
        #: output next to the scenes); they are left out, and ``prosim inspect`` notes them.
        self.skipped: list[tuple[Path, str]] = []
        if p.is_dir():
            self._files = []
            for q in sorted(p.glob("*.json")):
                if _is_scenario_json(q):
                    self._files.append(q)
                elif not q.name.startswith("log_map_archive_"):
                    self.skipped.append((q, "not a GPUDrive scene (no 'objects' list at its start)"))
                    log.warning("%s: skipped, not a GPUDrive scene (no 'objects' list at its start)", q)
        elif p.is_file():
            self._files = [p]
        else:
            raise FormatError("no such file or directory; expected a GPUDrive .json", path=p)

    def __len__(self) -> int:
        return len(self._files)

    def scenario_id(self, index: int) -> str | None:
        return self.load(index).scenario_id

    def load(self, index: int) -> Scene:
        path = self._files[index]
        data = read_json(path)
        with malformed_input(path, "not a GPUDrive scenario"):
            scene = _to_scene(data, path)
        return scene


def _to_scene(d: Any, path: Path) -> Scene:
    if not isinstance(d, Mapping) or "objects" not in d:
        raise FormatError("not a GPUDrive scenario: expected a JSON object with 'objects'", path=path)
    objects = d["objects"]
    if not objects:
        raise FormatError("scenario has no objects", path=path, field="objects")
    t = max(len(o["position"]) for o in objects)
    a = len(objects)
    pos = np.zeros((a, t, 3))
    vel = np.zeros((a, t, 2))
    head = np.zeros((a, t))
    size = np.zeros((a, 3))
    valid = np.zeros((a, t), bool)
    types = np.zeros(a, np.int8)
    ids: list[str] = []
    for i, o in enumerate(objects):
        n = len(o["position"])
        if not (len(o["heading"]) == len(o["valid"]) == len(o["velocity"]) == n):
            raise FormatError(
                f"object {i}: position/velocity/heading/valid lengths differ",
                path=path,
                field=f"objects[{i}]",
            )
        pos[i, :n] = xyz_points(o["position"], f"objects[{i}].position", path)
        vel[i, :n] = xyz_points(o["velocity"], f"objects[{i}].velocity", path)[:, :2]
        head[i, :n] = np.asarray(o["heading"], dtype=np.float64)
        valid[i, :n] = np.asarray(o["valid"], dtype=bool)
        size[i] = (
            float(o.get("length", 0.0)),
            float(o.get("width", 0.0)),
            float(o.get("height", 0.0) or 0.0),
        )
        types[i] = int(_TYPES.get(str(o.get("type", "")).lower(), AgentType.OTHER))
        ids.append(str(o["id"]) if o.get("id") is not None else str(i))
    if len(set(ids)) != len(ids):
        log.warning("%s: duplicate object ids; using object indices as agent ids", path)
        ids = [str(i) for i in range(a)]
    for name, arr in (("position", pos), ("velocity", vel), ("heading", head)):
        m = valid if arr.ndim == 2 else valid[..., None]
        bad = m & (~np.isfinite(arr) | (arr == SENTINEL))
        if bad.any():
            i, step = (int(v) for v in np.argwhere(bad)[0][:2])
            raise FormatError(
                f"valid step {step} of object {ids[i]!r} has {name} {arr[i, step].tolist()}; "
                f"expected finite numbers (not the -10000 invalid sentinel)",
                path=path,
                field=f"objects[{i}].{name}",
            )
    if not np.isfinite(size).all() or (size < 0).any():
        i = int(np.argwhere(~np.isfinite(size) | (size < 0))[0][0])
        raise FormatError(
            f"object {ids[i]!r} has box {size[i].tolist()}; expected finite sizes >= 0",
            path=path,
            field=f"objects[{i}]",
        )
    if valid.any() and np.abs(head[valid]).max() > 2 * math.pi + 1e-3:
        log.info("%s: headings exceed 2*pi; reading them as degrees", path)
        head = np.deg2rad(head)
    meta = d.get("metadata") or {}
    if not isinstance(meta, Mapping):
        raise FormatError("metadata is not an object", path=path, field="metadata")
    current = min(CURRENT_INDEX, t - 1)
    sdc, ttp = _sdc_and_tracks(meta, types, valid, pos, current, path)
    index_of = {s: i for i, s in enumerate(ids)}
    ooi = []
    for oid in meta.get("objects_of_interest") or []:
        if str(oid) in index_of:
            ooi.append(index_of[str(oid)])
        else:
            log.warning("%s: objects_of_interest names unknown object id %r (ignored)", path, oid)
    builder = _map(d.get("roads") or [], path)
    sig = _signals(d.get("tl_states") or {}, t, path)
    sid = d.get("scenario_id")
    if sid in (None, "") and isinstance(d.get("name"), str) and d["name"].strip():
        sid = d["name"].strip().removesuffix(".json")
    return make_scene(
        scenario_id=None if sid in (None, "") else str(sid),
        agent_ids=ids,
        agent_types=types,
        position=pos,
        heading=head,
        velocity=vel,
        size=size,
        valid=valid,
        current_index=current,
        sdc_index=sdc,
        source=SceneSource("gpudrive", str(path), None),
        frame_name="womd_global",
        map_builder=builder,
        signal_lane_ids=sig[0],
        signal_states=sig[1],
        signal_stop_points=sig[2],
        tracks_to_predict=ttp,
        objects_of_interest=ooi,
        dt=DT,
    )


def _index(value: Any, field: str, path: Path) -> int:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not float(value).is_integer()
        or not -(1 << 62) < value < 1 << 62
    ):
        raise FormatError("expected a track index (an integer)", path=path, field=field)
    return int(value)


def _chosen_sdc(types: np.ndarray, valid: np.ndarray, pos: np.ndarray, current: int) -> int:
    """The SDC of a file that names none (see the module docstring)."""
    vehicle = types == int(AgentType.VEHICLE)
    full = vehicle & valid.all(axis=1)
    if full.any():
        steps = np.linalg.norm(np.diff(pos[..., :2], axis=1), axis=-1).sum(axis=1)
        cand = np.flatnonzero(full)
        return int(cand[np.argmax(steps[cand])])
    for pool in (vehicle & valid[:, current], valid[:, current]):
        if pool.any():
            cand = np.flatnonzero(pool)
            return int(cand[np.argmax(valid[cand].sum(axis=1))])
    return 0


def _sdc_and_tracks(
    meta: Mapping[str, Any], types: np.ndarray, valid: np.ndarray, pos: np.ndarray, current: int, path: Path
) -> tuple[int, list[int]]:
    """``(sdc_index, tracks_to_predict)`` of a scene (see the module docstring)."""
    a = len(types)
    raw_ttp = meta.get("tracks_to_predict") or []
    if not isinstance(raw_ttp, list):
        raise FormatError("tracks_to_predict is not a list", path=path, field="metadata.tracks_to_predict")
    ttp = []
    for k, entry in enumerate(raw_ttp):
        value = entry.get("track_index") if isinstance(entry, Mapping) else entry
        ttp.append(_index(value, f"metadata.tracks_to_predict[{k}]", path))
    has_sdc = "sdc_track_index" in meta and meta["sdc_track_index"] is not None
    sdc = _index(meta["sdc_track_index"], "metadata.sdc_track_index", path) if has_sdc else None
    if sdc is not None and sdc < 0 or any(i < 0 for i in ttp):
        field = "metadata.sdc_track_index" if sdc is not None and sdc < 0 else "metadata.tracks_to_predict"
        raise FormatError("negative track index", path=path, field=field)
    in_range = (sdc is None or sdc < a) and all(i < a for i in ttp)
    if sdc is not None and in_range:
        return sdc, ttp
    vehicles_now = [int(i) for i in np.flatnonzero((types == int(AgentType.VEHICLE)) & valid[:, current])]
    if sdc is None:
        chosen = _chosen_sdc(types, valid, pos, current)
        log.info(
            "%s: no SDC in the file; chose object %d (a vehicle valid over the log) and evaluate the %d "
            "vehicles valid at step %d",
            path,
            chosen,
            len(vehicles_now),
            current,
        )
        return chosen, vehicles_now
    last = a - 1
    if types[last] == int(AgentType.VEHICLE) and valid[last, current]:
        chosen = last
    else:
        chosen = _chosen_sdc(types, valid, pos, current)
    log.warning(
        "%s: metadata indexes the original WOMD track list (sdc_track_index %d, %d objects); using "
        "object %d as the SDC and the %d vehicles valid at step %d as tracks_to_predict",
        path,
        sdc,
        a,
        chosen,
        len(vehicles_now),
        current,
    )
    return chosen, vehicles_now


def _map(roads: list[Any], path: Path) -> MapBuilder:
    b = MapBuilder()
    used: set[int] = set()
    for i, r in enumerate(roads):
        kind = _KINDS.get(str(r.get("type", "")).lower())
        if kind is None:
            log.debug("%s: road %d of type %r skipped", path, i, r.get("type"))
            continue
        pts = xyz_points(r.get("geometry") or [], f"roads[{i}].geometry", path)
        if pts.shape[0] == 0:
            continue
        if not np.isfinite(pts).all():
            raise FormatError("non-finite road coordinates", path=path, field=f"roads[{i}].geometry")
        if kind in _POLYGONS:
            pts = drop_closing_point(pts)
        if kind == MapFeatureKind.STOP_SIGN:
            pts = pts[:1]
        sub = 0
        mid = r.get("map_element_id")
        if kind in _SUBTYPE and mid is not None:
            off, count = _SUBTYPE[kind]
            sub = int(mid) - off if 0 <= int(mid) - off < count else 0
        fid = int(r["id"]) if isinstance(r.get("id"), int) and r["id"] not in used else i
        while fid in used:
            fid += 1_000_000
        used.add(fid)
        b.add(fid, kind, pts, subtype=sub)
    return b


def _signals(tl: Any, t: int, path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lane_ids, rows, stops = [], [], []
    items = tl.items() if isinstance(tl, Mapping) else enumerate(tl)
    for key, light in items:
        if not isinstance(light, Mapping):
            continue
        states = light.get("state") or light.get("states") or []
        steps = light.get("time_index") or list(range(len(states)))
        row = np.zeros(t, np.int8)
        for step, s in zip(steps, states):
            if 0 <= int(step) < t:
                row[int(step)] = (
                    int(s)
                    if isinstance(s, (int, float)) and 0 <= int(s) <= 8
                    else int(_SIGNALS.get(str(s).lower(), SignalState.UNKNOWN))
                )
        sp = np.zeros(3)
        if light.get("stop_point") is not None:
            p = light["stop_point"]
            sp[:] = (
                (p.get("x", 0.0), p.get("y", 0.0), p.get("z", 0.0))
                if isinstance(p, Mapping)
                else (list(p) + [0.0, 0.0, 0.0])[:3]
            )
        else:
            for j, c in enumerate("xyz"):
                v = light.get(c)
                if isinstance(v, list) and v:
                    v = v[0]
                if v is not None:
                    sp[j] = float(v)
        if not np.isfinite(sp).all():
            raise FormatError("non-finite stop point", path=path, field=f"tl_states[{key!r}]")
        try:
            lane_ids.append(int(light.get("lane", key)))
        except (TypeError, ValueError):
            raise FormatError(f"lane id {key!r} is not an integer", path=path, field="tl_states") from None
        rows.append(row)
        stops.append(sp)
    return stack_signals(lane_ids, rows, stops, t)
