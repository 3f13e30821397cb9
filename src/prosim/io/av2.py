"""Reader for Argoverse 2 motion-forecasting scenarios (``scenario_<id>.parquet`` + map JSON).

A scenario directory holds ``scenario_<id>.parquet`` (one row per (track_id, timestep): observed,
object_type, object_category, position_x/y, heading, velocity_x/y, scenario_id, focal_track_id,
city, ...) and ``log_map_archive_<id>.json`` (``lane_segments``, ``pedestrian_crossings``,
``drivable_areas``). :class:`AV2Reader` accepts the scenario directory, the parquet file, or a
directory of scenario directories.

Translation:

* 110 steps at 10 Hz (``dt`` = 0.1 s), ``current_index`` = 49 (5 s of history). A step is valid iff
  the track has a row there. Positions are 2-D (z = 0); headings are wrapped.
* Types: vehicle, bus -> VEHICLE; pedestrian -> PEDESTRIAN; cyclist, motorcyclist -> CYCLIST;
  static, background, construction, riderless_bicycle, unknown -> OTHER.
* AV2 stores **no box sizes**; every track gets the nominal (length, width, height) of its type
  (:data:`NOMINAL_SIZE`, metres), constant over time.
* The track ``"AV"`` is the SDC; the focal track (``focal_track_id``, category 3) is
  ``tracks_to_predict``; SCORED tracks (category 2) are ``objects_of_interest``.
* Lane segments become LANE features (lane type VEHICLE / BUS -> SURFACE_STREET, BIKE -> BIKE_LANE;
  speed limit unknown). The centerline is the file's ``centerline`` when given, else derived from the
  left / right boundaries (both resampled to the same number of points by arc length, then averaged);
  a given centerline with z = 0 everywhere takes its z from the boundaries.
  Connectivity: predecessors -> ENTRY, successors -> EXIT, left / right neighbours.
* Lane boundaries with a paint mark become ROAD_LINE features with the WOMD subtype of the mark
  (shared boundaries are kept once; ``NONE`` marks are not lines and are skipped); their ids are
  ``-(4 * lane_id + 1)`` (left) / ``-(4 * lane_id + 2)`` (right).
* Pedestrian crossings are CROSSWALK polygons (edge1 then edge2 reversed). Drivable-area outlines are
  closed ROAD_EDGE (BOUNDARY) rings -- AV2 has no separate road-edge layer.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pyarrow as pa

from prosim.errors import FormatError
from prosim.io._common import (
    close_ring,
    dataset_dirs,
    first_appearance,
    malformed_input,
    read_json,
    xyz_points,
)
from prosim.io._tables import MAX_STEPS, ArrowFile, TrackRows, encode_strings, read_table
from prosim.io.registry import SceneReader, register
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
    make_scene,
)

log = logging.getLogger(__name__)

NUM_STEPS = 110
CURRENT_INDEX = 49
DT = 0.1
AV_ID = "AV"
_COLUMNS = (
    "track_id",
    "object_type",
    "object_category",
    "timestep",
    "position_x",
    "position_y",
    "heading",
    "velocity_x",
    "velocity_y",
)
_TYPES = {
    "vehicle": AgentType.VEHICLE,
    "bus": AgentType.VEHICLE,
    "pedestrian": AgentType.PEDESTRIAN,
    "cyclist": AgentType.CYCLIST,
    "motorcyclist": AgentType.CYCLIST,
}
#: nominal (length, width, height) in metres per AV2 object type (AV2 has no box sizes)
NOMINAL_SIZE: dict[str, tuple[float, float, float]] = {
    "vehicle": (4.5, 2.0, 1.6),
    "bus": (12.0, 2.6, 3.2),
    "pedestrian": (0.6, 0.6, 1.7),
    "cyclist": (1.8, 0.7, 1.7),
    "motorcyclist": (2.0, 0.8, 1.6),
    "riderless_bicycle": (1.8, 0.6, 1.1),
    "static": (1.0, 1.0, 1.0),
    "background": (1.0, 1.0, 1.0),
    "construction": (1.0, 1.0, 1.0),
    "unknown": (1.0, 1.0, 1.0),
}
_LANE_TYPES = {"VEHICLE": LaneType.SURFACE_STREET, "BUS": LaneType.SURFACE_STREET, "BIKE": LaneType.BIKE_LANE}
_MARKS = {
    "DASHED_WHITE": RoadLineType.BROKEN_SINGLE_WHITE,
    "SOLID_WHITE": RoadLineType.SOLID_SINGLE_WHITE,
    "DOUBLE_SOLID_WHITE": RoadLineType.SOLID_DOUBLE_WHITE,
    "DASH_SOLID_WHITE": RoadLineType.SOLID_DOUBLE_WHITE,
    "SOLID_DASH_WHITE": RoadLineType.SOLID_DOUBLE_WHITE,
    "DOUBLE_DASH_WHITE": RoadLineType.BROKEN_SINGLE_WHITE,
    "DASHED_YELLOW": RoadLineType.BROKEN_SINGLE_YELLOW,
    "DOUBLE_DASH_YELLOW": RoadLineType.BROKEN_DOUBLE_YELLOW,
    "SOLID_YELLOW": RoadLineType.SOLID_SINGLE_YELLOW,
    "DOUBLE_SOLID_YELLOW": RoadLineType.SOLID_DOUBLE_YELLOW,
    "DASH_SOLID_YELLOW": RoadLineType.PASSING_DOUBLE_YELLOW,
    "SOLID_DASH_YELLOW": RoadLineType.PASSING_DOUBLE_YELLOW,
    "SOLID_BLUE": RoadLineType.UNKNOWN,
    "UNKNOWN": RoadLineType.UNKNOWN,
}


def _scenario_files(d: Path) -> tuple[Path, Path | None]:
    parquets = sorted(d.glob("scenario_*.parquet"))
    if not parquets:
        raise FormatError("no scenario_*.parquet in the scenario directory", path=d)
    return parquets[0], None


def _map_file(parquet: Path) -> Path:
    sid = parquet.stem[len("scenario_") :]
    exact = parquet.parent / f"log_map_archive_{sid}.json"
    if exact.is_file():
        return exact
    others = sorted(parquet.parent.glob("log_map_archive_*.json"))
    if len(others) == 1:
        return others[0]
    raise FormatError("missing AV2 map file for this scenario", path=exact)


def _is_scenario_dir(p: Path) -> bool:
    return p.is_dir() and any(p.glob("scenario_*.parquet"))


@register
class AV2Reader(SceneReader):
    """Argoverse 2 motion-forecasting scenarios (scenario dir, parquet, or a dir of scenario dirs)."""

    name: ClassVar[str] = "av2"
    suffixes: ClassVar[tuple[str, ...]] = (".parquet",)
    priority: ClassVar[int] = 40

    @classmethod
    def detect(cls, path: Path) -> bool:
        path = Path(path)
        if path.is_file():
            return path.name.startswith("scenario_") and path.suffix == ".parquet"
        return any(dataset_dirs(path, _is_scenario_dir))

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        p = Path(path)
        if p.is_file():
            self._files = [p]
        elif p.is_dir():
            self._files = [_scenario_files(q)[0] for q in dataset_dirs(p, _is_scenario_dir)]
            if not self._files:
                raise FormatError("no AV2 scenario directories (scenario_*.parquet)", path=p)
        else:
            raise FormatError("no such file or directory; expected an AV2 scenario", path=p)

    def __len__(self) -> int:
        return len(self._files)

    def scenario_id(self, index: int) -> str | None:
        return self._files[index].stem[len("scenario_") :]

    def load(self, index: int) -> Scene:
        parquet = self._files[index]
        map_path = _map_file(parquet)
        table = read_table(parquet, ArrowFile.PARQUET, _COLUMNS)
        static_map = read_json(map_path, "map")
        with malformed_input(map_path, "not an AV2 map archive"):
            builder = _map(static_map, map_path)
        with malformed_input(parquet, "malformed AV2 scenario", also=(pa.ArrowException,)):
            scene = _scene(table, parquet, builder)
        return scene


def _first(table: pa.Table, name: str) -> str | None:
    if name not in table.column_names or table.num_rows == 0:
        return None
    v = table.column(name)[0].as_py()
    return None if v is None else str(v)


def _scene(table: pa.Table, path: Path, builder: MapBuilder) -> Scene:
    if table.num_rows == 0:
        raise FormatError("scenario has no rows", path=path)
    track_vals, track_codes = encode_strings(table.column("track_id"), "track_id", path)
    type_vals, type_codes = encode_strings(table.column("object_type"), "object_type", path)
    ts = table.column("timestep").to_numpy().astype(np.int64)
    declared = 0
    if "num_timestamps" in table.column_names:
        declared = int(table.column("num_timestamps")[0].as_py() or 0)
    num_steps = min(max(NUM_STEPS, declared), MAX_STEPS)
    bad = (ts < 0) | (ts >= num_steps)
    if bad.any():
        raise FormatError(f"timestep {int(ts[bad][0])} outside [0, {num_steps}) (num_timestamps)", path=path)
    present, _, slot = first_appearance(track_codes)  # tracks in order of first appearance
    a = present.size
    ids = [track_vals[c] for c in present]
    rows = TrackRows(
        slot, ts, ids, num_steps, path, track_label="track", track_column="track_id", step_column="timestep"
    )
    rows.check_unique()
    cols = {
        name: rows.column(table, name)
        for name in ("position_x", "position_y", "heading", "velocity_x", "velocity_y")
    }
    valid = rows.valid()
    pos = rows.dense(cols["position_x"], cols["position_y"], channels=3)
    head = rows.dense(cols["heading"])
    vel = rows.dense(cols["velocity_x"], cols["velocity_y"])
    type_of_track = np.zeros(a, np.int64)
    type_of_track[slot] = type_codes
    names = [type_vals[c].lower() for c in type_of_track]
    types = np.array([int(_TYPES.get(n, AgentType.OTHER)) for n in names], np.int8)
    size = np.array([NOMINAL_SIZE.get(n, NOMINAL_SIZE["unknown"]) for n in names], np.float64)
    category = np.zeros(a, np.int64)
    category[slot] = table.column("object_category").to_numpy().astype(np.int64)
    if AV_ID in ids:
        sdc = ids.index(AV_ID)
    else:
        raise FormatError(f"no track {AV_ID!r} (the autonomous vehicle); expected one", path=path)
    focal = _first(table, "focal_track_id")
    ttp = [ids.index(focal)] if focal in ids else np.flatnonzero(category == 3).tolist()
    ooi = [i for i in np.flatnonzero(category == 2).tolist() if i not in ttp]
    sid = _first(table, "scenario_id") or path.stem[len("scenario_") :]
    city = _first(table, "city") or "unknown"
    return make_scene(
        scenario_id=sid,
        agent_ids=ids,
        agent_types=types,
        position=pos,
        heading=head,
        velocity=vel,
        size=size,
        valid=valid,
        current_index=CURRENT_INDEX,
        sdc_index=sdc,
        source=SceneSource("av2", str(path), None),
        frame_name=f"av2_city:{city}",
        map_builder=builder,
        tracks_to_predict=ttp,
        objects_of_interest=ooi,
        dt=DT,
    )


def _pts(points: Any, where: str, path: Path) -> np.ndarray:
    out = xyz_points(points, where, path)
    if not np.isfinite(out).all():
        raise FormatError("non-finite coordinates", path=path, field=where)
    return out


def _resample(line: np.ndarray, n: int) -> np.ndarray:
    """``[n, 3]`` points evenly spaced by arc length along ``line`` ``[m, 3]``."""
    if line.shape[0] == 1:
        return np.repeat(line, n, axis=0)
    seg = np.linalg.norm(np.diff(line[:, :2], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(line[:1], n, axis=0)
    q = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(q, s, line[:, k]) for k in range(3)], axis=1)


def centerline_from_boundaries(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Centerline ``[n, 3]`` of a lane from its left ``[l, 3]`` and right ``[r, 3]`` boundaries.

    Both are resampled to ``n = max(l, r, 2)`` points by arc length and averaged pointwise.
    """
    n = max(left.shape[0], right.shape[0], 2)
    return 0.5 * (_resample(left, n) + _resample(right, n))


def _map(m: Mapping[str, Any], path: Path) -> MapBuilder:
    b = MapBuilder()
    seen: set[bytes] = set()
    for key, lane in (m.get("lane_segments") or {}).items():
        lid = int(lane.get("id", key))
        where = f"lane_segments[{key}]"
        left = _pts(lane["left_lane_boundary"], f"{where}.left_lane_boundary", path)
        right = _pts(lane["right_lane_boundary"], f"{where}.right_lane_boundary", path)
        if lane.get("centerline"):
            center = _pts(lane["centerline"], f"{where}.centerline", path)
            if not center[:, 2].any() and (left[:, 2].any() or right[:, 2].any()):
                # some archives write centerlines with z = 0: take the height from the boundaries
                derived = centerline_from_boundaries(left, right)
                s_c = np.linspace(0.0, 1.0, center.shape[0])
                center[:, 2] = np.interp(s_c, np.linspace(0.0, 1.0, derived.shape[0]), derived[:, 2])
        else:
            center = centerline_from_boundaries(left, right)
        b.add(
            lid,
            MapFeatureKind.LANE,
            center,
            subtype=int(_LANE_TYPES.get(str(lane.get("lane_type", "")).upper(), LaneType.UNDEFINED)),
        )
        for ref in lane.get("predecessors") or []:
            b.connect(lid, int(ref), MapRelation.ENTRY)
        for ref in lane.get("successors") or []:
            b.connect(lid, int(ref), MapRelation.EXIT)
        for field, rel in (
            ("left_neighbor_id", MapRelation.LEFT_NEIGHBOR),
            ("right_neighbor_id", MapRelation.RIGHT_NEIGHBOR),
        ):
            if lane.get(field) is not None:
                b.connect(lid, int(lane[field]), rel)
        for side, pts, mark in (
            (1, left, lane.get("left_lane_mark_type")),
            (2, right, lane.get("right_lane_mark_type")),
        ):
            mark = str(mark or "NONE").upper()
            if mark == "NONE":
                continue
            k1 = np.round(pts * 100).astype(np.int64).tobytes()
            k2 = np.round(pts[::-1] * 100).astype(np.int64).tobytes()
            if k1 in seen or k2 in seen:
                continue
            seen.add(k1)
            b.add(
                -(4 * lid + side),
                MapFeatureKind.ROAD_LINE,
                pts,
                subtype=int(_MARKS.get(mark, RoadLineType.UNKNOWN)),
            )
    for key, xing in (m.get("pedestrian_crossings") or {}).items():
        e1 = _pts(xing["edge1"], f"pedestrian_crossings[{key}].edge1", path)
        e2 = _pts(xing["edge2"], f"pedestrian_crossings[{key}].edge2", path)
        b.add(int(xing.get("id", key)), MapFeatureKind.CROSSWALK, np.concatenate([e1, e2[::-1]], axis=0))
    for key, area in (m.get("drivable_areas") or {}).items():
        ring = close_ring(_pts(area["area_boundary"], f"drivable_areas[{key}].area_boundary", path))
        b.add(int(area.get("id", key)), MapFeatureKind.ROAD_EDGE, ring, subtype=int(RoadEdgeType.BOUNDARY))
    return b
