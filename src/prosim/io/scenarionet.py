"""Reader for ScenarioNet ``ScenarioDescription`` pickles (WOMD, nuScenes, nuPlan, AV2 unified).

A ScenarioDescription is a plain dict (read here with the restricted unpickler, no MetaDrive):

* ``id``, ``version``, ``length`` (steps);
* ``tracks``: ``{track_id: {"type": "VEHICLE" | "PEDESTRIAN" | "CYCLIST" | ..., "state": {"position"
  [T, 3], "heading" [T], "velocity" [T, 2], "length" / "width" / "height" [T] or [T, 1],
  "valid" [T]}, "metadata": {...}}}``;
* ``map_features``: ``{feature_id: {"type": "LANE_*" | "ROAD_LINE_*" | "ROAD_EDGE_*" | "CROSSWALK" |
  "SPEED_BUMP" | "DRIVEWAY" | "STOP_SIGN", "polyline" / "polygon" / "position", "entry_lanes",
  "exit_lanes", "left_neighbor", "right_neighbor", "speed_limit_kmh" / "_mph", "lane"}}``;
* ``dynamic_map_states``: ``{lane_id: {"type": "TRAFFIC_LIGHT", "lane", "stop_point" [3],
  "state": {"object_state": [T] "LANE_STATE_*" | "TRAFFIC_LIGHT_*" | None}}}``;
* ``metadata``: ``sdc_id``, ``current_time_index``, ``tracks_to_predict`` (dict keyed by track id),
  ``objects_of_interest`` (list of ids), ``dataset``, ``scenario_id`` / ``id``, ``ts``, ``sample_rate``.

Translation:

* Agent types: VEHICLE / PEDESTRIAN / CYCLIST map one to one; everything else (OTHER, UNSET,
  TRAFFIC_CONE, TRAFFIC_BARRIER, TRAFFIC_OBJECT, ...) is OTHER. Agent order is the ``tracks`` order;
  ids are the track ids.
* ``dt``: ``metadata.sample_rate`` if given, else the median step of ``metadata.ts``, else 0.1 s.
* ``current_index``: ``metadata.current_time_index`` when present (ScenarioNet writes 0 for 20 s
  WOMD scenes), else 10 (WOMD's 1.1 s of history), clamped to the scene length.
* nuScenes lane polylines carry ``(x, y, yaw)``, so their third column is *not* used as z (z = 0);
  other datasets' third column is z. The nuScenes ego box is stored with length and width swapped;
  it is swapped back when length < width.
* Feature / lane ids: numeric ids are used as they are; others get a stable 62-bit hash.
* Signal states: WOMD ``LANE_STATE_*`` names map one to one; MetaDrive's simplified
  ``TRAFFIC_LIGHT_GREEN / YELLOW / RED`` map to GO / CAUTION / STOP; None / unknown -> UNKNOWN.

:class:`ScenarioNetReader` accepts one ``.pkl`` or a dataset directory (``dataset_summary.pkl`` and
``dataset_mapping.pkl`` list and locate the scenario files; without them every scenario ``.pkl``
in the directory is read) or a directory of such dataset directories.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from prosim.errors import FormatError
from prosim.io._common import dataset_dirs, malformed_input, stable_id, stack_signals
from prosim.io.registry import SceneReader, register
from prosim.io.safe_pickle import restricted_load
from prosim.scene import (
    AgentType,
    LaneType,
    MapBuilder,
    MapFeatureKind,
    MapRelation,
    RoadEdgeType,
    RoadLineType,
    Scene,
    SceneSource,
    SignalState,
    make_scene,
)

log = logging.getLogger(__name__)

SUMMARY_FILE = "dataset_summary.pkl"
MAPPING_FILE = "dataset_mapping.pkl"
_META_FILES = (SUMMARY_FILE, MAPPING_FILE)
DEFAULT_CURRENT_INDEX = 10
_KMH = 1000.0 / 3600.0
_MPH = 1609.344 / 3600.0

_AGENT_TYPES = {
    "VEHICLE": AgentType.VEHICLE,
    "PEDESTRIAN": AgentType.PEDESTRIAN,
    "CYCLIST": AgentType.CYCLIST,
}
_LANE_TYPES = {
    "LANE_FREEWAY": LaneType.FREEWAY,
    "LANE_CENTER_FREEWAY": LaneType.FREEWAY,
    "LANE_SURFACE_STREET": LaneType.SURFACE_STREET,
    "LANE_SURFACE_UNSTRUCTURE": LaneType.SURFACE_STREET,
    "LANE_BIKE_LANE": LaneType.BIKE_LANE,
    "LANE_UNKNOWN": LaneType.UNDEFINED,
}
_EDGE_TYPES = {
    "ROAD_EDGE_BOUNDARY": RoadEdgeType.BOUNDARY,
    "ROAD_EDGE_MEDIAN": RoadEdgeType.MEDIAN,
    "ROAD_EDGE_UNKNOWN": RoadEdgeType.UNKNOWN,
    "ROAD_EDGE_SIDEWALK": RoadEdgeType.BOUNDARY,
    "GUARDRAIL": RoadEdgeType.BOUNDARY,
}
_POLYGON_KINDS = {
    "CROSSWALK": MapFeatureKind.CROSSWALK,
    "SPEED_BUMP": MapFeatureKind.SPEED_BUMP,
    "DRIVEWAY": MapFeatureKind.DRIVEWAY,
}
_SIGNALS: dict[str, SignalState] = {f"LANE_STATE_{s.name}": s for s in SignalState}
_SIGNALS.update(
    {
        "TRAFFIC_LIGHT_GREEN": SignalState.GO,
        "TRAFFIC_LIGHT_YELLOW": SignalState.CAUTION,
        "TRAFFIC_LIGHT_RED": SignalState.STOP,
        "TRAFFIC_LIGHT_UNKNOWN": SignalState.UNKNOWN,
    }
)


def feature_id(raw: Any) -> int:
    """int64 id of a ScenarioNet feature / lane id (numeric ids as they are, others hashed)."""
    text = str(raw)
    if re.fullmatch(r"-?\d{1,18}", text):
        return int(text)
    return stable_id(text)


def _is_scenario_pkl(path: Path) -> bool:
    if not (path.is_file() and path.suffix == ".pkl") or path.name in _META_FILES:
        return False
    if path.name.startswith("scene_index_dt"):  # trajdata cache index, not a scenario
        return False
    try:
        with open(path, "rb") as handle:
            return handle.read(1) == b"\x80"
    except OSError:
        return False


def _load_dict(path: Path, expected: str) -> Mapping[Any, Any]:
    """The dict pickled in dataset index file ``path`` (``expected`` describes it for the error)."""
    value = restricted_load(path)
    if not isinstance(value, Mapping):
        raise FormatError(f"expected a dict {expected}", path=path)
    return value


def _is_dataset_dir(path: Path) -> bool:
    if not path.is_dir():
        return False
    if any((path / m).is_file() for m in _META_FILES):
        return True
    return any(_is_scenario_pkl(p) for p in path.glob("*.pkl"))


@register
class ScenarioNetReader(SceneReader):
    """Scenes of a ScenarioNet ``.pkl`` file, dataset directory, or directory of datasets."""

    name: ClassVar[str] = "scenarionet"
    suffixes: ClassVar[tuple[str, ...]] = (".pkl",)
    priority: ClassVar[int] = 60

    @classmethod
    def detect(cls, path: Path) -> bool:
        path = Path(path)
        if path.is_file():
            return _is_scenario_pkl(path)
        return any(dataset_dirs(path, _is_dataset_dir))

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        p = Path(path)
        self._ids: dict[Path, str] = {}  # scenario ids known from dataset_summary.pkl
        if p.is_file():
            if p.name in _META_FILES:
                raise FormatError(
                    "this is a ScenarioNet index; pass its directory or a scenario .pkl", path=p
                )
            self._files = [p]
        elif p.is_dir():
            subs = list(dataset_dirs(p, _is_dataset_dir))
            if not subs:
                raise FormatError("not a ScenarioNet dataset: no scenario .pkl files", path=p)
            self._files = [f for q in subs for f in self._dataset_files(q, self._ids)]
        else:
            raise FormatError("no such file or directory; expected a ScenarioNet .pkl or dataset", path=p)

    @staticmethod
    def _dataset_files(root: Path, known_ids: dict[Path, str]) -> list[Path]:
        """Scenario files of dataset directory ``root``; ids from its summary go into ``known_ids``."""
        summary = root / SUMMARY_FILE
        mapping_file = root / MAPPING_FILE
        names: list[str] = []
        mapping: dict[str, str] = {}
        if mapping_file.is_file():
            m = _load_dict(mapping_file, "{scenario file: relative directory}")
            mapping = {str(k): str(v) for k, v in m.items()}
            names = list(mapping)
        ids: dict[str, str] = {}
        if summary.is_file():
            s = _load_dict(summary, "{scenario file: metadata}")
            names = [str(k) for k in s]
            for k, v in s.items():
                sid = v.get("scenario_id") or v.get("id") if isinstance(v, Mapping) else None
                if sid is not None:
                    ids[str(k)] = str(sid)
        if not names:
            return sorted(p for p in root.glob("*.pkl") if _is_scenario_pkl(p))
        files = []
        for n in names:
            shown = n if len(n) <= 80 else n[:77] + "..."
            sub = mapping.get(n, "")
            if "\0" in n or "\0" in sub or len(n) > 255 or len(sub) > 4096 or Path(n).name != n:
                raise FormatError(
                    f"dataset index lists the scenario file {shown!r}, which is not a file name",
                    path=root / (MAPPING_FILE if mapping else SUMMARY_FILE),
                )
            f = root / sub / n
            try:  # mapping entries are directories relative to root (merged datasets use ../other)
                exists = f.is_file()
            except OSError as err:
                raise FormatError(
                    f"cannot locate scenario file {shown!r} listed in the dataset index "
                    f"({err.strerror or err})",
                    path=root / MAPPING_FILE,
                ) from None
            if not exists:
                raise FormatError(
                    f"scenario file {shown!r} listed in the dataset index is missing", path=root / sub / shown
                )
            files.append(f)
            if n in ids:
                known_ids[f] = ids[n]
        return files

    def __len__(self) -> int:
        return len(self._files)

    @property
    def files(self) -> list[Path]:
        return list(self._files)

    def scenario_id(self, index: int) -> str | None:
        """The scenario id: from ``dataset_summary.pkl`` when it lists the file, else read the file
        (file names do not reliably carry it)."""
        if self._files[index] in self._ids:
            return self._ids[self._files[index]]
        data = restricted_load(self._files[index])
        meta = data.get("metadata") or {} if isinstance(data, Mapping) else {}
        sid = meta.get("scenario_id") or data.get("id") if isinstance(data, Mapping) else None
        return None if sid is None else str(sid)

    def load(self, index: int) -> Scene:
        path = self._files[index]
        data = restricted_load(path)
        with malformed_input(path, "not a ScenarioNet ScenarioDescription"):
            scene = _to_scene(data, path, index)
        return scene


def _arr(x: Any, dtype: Any = np.float64) -> np.ndarray:
    return np.asarray(x, dtype=dtype)


def _to_scene(sd: Any, path: Path, index: int) -> Scene:
    if not isinstance(sd, Mapping):
        raise FormatError(f"expected a ScenarioDescription dict, got {type(sd).__name__}", path=path)
    missing = [k for k in ("tracks", "map_features", "metadata") if k not in sd]
    if missing:
        raise FormatError(f"not a ScenarioDescription: missing keys {missing}", path=path)
    meta = sd["metadata"] or {}
    tracks: Mapping[Any, Any] = sd["tracks"]
    if not tracks:
        raise FormatError("scenario has no tracks", path=path)
    dataset = str(meta.get("dataset", "")).lower()
    ids = [str(k) for k in tracks]
    first = next(iter(tracks.values()))
    t = len(first["state"]["position"])
    if sd.get("length") is not None and int(sd["length"]) != t:
        raise FormatError(
            f"length {sd['length']} but track {ids[0]!r} has {t} states", path=path, field="length"
        )
    if t == 0:
        raise FormatError("tracks have no states", path=path)
    a = len(ids)
    pos = np.zeros((a, t, 3))
    head = np.zeros((a, t))
    vel = np.zeros((a, t, 2))
    size = np.zeros((a, t, 3))
    valid = np.zeros((a, t), bool)
    types = np.zeros(a, np.int8)
    for i, (tid, tr) in enumerate(tracks.items()):
        st = tr["state"]
        p = _arr(st["position"])
        if p.ndim != 2 or p.shape[0] != t or p.shape[1] not in (2, 3):
            raise FormatError(
                f"track {tid!r}: position has shape {list(p.shape)}, expected [{t}, 3]",
                path=path,
                field=f"tracks[{tid!r}].state.position",
            )
        pos[i, :, : p.shape[1]] = p
        head[i] = _arr(st["heading"]).reshape(t)
        vel[i] = _arr(st["velocity"]).reshape(t, 2)
        for j, k in enumerate(("length", "width", "height")):
            if k in st:
                size[i, :, j] = _arr(st[k]).reshape(t)
        valid[i] = _arr(st["valid"]).reshape(t) > 0.5
        types[i] = int(_AGENT_TYPES.get(str(tr.get("type", "")).upper(), AgentType.OTHER))
    for name, arr in (("position", pos), ("heading", head), ("velocity", vel), ("size", size)):
        bad = ~np.isfinite(arr) & (valid if arr.ndim == 2 else valid[..., None])
        if bad.any():
            i, step = (int(v) for v in np.argwhere(bad)[0][:2])
            raise FormatError(
                f"non-finite {name} for track {ids[i]!r} at step {step}; expected finite numbers",
                path=path,
                field=f"tracks[{ids[i]!r}].state.{name}",
            )
    sdc_id = str(meta.get("sdc_id", ""))
    if sdc_id in ids:
        sdc = ids.index(sdc_id)
    elif "sdc_track_index" in meta and 0 <= int(meta["sdc_track_index"]) < a:
        sdc = int(meta["sdc_track_index"])
    else:
        raise FormatError(f"metadata.sdc_id {sdc_id!r} is not a track id", path=path, field="metadata.sdc_id")
    if dataset.startswith("nuscenes") and types[sdc] == AgentType.VEHICLE:
        v = valid[sdc]
        if v.any() and (size[sdc, v, 0] < size[sdc, v, 1]).all():
            size[sdc, :, [0, 1]] = size[sdc, :, [1, 0]]
    index_of = {k: i for i, k in enumerate(ids)}

    def agent_indices(value: Any, field: str) -> list[int]:
        keys = list(value.keys()) if isinstance(value, Mapping) else list(value or [])
        out = []
        for k in keys:
            k = str(k)
            if k not in index_of:
                log.warning("%s: %s names unknown track %r (ignored)", path, field, k)
                continue
            out.append(index_of[k])
        return out

    ttp = agent_indices(meta.get("tracks_to_predict"), "tracks_to_predict")
    ooi = agent_indices(meta.get("objects_of_interest"), "objects_of_interest")
    dt = _dt(meta)
    cur = meta.get("current_time_index")
    current = int(cur) if cur is not None else DEFAULT_CURRENT_INDEX
    current = max(0, min(current, t - 1))
    builder = _map(sd["map_features"] or {}, path, dataset)
    lane_ids, states, stops = _signals(sd.get("dynamic_map_states") or {}, t, path)
    sid = meta.get("scenario_id") or sd.get("id") or meta.get("id")
    return make_scene(
        scenario_id=None if sid is None else str(sid),
        agent_ids=ids,
        agent_types=types,
        position=pos,
        heading=head,
        velocity=vel,
        size=size,
        valid=valid,
        current_index=current,
        sdc_index=sdc,
        source=SceneSource("scenarionet", str(path), None),
        frame_name=f"scenarionet:{dataset or 'unknown'}",
        map_builder=builder,
        signal_lane_ids=lane_ids,
        signal_states=states,
        signal_stop_points=stops,
        tracks_to_predict=ttp,
        objects_of_interest=ooi,
        dt=dt,
    )


def _dt(meta: Mapping[str, Any]) -> float:
    rate = meta.get("sample_rate")
    if rate:
        return float(rate)
    ts = meta.get("ts")
    if ts is not None and len(ts) > 1:
        d = np.diff(_arr(ts))
        if np.isfinite(d).all() and (d > 0).all():
            return float(np.round(np.median(d), 4))
    return 0.1


def _map(features: Mapping[Any, Any], path: Path, dataset: str) -> MapBuilder:
    b = MapBuilder()
    nusc = dataset.startswith("nuscenes")
    for fid_raw, feat in features.items():
        kind = str(feat.get("type", ""))
        fid = feature_id(fid_raw)
        where = f"map_features[{fid_raw!r}]"

        def pts(
            key: str, use_z: bool = True, feat: Mapping[Any, Any] = feat, where: str = where
        ) -> np.ndarray:
            p = _arr(feat[key])
            if p.ndim != 2 or p.shape[1] < 2:
                raise FormatError(
                    f"{key} has shape {list(p.shape)}, expected [n, 2|3]", path=path, field=f"{where}.{key}"
                )
            out = np.zeros((p.shape[0], 3))
            out[:, :2] = p[:, :2]
            if use_z and p.shape[1] >= 3:
                out[:, 2] = p[:, 2]
            if not np.isfinite(out).all():
                raise FormatError("non-finite coordinates", path=path, field=f"{where}.{key}")
            return out

        if kind.startswith("LANE"):
            speed = float("nan")
            if feat.get("speed_limit_kmh") is not None:
                speed = float(feat["speed_limit_kmh"]) * _KMH
            elif feat.get("speed_limit_mph") is not None:
                speed = float(feat["speed_limit_mph"]) * _MPH
            b.add(
                fid,
                MapFeatureKind.LANE,
                pts("polyline", use_z=not nusc),
                subtype=int(_LANE_TYPES.get(kind, LaneType.UNDEFINED)),
                speed_limit=speed,
            )
            for key, rel in (("entry_lanes", MapRelation.ENTRY), ("exit_lanes", MapRelation.EXIT)):
                for other in feat.get(key) or []:
                    b.connect(fid, feature_id(other), rel)
            for key, rel in (
                ("left_neighbor", MapRelation.LEFT_NEIGHBOR),
                ("right_neighbor", MapRelation.RIGHT_NEIGHBOR),
            ):
                for nb in feat.get(key) or []:
                    other = nb.get("feature_id") if isinstance(nb, Mapping) else nb
                    if other is not None:
                        b.connect(fid, feature_id(other), rel)
        elif kind.startswith("ROAD_LINE"):
            sub = RoadLineType.__members__.get(kind[len("ROAD_LINE_") :], RoadLineType.UNKNOWN)
            b.add(fid, MapFeatureKind.ROAD_LINE, pts("polyline"), subtype=int(sub))
        elif kind in _EDGE_TYPES:
            key = "polyline" if "polyline" in feat else "polygon"
            b.add(fid, MapFeatureKind.ROAD_EDGE, pts(key), subtype=int(_EDGE_TYPES[kind]))
        elif kind in _POLYGON_KINDS:
            key = "polygon" if "polygon" in feat else "polyline"
            b.add(fid, _POLYGON_KINDS[kind], pts(key))
        elif kind == "STOP_SIGN":
            p = _arr(feat["position"]).reshape(-1)
            pt = np.zeros(3)
            pt[: min(3, p.size)] = p[:3]
            if not np.isfinite(pt).all():
                raise FormatError("non-finite stop-sign position", path=path, field=f"{where}.position")
            b.add(fid, MapFeatureKind.STOP_SIGN, pt[None])
            lanes = feat.get("lane")
            for lane in lanes if isinstance(lanes, (list, tuple, np.ndarray)) else [lanes]:
                if lane is not None:
                    b.connect(fid, feature_id(lane), MapRelation.STOP_CONTROLS)
        else:
            log.debug("%s: map feature %r of type %r skipped", path, fid_raw, kind)
    return b


def _signals(dyn: Mapping[Any, Any], t: int, path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lane_ids, rows, stops = [], [], []
    for key, light in dyn.items():
        if str(light.get("type", "TRAFFIC_LIGHT")) != "TRAFFIC_LIGHT":
            continue
        raw = (light.get("state") or {}).get("object_state")
        if raw is None:
            continue
        names = list(raw)[:t]
        row = np.zeros(t, np.int8)
        row[: len(names)] = [
            int(_SIGNALS.get(str(s), SignalState.UNKNOWN)) if s is not None else 0 for s in names
        ]
        lane = light.get("lane", key)
        lane_ids.append(feature_id(lane if lane is not None else key))
        sp = np.zeros(3)
        if light.get("stop_point") is not None:
            p = _arr(light["stop_point"]).reshape(-1)
            sp[: min(3, p.size)] = p[:3]
        if not np.isfinite(sp).all():
            raise FormatError(
                "non-finite stop point", path=path, field=f"dynamic_map_states[{key!r}].stop_point"
            )
        rows.append(row)
        stops.append(sp)
    return stack_signals(lane_ids, rows, stops, t)


def scenario_files(path: str | os.PathLike[str]) -> list[Path]:
    """The scenario ``.pkl`` files a ScenarioNet path holds, in reader order."""
    return ScenarioNetReader(Path(path)).files
