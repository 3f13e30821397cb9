"""Reader for trajdata scene caches (the official ProSim demo ships one), without trajdata installed.

Layout (one *environment* directory per dataset, e.g. ``<root>/waymo_train/``)::

    <env>/scenes_list.dill                       scene records (name, length, raw index)
    <env>/scene_N/agent_data_dt0.10.feather      one row per (agent_id, scene_ts)
    <env>/scene_N/tls_data_dt0.10.feather        one row per (lane_id, scene_ts): status
    <env>/scene_N/scene_metadata_dt0.10.dill     trajdata ``Scene`` (agents with their types)
    <env>/scene_N/scene_index_dt0.10.pkl         row index (not needed here)
    <env>/maps/<location>.pb                     trajdata ``VectorizedMap`` protobuf

:class:`TrajdataCacheReader` accepts the cache root, one environment directory, one scene directory
or a scene's ``agent_data_*.feather``. Pickles are read with :func:`prosim.io.safe_pickle.restricted_load`.

How the cache is translated (it is lossy, so some fields are derived):

* **Validity.** The cache has no valid mask: trajdata dropped the rows before an agent's first and
  after its last observation and *linearly interpolated interior gaps*. A step is valid here iff a
  row exists for that (agent, step); interpolated interior steps therefore count as valid (they cannot
  be told apart from observations).
* **Headings** are stored unwrapped; they are wrapped to (-pi, pi].
* **Agent types** come from the dill metadata (trajdata ``AgentType``: VEHICLE -> vehicle,
  PEDESTRIAN -> pedestrian, BICYCLE and MOTORCYCLE -> cyclist, UNKNOWN -> other). Agents with rows
  but no metadata entry are typed OTHER. Agent order is the metadata order.
* **SDC**: trajdata renames the WOMD ``sdc_track_index`` track to ``"ego"``; that agent is the SDC
  (agent 0 with a warning if a cache has none).
* **scenario_id**: the cache keeps no WOMD scenario id (only ``scene_N`` and the raw record index),
  so ``scenario_id`` is ``None``; ``source.path`` is the scene directory (which identifies the
  scene) and :meth:`TrajdataCacheReader.find` accepts the scene name (``scene_3`` or
  ``waymo_train/scene_3``).
* **Timing**: ``dt`` from the metadata; ``current_index`` = 10 (WOMD: 1.1 s of history);
  tracks_to_predict / objects_of_interest are not stored (empty).
* **Map**: lanes (``N`` or split pieces ``N_k`` of WOMD lane ``N``) become LANE centerlines with
  entry / exit / left / right connectivity (lane type UNDEFINED, speed limit unknown). The cache has
  no road lines or road edges, only each lane's left/right boundary polylines; boundaries shared by
  two lanes are kept once. A *right* boundary of a lane with no right neighbour is exposed as a
  ROAD_EDGE (BOUNDARY) -- in right-hand traffic the kerb side -- every other boundary as a ROAD_LINE
  (UNKNOWN). Crosswalks are CROSSWALK polygons; road areas (other trajdata envs) become closed
  ROAD_EDGE (BOUNDARY) rings; walkways are skipped. Points decode as ``shifted_origin`` + cumulative
  mm deltas.
* **Feature ids** (int64): a map id ``"N"`` -> ``N * 1000``, ``"N_k"`` -> ``N * 1000 + k`` (so
  ``feature_id // 1000`` is the WOMD map feature id); other ids -> a stable 62-bit hash. Lane
  boundaries get ``-(4 * lane_feature_id + 1)`` (left) / ``-(4 * lane_feature_id + 2)`` (right).
* **Signals**: trajdata stores GREEN (1) / RED (2) / UNKNOWN (0) per WOMD lane id (trajdata folded
  WOMD's caution states into RED); they become GO / STOP / UNKNOWN on the lane's first piece
  (``N`` or ``N_0``), whose first centerline point is the stop point.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pyarrow as pa

from prosim.errors import FormatError, ProsimError
from prosim.io import trajdata_proto
from prosim.io._common import close_ring, dataset_dirs, drop_closing_point, malformed_input, stable_id
from prosim.io._tables import MAX_STEPS, ArrowFile, TrackRows, encode_strings, read_table
from prosim.io.registry import SceneReader, register
from prosim.io.safe_pickle import TrajdataAgentType, restricted_load
from prosim.scene import (
    AgentType,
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

_AGENT_RE = re.compile(r"^agent_data_dt(\d+\.\d+)\.feather$")
_ID_RE = re.compile(r"^(\d{1,15})(?:_(\d{1,3}))?$")
_TD_TYPES = {
    int(TrajdataAgentType.UNKNOWN): AgentType.OTHER,
    int(TrajdataAgentType.VEHICLE): AgentType.VEHICLE,
    int(TrajdataAgentType.PEDESTRIAN): AgentType.PEDESTRIAN,
    int(TrajdataAgentType.BICYCLE): AgentType.CYCLIST,
    int(TrajdataAgentType.MOTORCYCLE): AgentType.CYCLIST,
}
#: trajdata TrafficLightStatus -> WOMD state (NO_DATA -1 and UNKNOWN 0 -> UNKNOWN)
_TLS = {0: SignalState.UNKNOWN, 1: SignalState.GO, 2: SignalState.STOP}
_AGENT_COLUMNS = ("agent_id", "scene_ts", "x", "y", "z", "vx", "vy", "heading", "length", "width", "height")
CURRENT_INDEX = 10
EGO_NAME = "ego"


def feature_id(map_id: str) -> int:
    """The int64 feature id of a trajdata map element id (see the module docstring)."""
    m = _ID_RE.match(map_id)
    if m:
        return int(m.group(1)) * 1000 + int(m.group(2) or 0)
    return stable_id(map_id)


def _is_scene_dir(path: Path) -> bool:
    return path.is_dir() and any(_AGENT_RE.match(p.name) for p in path.glob("agent_data_dt*.feather"))


def _is_env_dir(path: Path) -> bool:
    if not path.is_dir():
        return False
    if (path / "scenes_list.dill").is_file():
        return True
    return (path / "maps").is_dir() and any(_is_scene_dir(p) for p in path.glob("scene_*"))


def _scene_sort_key(path: Path) -> tuple[int, str]:
    m = re.search(r"(\d+)$", path.name)
    return (int(m.group(1)) if m else 1 << 62, path.name)


@dataclass(frozen=True)
class _SceneEntry:
    env_dir: Path
    scene_dir: Path
    name: str


@register
class TrajdataCacheReader(SceneReader):
    """Scenes of a trajdata cache (root, environment directory, scene directory or agent feather).

    ``len(reader)`` is the number of scene directories found; ``load(i)`` parses one scene.
    """

    name: ClassVar[str] = "trajdata"
    suffixes: ClassVar[tuple[str, ...]] = ()
    priority: ClassVar[int] = 30

    @classmethod
    def detect(cls, path: Path) -> bool:
        path = Path(path)
        if path.is_file():
            return bool(_AGENT_RE.match(path.name)) and _is_env_dir(path.parent.parent)
        if _is_scene_dir(path):
            return _is_env_dir(path.parent)
        return any(dataset_dirs(path, _is_env_dir))

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        p = Path(path)
        if not p.exists():
            raise FormatError("no such file or directory; expected a trajdata cache", path=p)
        if p.is_file():
            if not _AGENT_RE.match(p.name):
                raise FormatError(
                    "expected a trajdata agent_data_dt*.feather file or a cache directory", path=p
                )
            entries = [_SceneEntry(p.parent.parent, p.parent, p.parent.name)]
            self._dt_tag = _AGENT_RE.match(p.name).group(1)  # type: ignore[union-attr]
        elif _is_scene_dir(p):
            entries = [_SceneEntry(p.parent, p, p.name)]
            self._dt_tag = None
        else:
            envs = list(dataset_dirs(p, _is_env_dir))
            if not envs:
                raise FormatError(
                    "not a trajdata cache: no environment directory with scenes_list.dill "
                    "or scene_*/agent_data_dt*.feather",
                    path=p,
                )
            entries = [e for env in envs for e in self._env_entries(env)]
            self._dt_tag = None
        self._entries = entries

    @staticmethod
    def _env_entries(env: Path) -> list[_SceneEntry]:
        dirs = {q.name: q for q in env.glob("scene_*") if _is_scene_dir(q)}
        order: list[str] = []
        listing = env / "scenes_list.dill"
        if listing.is_file():
            records = restricted_load(listing)
            if not isinstance(records, list):
                raise FormatError("scenes_list.dill is not a list of scene records", path=listing)
            for rec in records:
                try:
                    name = str(rec[0])
                except (IndexError, TypeError, KeyError):
                    raise FormatError(
                        f"unexpected scene record {rec!r}; expected (name, length, index)", path=listing
                    ) from None
                if name in dirs and name not in order:
                    order.append(name)
        order += [q.name for q in sorted(dirs.values(), key=_scene_sort_key) if q.name not in order]
        return [_SceneEntry(env, dirs[n], n) for n in order]

    def __len__(self) -> int:
        return len(self._entries)

    def scene_name(self, index: int) -> str:
        """``<env>/<scene>`` name of scene ``index`` (e.g. ``waymo_train/scene_3``)."""
        e = self._entries[index]
        return f"{e.env_dir.name}/{e.name}"

    def scenario_id(self, index: int) -> str | None:
        return None

    def find(self, scenario_id: str) -> Scene:
        """Scene by name: ``scene_3`` or ``waymo_train/scene_3``."""
        for i, e in enumerate(self._entries):
            if scenario_id in (e.name, f"{e.env_dir.name}/{e.name}"):
                return self.load(i)
        raise ProsimError(
            f"no scene named {scenario_id!r} (the cache has no scenario ids; "
            f"use a scene name such as {self._entries[0].name!r} or an index)"
            if self._entries
            else "cache holds no scenes",
            path=self.path,
        )

    # ------------------------------------------------------------------ parsing
    def _dt_file(self, scene_dir: Path, stem: str, suffix: str) -> Path:
        if self._dt_tag is not None:
            return scene_dir / f"{stem}_dt{self._dt_tag}{suffix}"
        cands = sorted(scene_dir.glob(f"{stem}_dt*{suffix}"))
        if not cands:
            raise FormatError(f"missing {stem}_dt*{suffix}", path=scene_dir)
        for c in cands:  # prefer the 10 Hz cache when several dts exist
            if c.name == f"{stem}_dt0.10{suffix}":
                return c
        return cands[0]

    def load(self, index: int) -> Scene:
        """Parse scene ``index``; any malformed input raises a :class:`ProsimError` naming the file."""
        e = self._entries[index]
        with malformed_input(e.scene_dir, "malformed trajdata scene", also=(pa.ArrowException,)):
            scene = self._load(index, e)
        return scene

    def _load(self, index: int, e: _SceneEntry) -> Scene:
        agent_file = self._dt_file(e.scene_dir, "agent_data", ".feather")
        dt_tag = _AGENT_RE.match(agent_file.name).group(1)  # type: ignore[union-attr]
        meta_file = e.scene_dir / f"scene_metadata_dt{dt_tag}.dill"
        tls_file = e.scene_dir / f"tls_data_dt{dt_tag}.feather"
        if not meta_file.is_file():
            raise FormatError("missing scene metadata (agent types live only there)", path=meta_file)
        meta = restricted_load(meta_file)
        dt = float(getattr(meta, "dt", None) or float(dt_tag))
        num_steps = int(getattr(meta, "length_timesteps", 0) or 0)
        if not 0 <= num_steps <= MAX_STEPS:
            raise FormatError(f"length_timesteps {num_steps} outside [0, {MAX_STEPS}]", path=meta_file)
        location = getattr(meta, "location", None)
        if not location:
            location = f"{e.env_dir.name}_{int(getattr(meta, 'raw_data_idx', index))}"
        map_file = e.env_dir / "maps" / f"{location}.pb"
        if not map_file.is_file():
            raise FormatError(f"missing map file for location {location!r}", path=map_file)

        table = read_table(agent_file, ArrowFile.FEATHER, _AGENT_COLUMNS)
        source = SceneSource(self.name, str(e.scene_dir), None)
        agents = self._agents(table, meta, agent_file, num_steps)
        builder, first_piece = _read_map(map_file)
        signals = _read_signals(tls_file, agents["num_steps"], first_piece) if tls_file.is_file() else None
        if not tls_file.is_file():
            log.debug("%s: no traffic-light file; scene has no signal states", e.scene_dir)
        kwargs: dict[str, Any] = {}
        if signals is not None:
            kwargs = dict(signal_lane_ids=signals[0], signal_states=signals[1], signal_stop_points=signals[2])
        return make_scene(
            scenario_id=None,
            agent_ids=agents["ids"],
            agent_types=agents["types"],
            position=agents["position"],
            heading=agents["heading"],
            velocity=agents["velocity"],
            size=agents["size"],
            valid=agents["valid"],
            current_index=min(CURRENT_INDEX, agents["num_steps"] - 1),
            sdc_index=agents["sdc"],
            source=source,
            frame_name=f"trajdata:{e.env_dir.name}:{location}",
            map_builder=builder,
            dt=dt,
            **kwargs,
        )

    def _agents(self, table: pa.Table, meta: Any, path: Path, num_steps: int) -> dict[str, Any]:
        uniq, inverse = encode_strings(table.column("agent_id"), "agent_id", path)
        ts = table.column("scene_ts").to_numpy().astype(np.int64, copy=False)
        if ts.size and ts.min() < 0:
            raise FormatError(f"negative scene_ts {int(ts.min())}", path=path)
        if ts.size == 0:
            raise FormatError("scene has no agent rows", path=path)
        limit = num_steps if num_steps > 0 else MAX_STEPS
        if int(ts.max()) >= limit:
            raise FormatError(f"scene_ts {int(ts.max())} outside [0, {limit}) (the scene length)", path=path)
        num_steps = max(num_steps, int(ts.max()) + 1)
        meta_agents = list(getattr(meta, "agents", None) or [])
        order: list[str] = []
        types: dict[str, int] = {}
        for a in meta_agents:
            name = str(getattr(a, "name", ""))
            t = getattr(a, "type", TrajdataAgentType.UNKNOWN)
            kind = _TD_TYPES.get(int(t), AgentType.OTHER) if isinstance(t, int) else AgentType.OTHER
            types[name] = int(kind)
            order.append(name)
        order = list(dict.fromkeys(order))
        present = set(uniq)
        missing = [n for n in order if n not in present]
        if missing:
            log.debug("%s: %d metadata agents have no rows (skipped)", path, len(missing))
        order = [n for n in order if n in present]
        extra = sorted(present - set(order))
        if extra:
            log.warning("%s: %d agents have rows but no metadata; typed OTHER", path, len(extra))
        order += extra
        slot_of = {n: i for i, n in enumerate(order)}
        slot = np.array([slot_of[n] for n in uniq], dtype=np.int64)[inverse]
        rows = TrackRows(
            slot,
            ts,
            order,
            num_steps,
            path,
            track_label="agent",
            track_column="agent_id",
            step_column="scene_ts",
        )
        rows.check_unique()
        cols = {name: rows.column(table, name) for name in _AGENT_COLUMNS[2:]}
        valid = rows.valid()
        position = rows.dense(cols["x"], cols["y"], cols["z"])
        velocity = rows.dense(cols["vx"], cols["vy"])
        heading = rows.dense(cols["heading"])
        size = rows.dense(cols["length"], cols["width"], cols["height"])
        if EGO_NAME in slot_of:
            sdc = slot_of[EGO_NAME]
        else:
            log.warning("%s: no agent named %r; using agent 0 as the SDC", path, EGO_NAME)
            sdc = 0
        return {
            "ids": order,
            "types": np.array([types.get(n, int(AgentType.OTHER)) for n in order], np.int8),
            "position": position,
            "velocity": velocity,
            "heading": heading,
            "size": size,
            "valid": valid,
            "sdc": sdc,
            "num_steps": num_steps,
        }


def _read_map(path: Path) -> tuple[MapBuilder, dict[str, tuple[int, np.ndarray]]]:
    """Parse a VectorizedMap ``.pb`` into a :class:`MapBuilder` (source frame) and the first-piece
    (feature id, first centerline point) of each WOMD lane id's first piece (for traffic signals)."""
    msg = trajdata_proto.VectorizedMap()
    try:
        msg.ParseFromString(path.read_bytes())
    except Exception as err:  # protobuf raises DecodeError / RuntimeWarning subclasses
        raise FormatError(
            f"not a trajdata VectorizedMap protobuf (truncated?): {type(err).__name__}: {err}", path=path
        ) from None
    o = msg.shifted_origin
    origin = np.array([o.x, o.y, o.z], dtype=np.float64)
    builder = MapBuilder()
    used: set[int] = set()

    by_raw: dict[bytes, int] = {}

    def fid_of(raw: bytes) -> int:
        fid = by_raw.get(raw)
        if fid is not None:
            return fid
        key = raw.decode("utf-8", "replace")
        fid = feature_id(key)
        while fid in used:  # e.g. "N" and "N_0" in the same map
            key += "#"
            fid = feature_id(key)
        used.add(fid)
        by_raw[raw] = fid
        return fid

    def decode(poly: Any, what: str) -> np.ndarray:
        """``[n, 3]`` int64 mm offsets from the origin."""
        try:
            return trajdata_proto.decode_polyline_mm(poly)
        except ValueError as err:
            raise FormatError(f"{what}: {err}", path=path) from None

    def metres(mm: np.ndarray) -> np.ndarray:
        return mm * 1e-3 + origin

    first_piece: dict[str, tuple[int, np.ndarray]] = {}
    boundaries: list[tuple[int, np.ndarray, bool, bool]] = []  # (lane fid, mm, is_right, no_neighbour)
    lanes = 0
    for i, el in enumerate(msg.elements):
        kind = el.WhichOneof("element_data")
        eid = el.id.decode("utf-8", "replace")
        if kind == "road_lane":
            lane = el.road_lane
            fid = fid_of(el.id)
            pts = metres(decode(lane.center, f"element {i} ({eid}) center"))
            if pts.shape[0] == 0:
                continue
            builder.add(fid, MapFeatureKind.LANE, pts, subtype=0)
            lanes += 1
            base, _, piece = eid.partition("_")
            if not piece or piece == "0":
                first_piece.setdefault(base, (fid, pts[0].copy()))
            for rel, refs in (
                (MapRelation.ENTRY, lane.entry_lanes),
                (MapRelation.EXIT, lane.exit_lanes),
                (MapRelation.LEFT_NEIGHBOR, lane.adjacent_lanes_left),
                (MapRelation.RIGHT_NEIGHBOR, lane.adjacent_lanes_right),
            ):
                for ref in refs:
                    builder.connect(fid, fid_of(ref), rel)
            if lane.HasField("left_boundary") and len(lane.left_boundary.dx_mm):
                boundaries.append(
                    (
                        fid,
                        decode(lane.left_boundary, f"element {i} ({eid}) left boundary"),
                        False,
                        len(lane.adjacent_lanes_left) == 0,
                    )
                )
            if lane.HasField("right_boundary") and len(lane.right_boundary.dx_mm):
                boundaries.append(
                    (
                        fid,
                        decode(lane.right_boundary, f"element {i} ({eid}) right boundary"),
                        True,
                        len(lane.adjacent_lanes_right) == 0,
                    )
                )
        elif kind == "ped_crosswalk":
            pts = drop_closing_point(
                metres(decode(el.ped_crosswalk.polygon, f"element {i} ({eid}) crosswalk"))
            )
            if pts.shape[0]:
                builder.add(fid_of(el.id), MapFeatureKind.CROSSWALK, pts)
        elif kind == "road_area":
            pts = metres(decode(el.road_area.exterior_polygon, f"element {i} ({eid}) road area"))
            if pts.shape[0] > 1:
                builder.add(
                    fid_of(el.id),
                    MapFeatureKind.ROAD_EDGE,
                    close_ring(pts),
                    subtype=int(RoadEdgeType.BOUNDARY),
                )
    seen: dict[bytes, int] = {}
    for lane_fid, mm, is_right, no_neighbour in boundaries:
        key = mm.tobytes()
        if key in seen or mm[::-1].tobytes() in seen:
            continue
        seen[key] = lane_fid
        pts = metres(mm)
        bfid = -(4 * lane_fid + (2 if is_right else 1))
        if is_right and no_neighbour:
            builder.add(bfid, MapFeatureKind.ROAD_EDGE, pts, subtype=int(RoadEdgeType.BOUNDARY))
        else:
            builder.add(bfid, MapFeatureKind.ROAD_LINE, pts, subtype=int(RoadLineType.UNKNOWN))
    log.debug("%s: %d lanes, %d boundaries kept of %d", path, lanes, len(seen), len(boundaries))
    return builder, first_piece


def _read_signals(
    path: Path, num_steps: int, first_piece: dict[str, tuple[int, np.ndarray]]
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``[L]`` lane feature ids, ``[L, T]`` WOMD states, ``[L, 3]`` stop points (source frame)."""
    table = read_table(path, ArrowFile.FEATHER, ("lane_id", "scene_ts", "status"))
    if table.num_rows == 0:
        return None
    lanes, inverse = encode_strings(table.column("lane_id"), "lane_id", path)
    ts = table.column("scene_ts").to_numpy().astype(np.int64, copy=False)
    status = table.column("status").to_numpy().astype(np.int64, copy=False)
    keep = (ts >= 0) & (ts < num_steps)
    if not keep.all():
        log.warning("%s: %d traffic-light rows outside [0, %d) dropped", path, int((~keep).sum()), num_steps)
    lut = np.zeros(max(_TLS) + 2, np.int8)  # statuses outside trajdata's codes read as UNKNOWN (0)
    for k, v in _TLS.items():
        lut[k] = int(v)
    status = np.where((status >= 0) & (status < lut.size - 1), status, 0)
    states = np.zeros((len(lanes), num_steps), np.int8)
    states[inverse[keep], ts[keep]] = lut[status[keep]]
    lane_ids = np.zeros(len(lanes), np.int64)
    stops = np.zeros((len(lanes), 3))
    for j, lid in enumerate(lanes):
        if lid in first_piece:
            lane_ids[j], stops[j] = first_piece[lid]
        else:  # a lane the map lacks: lane_index becomes -1, stop point unknown (0, 0, 0)
            lane_ids[j] = feature_id(lid)
    return lane_ids, states, stops
