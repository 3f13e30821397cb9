"""Convert a SUMO ``.net.xml`` into WOMD-style map features.

Reads the network once (:func:`read_network`) into a :class:`SumoMap`: lane centrelines (normal and
junction-internal lanes, i.e. turn paths) with lane types, speed limits and connectivity; road lines
between lanes; road edges (the outline of the drivable area, junction corners included); crosswalk
polygons; stop signs; and the signalised links. :meth:`SumoMap.builder` then crops it around a centre
into a :class:`prosim.scene.MapBuilder` for one scene. All coordinates are metres in the SUMO network
frame (``sumo_network``).

Conventions taken from WOMD: lanes point in the driving direction; road edges keep the road on their
left (shapely exteriors counter-clockwise, holes clockwise); crosswalks are open polygons (last point
not repeated); a stop sign is one point beside the stop line of each lane it controls.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prosim.errors import FormatError
from prosim.scene import (
    LaneType,
    MapBuilder,
    MapFeatureKind,
    MapRelation,
    RoadEdgeType,
    RoadLineType,
    SignalState,
)

log = logging.getLogger(__name__)

#: SUMO link state character -> WOMD signal state (``dir`` l/L/t turns use the ARROW states when protected).
_STATE = {
    "r": SignalState.STOP,
    "y": SignalState.CAUTION,
    "u": SignalState.CAUTION,
    "G": SignalState.GO,
    "g": SignalState.GO,
    "s": SignalState.STOP,
    "o": SignalState.FLASHING_CAUTION,
    "O": SignalState.UNKNOWN,
}
_ARROW = {
    "r": SignalState.ARROW_STOP,
    "y": SignalState.ARROW_CAUTION,
    "u": SignalState.ARROW_CAUTION,
    "G": SignalState.ARROW_GO,
}


def signal_state_table(link_dirs: np.ndarray) -> np.ndarray:
    """``[L, 256]`` int8 lookup: WOMD state of link ``l`` for each SUMO state character (by ``ord``).

    Protected (``G``) and red / yellow phases of left turns map to the ARROW states, everything else
    to the plain ones; unknown characters give UNKNOWN.
    """
    plain = np.zeros(256, np.int8)
    arrow = np.zeros(256, np.int8)
    for ch, st in _STATE.items():
        plain[ord(ch)] = int(st)
        arrow[ord(ch)] = int(_ARROW.get(ch, st))
    is_left = np.isin(np.asarray(link_dirs), ["l", "L", "t"])
    return np.where(is_left[:, None], arrow[None, :], plain[None, :]).astype(np.int8)


@dataclass
class _Lane:
    sid: str
    edge: str
    index: int
    shape: np.ndarray  # [n, 2]
    width: float
    speed: float
    cls: str  # "vehicle" | "bike" | "ped" | "parking"
    internal: bool


@dataclass
class SumoMap:
    """A network's map features in the network frame, ready to crop into scenes.

    Attributes:
        lane_fid: SUMO lane id -> map feature id of every converted (vehicle or bike) lane.
        features: ``(feature_id, kind, points [n, 2], subtype, speed_limit)`` tuples.
        relations: ``(src_fid, dst_fid, MapRelation)`` tuples.
        links: signalised links ``(tls_id, link_index, lane_fid, dir, stop_point [2])`` where the lane
            is the junction-internal lane of the link and the stop point is the end of the incoming lane.
        tls_ids: the traffic lights.
        lane_shapes: SUMO lane id -> ``[n, 2]`` shape of every lane (including sidewalks, crossings).
    """

    features: list[tuple[int, MapFeatureKind, np.ndarray, int, float]] = field(default_factory=list)
    relations: list[tuple[int, int, MapRelation]] = field(default_factory=list)
    lane_fid: dict[str, int] = field(default_factory=dict)
    links: list[tuple[str, int, int, str, np.ndarray]] = field(default_factory=list)
    tls_ids: tuple[str, ...] = ()
    lane_shapes: dict[str, np.ndarray] = field(default_factory=dict)
    crossing_lanes: frozenset[str] = frozenset()
    _bbox: np.ndarray | None = None

    def bboxes(self) -> np.ndarray:
        """``[F, 4]`` (xmin, ymin, xmax, ymax) of every feature."""
        if self._bbox is None or len(self._bbox) != len(self.features):
            self._bbox = np.array(
                [
                    [p[:, 0].min(), p[:, 1].min(), p[:, 0].max(), p[:, 1].max()]
                    for _, _, p, _, _ in self.features
                ]
            ).reshape(-1, 4)
        return self._bbox

    def builder(self, centre: np.ndarray, radius: float) -> tuple[MapBuilder, set[int]]:
        """A :class:`MapBuilder` with the features whose bounding box comes within ``radius`` metres of
        ``centre`` (network frame), and the set of kept feature ids."""
        box = self.bboxes()
        cx, cy = float(centre[0]), float(centre[1])
        dx = np.maximum(np.maximum(box[:, 0] - cx, cx - box[:, 2]), 0.0)
        dy = np.maximum(np.maximum(box[:, 1] - cy, cy - box[:, 3]), 0.0)
        keep = np.flatnonzero(np.hypot(dx, dy) <= radius)
        mb = MapBuilder()
        kept: set[int] = set()
        for i in keep:
            fid, kind, pts, sub, speed = self.features[int(i)]
            mb.add(fid, kind, pts, subtype=sub, speed_limit=speed)
            kept.add(fid)
        for s, d, r in self.relations:
            if s in kept and d in kept:
                mb.connect(s, d, r)
        return mb, kept


def _shape(text: str | None, where: str) -> np.ndarray:
    if not text:
        raise FormatError("lane without a shape; expected 'x,y x,y ...'", path=where)
    pts = np.array([[float(v) for v in p.split(",")[:2]] for p in text.split()], dtype=np.float64)
    return pts


def _lane_class(elem: ET.Element, function: str) -> str:
    if function in ("crossing", "walkingarea"):
        return "ped"
    allow = (elem.get("allow") or "").split()
    if allow:
        if allow == ["pedestrian"]:
            return "ped"
        if allow == ["bicycle"]:
            return "bike"
        if allow == ["custom1"]:
            return "parking"
        if "passenger" not in allow and "bicycle" in allow:
            return "bike"
        return "vehicle" if "passenger" in allow else "ped"
    disallow = set((elem.get("disallow") or "").split())
    if "passenger" in disallow:
        return "bike" if "bicycle" not in disallow else "ped"
    return "vehicle"


def _left_normals(pts: np.ndarray) -> np.ndarray:
    """``[n, 2]`` unit left normals at the vertices of a polyline (averaged over adjacent segments)."""
    d = np.diff(pts, axis=0)
    seg = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    nseg = np.stack([-seg[:, 1], seg[:, 0]], axis=1)
    nv = np.zeros_like(pts)
    nv[:-1] += nseg
    nv[1:] += nseg
    return nv / np.maximum(np.linalg.norm(nv, axis=1, keepdims=True), 1e-9)


def offset_polyline(pts: np.ndarray, dist: float) -> np.ndarray:
    """Polyline shifted ``dist`` metres to its left (negative: right). ``pts`` ``[n, 2]``."""
    return pts + dist * _left_normals(pts)


def _resample(pts: np.ndarray, spacing: float = 1.0) -> np.ndarray:
    """Densify a polyline to points at most ``spacing`` metres apart (keeps the vertices)."""
    if len(pts) < 2:
        return pts
    out = [pts[:1]]
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / spacing)))
        t = np.arange(1, n + 1)[:, None] / n
        out.append(a + t * (b - a))
    return np.concatenate(out, axis=0)


def read_network(net_file: Path, freeway: bool = False, lane_spacing: float = 1.0) -> SumoMap:
    """Parse ``net_file`` into a :class:`SumoMap` (network frame, metres).

    Args:
        freeway: label travel lanes ``LaneType.FREEWAY`` (otherwise by edge type / speed > 24 m/s).
        lane_spacing: lane centrelines and road lines are densified to points this far apart.
    """
    try:
        root = ET.parse(net_file).getroot()
    except (ET.ParseError, OSError) as err:
        raise FormatError(f"not a readable SUMO network ({err})", path=net_file) from None
    lanes: dict[str, _Lane] = {}
    edges_of: dict[str, list[_Lane]] = {}
    edge_nodes: dict[str, tuple[str, str]] = {}
    edge_type: dict[str, str] = {}
    for e in root.iter("edge"):
        eid = e.get("id", "")
        func = e.get("function", "")
        edge_nodes[eid] = (e.get("from", ""), e.get("to", ""))
        edge_type[eid] = e.get("type", "")
        for ln in e.iter("lane"):
            lane = _Lane(
                ln.get("id", ""),
                eid,
                int(ln.get("index", "0")),
                _shape(ln.get("shape"), str(net_file)),
                float(ln.get("width", "3.2")),
                float(ln.get("speed", "13.9")),
                _lane_class(ln, func),
                func == "internal" or func in ("crossing", "walkingarea"),
            )
            if func == "crossing":
                lane.cls = "crossing"
            elif func == "walkingarea":
                lane.cls = "walkingarea"
            lanes[lane.sid] = lane
            edges_of.setdefault(eid, []).append(lane)
    smap = SumoMap()
    smap.lane_shapes = {k: v.shape for k, v in lanes.items()}
    smap.crossing_lanes = frozenset(k for k, v in lanes.items() if v.cls in ("crossing", "walkingarea"))
    next_id = 1

    def new_id() -> int:
        nonlocal next_id
        next_id += 1
        return next_id - 1

    # lanes ---------------------------------------------------------------------------------------
    for sid in sorted(lanes):
        lane = lanes[sid]
        if lane.cls not in ("vehicle", "bike") or len(lane.shape) < 2:
            continue
        fid = new_id()
        smap.lane_fid[sid] = fid
        is_fwy = freeway or "motorway" in edge_type.get(lane.edge, "") or lane.speed > 24.0
        ltype = (
            LaneType.BIKE_LANE
            if lane.cls == "bike"
            else (LaneType.FREEWAY if is_fwy else LaneType.SURFACE_STREET)
        )
        smap.features.append(
            (fid, MapFeatureKind.LANE, _resample(lane.shape, lane_spacing), int(ltype), lane.speed)
        )
    # connectivity -----------------------------------------------------------------------------------
    tls: set[str] = set()
    stop_lanes: dict[str, str] = {}
    for c in root.iter("connection"):
        src = f"{c.get('from')}_{c.get('fromLane')}"
        dst = c.get("via") or f"{c.get('to')}_{c.get('toLane')}"
        if src in smap.lane_fid and dst in smap.lane_fid:
            a, b = smap.lane_fid[src], smap.lane_fid[dst]
            smap.relations.append((a, b, MapRelation.EXIT))
            smap.relations.append((b, a, MapRelation.ENTRY))
        if c.get("tl") and c.get("via") and c.get("via") in smap.lane_fid and src in lanes:
            tl = c.get("tl", "")
            tls.add(tl)
            smap.links.append(
                (
                    tl,
                    int(c.get("linkIndex", "0")),
                    smap.lane_fid[c.get("via", "")],
                    c.get("dir", "s"),
                    lanes[src].shape[-1].copy(),
                )
            )
        if c.get("state") in ("s", "w") and src in smap.lane_fid and not src.startswith(":"):
            stop_lanes[src] = c.get("state", "s")
    smap.tls_ids = tuple(sorted(tls))
    # neighbours, road lines ---------------------------------------------------------------------------
    for eid in sorted(edges_of):
        if eid.startswith(":"):
            continue
        elanes = sorted(edges_of[eid], key=lambda ln: ln.index)
        drive = [ln for ln in elanes if ln.cls in ("vehicle", "bike", "parking")]
        for right, left in zip(drive[:-1], drive[1:]):
            if right.sid in smap.lane_fid and left.sid in smap.lane_fid:
                a, b = smap.lane_fid[right.sid], smap.lane_fid[left.sid]
                smap.relations.append((a, b, MapRelation.LEFT_NEIGHBOR))
                smap.relations.append((b, a, MapRelation.RIGHT_NEIGHBOR))
            if len(right.shape) == len(left.shape):
                line = 0.5 * (right.shape + left.shape)
            else:
                line = offset_polyline(right.shape, right.width / 2)
            same = right.cls == left.cls == "vehicle"
            ltype = RoadLineType.BROKEN_SINGLE_WHITE if same else RoadLineType.SOLID_SINGLE_WHITE
            smap.features.append(
                (
                    new_id(),
                    MapFeatureKind.ROAD_LINE,
                    _resample(line, 2.0 * lane_spacing),
                    int(ltype),
                    float("nan"),
                )
            )
    _centre_lines(smap, edges_of, edge_type, freeway, new_id, lane_spacing)
    # road edges: outline of all drivable lanes (incl. parking strips and junction shapes) -------------
    _road_edges(smap, lanes, root, new_id, lane_spacing)
    # crosswalks -------------------------------------------------------------------------------------
    for sid in sorted(lanes):
        lane = lanes[sid]
        if lane.cls != "crossing" or len(lane.shape) < 2:
            continue
        a, b = lane.shape[0], lane.shape[-1]
        nrm = _left_normals(np.stack([a, b]))[0] * lane.width / 2
        poly = np.stack([a + nrm, b + nrm, b - nrm, a - nrm])
        smap.features.append((new_id(), MapFeatureKind.CROSSWALK, poly, 0, float("nan")))
    # stop signs -------------------------------------------------------------------------------------
    for sid in sorted(stop_lanes):
        lane = lanes[sid]
        end = lane.shape[-1]
        right = -_left_normals(lane.shape[-2:])[-1]
        fid = new_id()
        smap.features.append(
            (fid, MapFeatureKind.STOP_SIGN, (end + right * (lane.width / 2 + 0.6))[None, :], 0, float("nan"))
        )
        smap.relations.append((fid, smap.lane_fid[sid], MapRelation.STOP_CONTROLS))
    return smap


def _centre_lines(
    smap: SumoMap,
    edges_of: dict[str, list[_Lane]],
    edge_type: dict[str, str],
    freeway: bool,
    new_id,
    spacing: float,
) -> None:  # type: ignore[no-untyped-def]
    """Yellow centre lines where an edge's leftmost lane borders an opposite-direction lane.

    The left boundary of each normal edge's leftmost drivable lane is a candidate; it becomes a
    centre line when its midpoint lies within 0.6 m of another edge's candidate running the other
    way. Candidates are taken longest first and one whose midpoint is already covered by an emitted
    centre line is dropped, so every boundary is drawn once (also where turn pockets split edges).
    """
    from scipy.spatial import cKDTree

    cand = []
    for eid in sorted(edges_of):
        if eid.startswith(":"):
            continue
        drive = [ln for ln in sorted(edges_of[eid], key=lambda ln: ln.index) if ln.cls in ("vehicle", "bike")]
        if not drive or len(drive[-1].shape) < 2:
            continue
        top = drive[-1]
        line = _resample(offset_polyline(top.shape, top.width / 2), 1.0)
        if len(line) < 2:
            continue
        d = np.diff(line, axis=0)
        d = np.concatenate([d, d[-1:]], axis=0)
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        cand.append((eid, line, d))
    if len(cand) < 2:
        return
    pts = np.concatenate([c[1] for c in cand])
    dirs = np.concatenate([c[2] for c in cand])
    owner = np.concatenate([np.full(len(c[1]), k) for k, c in enumerate(cand)])
    tree = cKDTree(pts)
    order = sorted(range(len(cand)), key=lambda k: (-len(cand[k][1]), cand[k][0]))
    emitted: list[np.ndarray] = []
    for k in order:
        eid, line, d = cand[k]
        mid = len(line) // 2
        near = tree.query_ball_point(line[mid], 0.6)
        opposite = [j for j in near if owner[j] != k and float(dirs[j] @ d[mid]) < -0.8]
        if not opposite:
            continue
        if emitted and cKDTree(np.concatenate(emitted)).query(line[mid])[0] < 0.6:
            continue
        emitted.append(line)
        fwy = freeway or "motorway" in edge_type.get(eid, "")
        ltype = RoadLineType.SOLID_SINGLE_YELLOW if fwy else RoadLineType.SOLID_DOUBLE_YELLOW
        smap.features.append(
            (new_id(), MapFeatureKind.ROAD_LINE, _resample(line, 2.0 * spacing), int(ltype), float("nan"))
        )


def _road_edges(smap: SumoMap, lanes: dict[str, _Lane], root: ET.Element, new_id, spacing: float) -> None:  # type: ignore[no-untyped-def]
    try:
        import shapely
        from shapely.geometry import LineString, Polygon
        from shapely.ops import unary_union
    except ImportError:  # pragma: no cover - shapely is a dependency of the sumo extra path
        log.warning("shapely is not installed; synthesised maps have no road edges")
        return
    polys = []
    for lane in lanes.values():
        if lane.cls in ("vehicle", "bike", "parking") and len(lane.shape) >= 2:
            ls = LineString(lane.shape)
            if ls.length > 0.05:
                polys.append(ls.buffer(lane.width / 2 + 0.05, cap_style="flat", join_style="round"))
    for j in root.iter("junction"):
        if j.get("type") in ("internal", "dead_end") or not j.get("shape"):
            continue
        inc = (j.get("incLanes") or "").split()
        if not any(lanes[i].cls == "vehicle" for i in inc if i in lanes):
            continue
        pts = _shape(j.get("shape"), "junction")
        if len(pts) >= 3:
            poly = Polygon(pts).buffer(0)
            # the junction shape includes the sidewalk corners; remove the walking areas from it
            polys.append(poly)
    walk = [
        Polygon(ln.shape).buffer(0)
        if ln.cls == "walkingarea" and len(ln.shape) >= 3
        else LineString(ln.shape).buffer(ln.width / 2, cap_style="flat")
        for ln in lanes.values()
        if ln.cls in ("walkingarea", "ped") and len(ln.shape) >= 2
    ]
    if not polys:
        return
    area = unary_union(polys).buffer(0.3).buffer(-0.3)
    if walk:
        area = area.difference(unary_union(walk).buffer(0.05))
    area = shapely.simplify(area, 0.05)
    geoms = list(getattr(area, "geoms", [area]))
    for g in geoms:
        if g.is_empty or g.area < 4.0:
            continue
        g = shapely.geometry.polygon.orient(g, sign=1.0)  # exterior CCW, holes CW: road on the left
        for ring in [g.exterior, *g.interiors]:
            pts = np.asarray(ring.coords)[:, :2]
            if len(pts) >= 3:
                smap.features.append(
                    (
                        new_id(),
                        MapFeatureKind.ROAD_EDGE,
                        _resample(pts, 2.0 * spacing),
                        int(RoadEdgeType.BOUNDARY),
                        float("nan"),
                    )
                )
