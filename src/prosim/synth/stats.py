"""Behaviour statistics of a corpus of scenes (``prosim synth --stats DIR``).

Everything is measured from the scenes themselves (scene frame, metres, seconds), so the same
statistics apply to any source, not only to synthesised scenes:

* turns: vehicles whose heading changes by more than 45 degrees over their valid steps (left: CCW);
* lane changes: a vehicle's matched lane (nearest lane centreline point with a direction within 40
  degrees) switches to the lane's LEFT/RIGHT neighbour and stays there for 1 s;
* stops at red: a vehicle slower than 0.5 m/s within 12 m behind a stop point whose signal is STOP /
  ARROW_STOP / FLASHING_STOP at that step;
* starts from a stop: slower than 0.3 m/s, then faster than 3 m/s later in the scene;
* parked cars: vehicles that never move (< 0.2 m/s, < 0.5 m displacement) more than 1.2 m from
  every lane centreline;
* pedestrians on crosswalks: pedestrians whose centre lies inside a crosswalk polygon at some step;
* speed and acceleration ranges (acceleration from speed differences between consecutive valid steps);
* vehicle-vehicle box overlaps: share of valid vehicle agent-steps whose box overlaps another valid
  vehicle's box by more than ``overlap_area`` square metres.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass, field

import numpy as np

from prosim.scene import AgentType, MapFeatureKind, MapRelation, Scene, SignalState, wrap_angle

_STOP_STATES = (SignalState.STOP, SignalState.ARROW_STOP, SignalState.FLASHING_STOP)


def box_corners(xy: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """``[..., 4, 2]`` corners of boxes centred at ``xy`` ``[..., 2]`` (metres) with ``heading`` radians."""
    c, s = np.cos(heading), np.sin(heading)
    fx, fy = c * length / 2, s * length / 2
    lx, ly = -s * width / 2, c * width / 2
    signs = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], dtype=np.float64)
    dx = signs[:, 0] * fx[..., None] + signs[:, 1] * lx[..., None]
    dy = signs[:, 0] * fy[..., None] + signs[:, 1] * ly[..., None]
    return np.stack([xy[..., 0, None] + dx, xy[..., 1, None] + dy], axis=-1)


def overlapping_steps(scene: Scene, min_area: float = 0.5) -> tuple[int, int]:
    """(valid vehicle agent-steps, those overlapping another vehicle by more than ``min_area`` m^2)."""
    import shapely

    ag = scene.agents
    veh = np.flatnonzero(ag.types == AgentType.VEHICLE)
    if veh.size < 2:
        return int(ag.valid[veh].sum()), 0
    pos = ag.position[veh, :, :2].astype(np.float64)
    head = ag.heading[veh].astype(np.float64)
    size = ag.size[veh].astype(np.float64)
    valid = ag.valid[veh]
    radius = 0.5 * np.hypot(size[..., 0], size[..., 1])  # [V, T]
    i, j = np.triu_indices(veh.size, k=1)
    both = valid[i] & valid[j]  # [pairs, T]
    dist = np.linalg.norm(pos[i] - pos[j], axis=-1)
    close = both & (dist < radius[i] + radius[j])
    pi_, ti = np.nonzero(close)
    over = np.zeros(valid.shape, bool)
    if pi_.size:
        a, b = i[pi_], j[pi_]
        ca = box_corners(pos[a, ti], head[a, ti], size[a, ti, 0], size[a, ti, 1])
        cb = box_corners(pos[b, ti], head[b, ti], size[b, ti, 0], size[b, ti, 1])
        area = shapely.area(shapely.intersection(shapely.polygons(ca), shapely.polygons(cb)))
        hit = area > min_area
        over[a[hit], ti[hit]] = True
        over[b[hit], ti[hit]] = True
    return int(valid.sum()), int((over & valid).sum())


@dataclass
class CorpusStats:
    """Counts and ranges over a corpus (see the module docstring for the definitions)."""

    scenes: int = 0
    agents: dict[str, int] = field(default_factory=dict)
    left_turns: int = 0
    right_turns: int = 0
    lane_changes: int = 0
    stops_at_red: int = 0
    starts_from_stop: int = 0
    parked_cars: int = 0
    pedestrians_on_crosswalks: int = 0
    speed_range: tuple[float, float] = (float("inf"), float("-inf"))
    accel_range: tuple[float, float] = (float("inf"), float("-inf"))
    vehicle_steps: int = 0
    overlap_steps: int = 0
    max_vehicle_heading_step: float = 0.0

    @property
    def overlap_rate(self) -> float:
        return self.overlap_steps / max(self.vehicle_steps, 1)

    def missing_behaviours(self) -> list[str]:
        """Names of the behaviours with a zero count."""
        keys = (
            "left_turns",
            "right_turns",
            "lane_changes",
            "stops_at_red",
            "starts_from_stop",
            "parked_cars",
            "pedestrians_on_crosswalks",
        )
        return [k for k in keys if getattr(self, k) == 0]

    def as_dict(self) -> dict:
        d = asdict(self)
        d["overlap_rate"] = self.overlap_rate
        d["missing_behaviours"] = self.missing_behaviours()
        return d


def _lane_match(scene: Scene, pos: np.ndarray, head: np.ndarray, max_dist: float = 2.5) -> np.ndarray:
    """``[N]`` map feature index of the lane matched to each pose (-1: none within ``max_dist`` m)."""
    from scipy.spatial import cKDTree

    m = scene.map
    lanes = m.indices_of(MapFeatureKind.LANE)
    if lanes.size == 0 or pos.shape[0] == 0:
        return np.full(pos.shape[0], -1)
    pts, feat, dirs = [], [], []
    for f in lanes:
        p = m.polyline(int(f))[:, :2].astype(np.float64)
        if len(p) < 2:
            continue
        d = np.diff(p, axis=0)
        d = np.concatenate([d, d[-1:]], axis=0)
        pts.append(p)
        dirs.append(np.arctan2(d[:, 1], d[:, 0]))
        feat.append(np.full(len(p), f))
    P, D, Fi = np.concatenate(pts), np.concatenate(dirs), np.concatenate(feat)
    tree = cKDTree(P)
    k = min(12, len(P))
    dist, nn = tree.query(pos, k=k)
    dist, nn = dist.reshape(len(pos), k), nn.reshape(len(pos), k)
    aligned = np.abs(wrap_angle(D[nn] - head[:, None])) < np.radians(40)
    score = np.where(aligned & (dist < max_dist), dist, np.inf)
    best = np.argmin(score, axis=1)
    out = Fi[nn[np.arange(len(pos)), best]]
    return np.where(np.isfinite(score[np.arange(len(pos)), best]), out, -1)


def _point_in_polys(points: np.ndarray, polys: list[np.ndarray]) -> np.ndarray:
    """``[N]`` bool: point inside any polygon (shapely vectorised)."""
    import shapely

    if not polys or not len(points):
        return np.zeros(len(points), bool)
    union = shapely.union_all([shapely.Polygon(p) for p in polys if len(p) >= 3])
    return shapely.contains_xy(union, points[:, 0], points[:, 1])


def scene_stats(scene: Scene, stats: CorpusStats, overlap_area: float = 0.5) -> None:
    """Add ``scene``'s behaviours to ``stats``."""
    ag, m = scene.agents, scene.map
    stats.scenes += 1
    for k, v in ag.counts_by_type().items():
        stats.agents[k] = stats.agents.get(k, 0) + v
    veh = ag.types == AgentType.VEHICLE
    valid = ag.valid
    speed = np.linalg.norm(ag.velocity, axis=-1)
    dt = scene.dt
    both = valid[:, 1:] & valid[:, :-1]
    if valid.any():
        lo, hi = stats.speed_range
        stats.speed_range = (min(lo, float(speed[valid].min())), max(hi, float(speed[valid].max())))
    if both.any():
        acc = (speed[:, 1:] - speed[:, :-1]) / dt
        lo, hi = stats.accel_range
        stats.accel_range = (
            min(lo, float(acc[both & veh[:, None]].min(initial=np.inf))),
            max(hi, float(acc[both & veh[:, None]].max(initial=-np.inf))),
        )
        dh = np.abs(wrap_angle(ag.heading[:, 1:] - ag.heading[:, :-1]))
        sel = both & veh[:, None]
        if sel.any():
            stats.max_vehicle_heading_step = max(stats.max_vehicle_heading_step, float(dh[sel].max()))
    # turns: net heading change between the first and last valid steps, moving vehicles only
    n_valid = valid.sum(axis=1)
    first = np.argmax(valid, axis=1)
    last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)
    rows = np.arange(ag.num_agents)
    dist = np.linalg.norm(ag.position[rows, last, :2] - ag.position[rows, first, :2], axis=1)
    unwrapped = np.cumsum(np.where(both, wrap_angle(ag.heading[:, 1:] - ag.heading[:, :-1]), 0.0), axis=1)
    total_turn = unwrapped[:, -1] if unwrapped.shape[1] else np.zeros(ag.num_agents)
    turning = veh & (n_valid >= 20) & (dist > 10.0)
    stats.left_turns += int((turning & (total_turn > np.radians(45))).sum())
    stats.right_turns += int((turning & (total_turn < -np.radians(45))).sum())
    # starts from a stop
    stopped = valid & (speed < 0.3)
    first_stop = np.where(stopped.any(axis=1), np.argmax(stopped, axis=1), valid.shape[1])
    later_fast = (valid & (speed > 3.0) & (np.arange(valid.shape[1])[None, :] > first_stop[:, None])).any(
        axis=1
    )
    stats.starts_from_stop += int((veh & later_fast).sum())
    # lane matching for lane changes and parked cars
    vi = np.flatnonzero(veh)
    if vi.size:
        sel = valid[vi]
        a_idx, t_idx = np.nonzero(sel)
        lane = np.full(sel.shape, -1)
        lane[a_idx, t_idx] = _lane_match(
            scene,
            ag.position[vi[a_idx], t_idx, :2].astype(np.float64),
            ag.heading[vi[a_idx], t_idx].astype(np.float64),
        )
        nbr = set()
        for rel in (MapRelation.LEFT_NEIGHBOR, MapRelation.RIGHT_NEIGHBOR):
            e = m.edges[m.edge_relations == rel]
            nbr.update(map(tuple, e.tolist()))
        hold = max(1, int(round(1.0 / dt)))
        for r in range(len(vi)):
            seq = lane[r][lane[r] >= 0]
            if seq.size < 2 * hold:
                continue
            change = np.flatnonzero(seq[1:] != seq[:-1])
            for c in change:
                a, b = int(seq[c]), int(seq[c + 1])
                if (a, b) in nbr and (seq[c + 1 : c + 1 + hold] == b).all() and c + 1 >= hold:
                    stats.lane_changes += 1
        moved = np.linalg.norm(ag.position[vi, last[vi], :2] - ag.position[vi, first[vi], :2], axis=1)
        still = (np.where(sel, speed[vi], 0.0).max(axis=1) < 0.2) & (moved < 0.5) & (n_valid[vi] >= 10)
        near = np.zeros(sel.shape, bool)
        near[a_idx, t_idx] = (
            _lane_match(
                scene,
                ag.position[vi[a_idx], t_idx, :2].astype(np.float64),
                ag.heading[vi[a_idx], t_idx].astype(np.float64),
                1.2,
            )
            >= 0
        )
        off_lane = ~near.any(axis=1)
        stats.parked_cars += int((still & off_lane).sum())
    # stops at red
    sig = scene.signals
    if sig.num_lanes and vi.size:
        red = np.isin(sig.states, [int(s) for s in _STOP_STATES])  # [L, T]
        sp = sig.stop_points[:, :2].astype(np.float64)
        stopped_at = np.zeros(ag.num_agents, bool)
        for t in range(valid.shape[1]):
            cars = vi[valid[vi, t] & (speed[vi, t] < 0.5)]
            if cars.size == 0 or not red[:, t].any():
                continue
            p = ag.position[cars, t, :2].astype(np.float64)
            h = ag.heading[cars, t].astype(np.float64)
            rel = sp[None, red[:, t]] - p[:, None]
            ahead = rel[..., 0] * np.cos(h)[:, None] + rel[..., 1] * np.sin(h)[:, None]
            side = np.abs(-rel[..., 0] * np.sin(h)[:, None] + rel[..., 1] * np.cos(h)[:, None])
            hit = ((ahead > -1.0) & (ahead < 12.0) & (side < 2.0)).any(axis=1)
            stopped_at[cars[hit]] = True
        stats.stops_at_red += int(stopped_at.sum())
    # pedestrians on crosswalks
    peds = np.flatnonzero(ag.types == AgentType.PEDESTRIAN)
    cws = [m.polyline(int(f))[:, :2].astype(np.float64) for f in m.indices_of(MapFeatureKind.CROSSWALK)]
    if peds.size and cws:
        pa, pt = np.nonzero(valid[peds])
        inside = _point_in_polys(ag.position[peds[pa], pt, :2].astype(np.float64), cws)
        stats.pedestrians_on_crosswalks += int(np.unique(pa[inside]).size)
    n, o = overlapping_steps(scene, overlap_area)
    stats.vehicle_steps += n
    stats.overlap_steps += o


def corpus_stats(scenes: Iterable[Scene], overlap_area: float = 0.5) -> CorpusStats:
    """:class:`CorpusStats` over ``scenes``."""
    stats = CorpusStats()
    for scene in scenes:
        scene_stats(scene, stats, overlap_area)
    return stats


def format_stats(stats: CorpusStats) -> str:
    """Human-readable multi-line summary."""
    d = stats.as_dict()
    lines = [f"scenes: {stats.scenes}", f"agents: {stats.agents}"]
    for k in (
        "left_turns",
        "right_turns",
        "lane_changes",
        "stops_at_red",
        "starts_from_stop",
        "parked_cars",
        "pedestrians_on_crosswalks",
    ):
        lines.append(f"{k}: {d[k]}")
    lines.append(f"speed range: {stats.speed_range[0]:.2f} .. {stats.speed_range[1]:.2f} m/s")
    lines.append(
        f"vehicle acceleration range: {stats.accel_range[0]:.2f} .. {stats.accel_range[1]:.2f} m/s^2"
    )
    lines.append(f"max vehicle heading change per step: {stats.max_vehicle_heading_step:.3f} rad")
    lines.append(
        f"vehicle-vehicle box overlap: {stats.overlap_steps} of {stats.vehicle_steps} vehicle agent-steps "
        f"({100 * stats.overlap_rate:.3f}%)"
    )
    missing = stats.missing_behaviours()
    lines.append("all behaviours present" if not missing else f"missing behaviours: {', '.join(missing)}")
    return "\n".join(lines)
