"""Lane graph and lane-following paths for the rule-based agents (numpy, once per scene).

A :class:`LaneGraph` resamples every lane centreline of a :class:`~prosim.scene.RoadMap` at a fixed
spacing and records successors: ``EXIT`` edges, reversed ``ENTRY`` edges, and (for sources without
connectivity) lanes whose start lies within ``join_radius`` of this lane's end with a similar
heading. :func:`build_paths` matches agents to their nearest aligned lane and walks successors to
produce one dense path per (rollout, agent), vectorised over agents (the only Python loop is over
walk depth).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prosim.scene import MapFeatureKind, MapRelation, RoadMap, SignalState
from prosim.scene.scene import wrap_angle

#: Signal states treated as "must stop" (red) and "stop if you comfortably can" (yellow).
RED_STATES = (SignalState.STOP, SignalState.ARROW_STOP)
YELLOW_STATES = (SignalState.CAUTION, SignalState.ARROW_CAUTION)


@dataclass(frozen=True)
class LaneGraph:
    """Resampled lanes of one scene (scene frame).

    Attributes:
        feature: ``[L]`` map feature index of each lane.
        offsets: ``[L + 1]`` CSR offsets into the point arrays.
        points: ``[N, 2]`` centreline points every ``spacing`` metres (the last one at the lane end).
        tangent: ``[N]`` heading of the centreline at each point (rad).
        arclen: ``[N]`` arc length of each point from its lane start (m).
        length: ``[L]`` lane lengths (m).
        speed_limit: ``[L]`` m/s (NaN unknown).
        succ_offsets, succ: CSR successor lists (lane indices).
        straight: ``[L]`` the successor with the smallest heading change (-1 none).
        lane_of_feature: ``[F]`` lane index of each map feature (-1 not a lane).
    """

    feature: np.ndarray
    offsets: np.ndarray
    points: np.ndarray
    tangent: np.ndarray
    arclen: np.ndarray
    length: np.ndarray
    speed_limit: np.ndarray
    succ_offsets: np.ndarray
    succ: np.ndarray
    straight: np.ndarray
    lane_of_feature: np.ndarray
    spacing: float

    @property
    def num_lanes(self) -> int:
        return int(self.feature.shape[0])

    @classmethod
    def build(cls, road_map: RoadMap, spacing: float = 1.0, join_radius: float = 1.0) -> LaneGraph:
        lanes = [
            int(i)
            for i in road_map.indices_of(MapFeatureKind.LANE)
            if road_map.point_offsets[i + 1] - road_map.point_offsets[i] >= 2
        ]
        pts_list, tan_list, arc_list, lengths = [], [], [], []
        for f in lanes:  # per lane, once per scene
            p = road_map.polyline(f)[:, :2].astype(np.float64)
            seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
            keep = np.concatenate([[True], seg > 1e-6])
            p = p[keep]
            if p.shape[0] < 2:
                p = np.concatenate([p, p + [1e-3, 0.0]])
            cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
            total = float(cum[-1])
            s = np.append(np.arange(0.0, total, spacing), total) if total > 0 else np.array([0.0, 0.0])
            x = np.interp(s, cum, p[:, 0])
            y = np.interp(s, cum, p[:, 1])
            q = np.stack([x, y], 1)
            d = np.diff(q, axis=0)
            h = np.arctan2(d[:, 1], d[:, 0])
            pts_list.append(q)
            tan_list.append(np.append(h, h[-1]))
            arc_list.append(s)
            lengths.append(total)
        n_l = len(lanes)
        counts = np.array([q.shape[0] for q in pts_list], np.int64)
        offsets = np.zeros(n_l + 1, np.int64)
        np.cumsum(counts, out=offsets[1:])
        points = np.concatenate(pts_list) if n_l else np.zeros((0, 2))
        tangent = np.concatenate(tan_list) if n_l else np.zeros(0)
        arclen = np.concatenate(arc_list) if n_l else np.zeros(0)
        lane_of = np.full(road_map.num_features, -1, np.int64)
        lane_of[np.array(lanes, np.int64)] = np.arange(n_l)
        # successors: EXIT (src -> dst), ENTRY reversed (dst enters src => src follows dst)
        e, r = road_map.edges, road_map.edge_relations
        pairs = []
        if e.size:
            ex = e[r == int(MapRelation.EXIT)]
            en = e[r == int(MapRelation.ENTRY)][:, ::-1]
            for src, dst in np.concatenate([ex, en]).reshape(-1, 2):
                a, b = lane_of[src], lane_of[dst]
                if a >= 0 and b >= 0 and a != b:
                    pairs.append((int(a), int(b)))
        if n_l:
            ends = points[offsets[1:] - 1]
            starts = points[offsets[:-1]]
            end_h = tangent[offsets[1:] - 1]
            start_h = tangent[offsets[:-1]]
            has = np.zeros(n_l, bool)
            for a, _ in pairs:
                has[a] = True
            dist = np.linalg.norm(ends[:, None] - starts[None], axis=-1)
            ok = (dist < join_radius) & (np.abs(wrap_angle(start_h[None] - end_h[:, None])) < np.pi / 4)
            np.fill_diagonal(ok, False)
            ok &= ~has[:, None]  # geometric joins only where the map gives no connectivity
            pairs += [(int(a), int(b)) for a, b in np.argwhere(ok)]
        pairs = sorted(set(pairs))
        pa = np.array(pairs, np.int64).reshape(-1, 2)
        succ_counts = np.bincount(pa[:, 0], minlength=n_l) if n_l else np.zeros(0, np.int64)
        succ_offsets = np.zeros(n_l + 1, np.int64)
        np.cumsum(succ_counts, out=succ_offsets[1:])
        succ = pa[:, 1]
        straight = np.full(n_l, -1, np.int64)
        if pa.size:
            turn = np.abs(wrap_angle(tangent[offsets[pa[:, 1] + 1] - 1] - tangent[offsets[pa[:, 0] + 1] - 1]))
            order = np.lexsort((turn, pa[:, 0]))
            first = np.ones(order.size, bool)
            first[1:] = pa[order[1:], 0] != pa[order[:-1], 0]
            straight[pa[order[first], 0]] = pa[order[first], 1]
        speed = road_map.speed_limit[np.array(lanes, np.int64)] if n_l else np.zeros(0, np.float32)
        return cls(
            np.array(lanes, np.int64),
            offsets,
            points,
            tangent,
            arclen,
            np.array(lengths),
            speed.astype(np.float64),
            succ_offsets,
            succ,
            straight,
            lane_of,
            float(spacing),
        )

    def point_at(self, lane: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centreline point ``[..., 2]`` and tangent ``[...]`` at arc length ``s`` on ``lane`` (same
        shapes). Beyond the lane ends the lane is extended straight along its end tangent."""
        start = self.offsets[lane]
        count = self.offsets[lane + 1] - start
        u = s / self.spacing
        i0 = np.clip(np.floor(u).astype(np.int64), 0, np.maximum(count - 2, 0))
        a = self.points[start + i0]
        b = self.points[start + np.minimum(i0 + 1, count - 1)]
        sa = self.arclen[start + i0]
        sb = self.arclen[start + np.minimum(i0 + 1, count - 1)]
        seg = np.maximum(sb - sa, 1e-9)
        frac = (s - sa) / seg  # may be < 0 or > 1 at the ends: straight extension
        p = a + (b - a) * frac[..., None]
        h = np.arctan2(b[..., 1] - a[..., 1], b[..., 0] - a[..., 0])
        return p, h


@dataclass(frozen=True)
class AgentPaths:
    """Dense paths of ``R`` (rollout, agent) rows.

    Attributes:
        points: ``[R, P, 2]`` path points every ``spacing`` metres from the agent's position.
        heading: ``[R, P]`` path tangent (rad).
        on_lane: ``[R]`` bool, the agent was matched to a lane.
        lane_speed: ``[R]`` m/s speed limit of the matched lane (NaN unknown).
        stops: ``[R, S]`` arc length (m, from the agent) of signal stop lines on the path (inf none).
        stop_signal: ``[R, S]`` row into the scene's :class:`~prosim.scene.SignalStates` (-1 none).
        lateral: ``[R]`` distance of the agent from the matched lane centreline (m).
    """

    points: np.ndarray
    heading: np.ndarray
    on_lane: np.ndarray
    lane_speed: np.ndarray
    stops: np.ndarray
    stop_signal: np.ndarray
    lateral: np.ndarray


def match_lanes(
    graph: LaneGraph,
    pos: np.ndarray,
    heading: np.ndarray,
    max_dist: float = 3.5,
    max_angle: float = np.pi / 3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest aligned lane of each agent.

    Args:
        pos: ``[n, 2]``, heading: ``[n]`` (scene frame).

    Returns:
        lane ``[n]`` (-1: none within ``max_dist`` m and ``max_angle`` rad), arc length ``s [n]`` of
        the projection, lateral distance ``[n]``.
    """
    n = pos.shape[0]
    if graph.points.shape[0] == 0 or n == 0:
        return np.full(n, -1, np.int64), np.zeros(n), np.full(n, np.inf)
    lane_of_pt = np.repeat(np.arange(graph.num_lanes), np.diff(graph.offsets))
    d = np.linalg.norm(pos[:, None, :] - graph.points[None], axis=-1)  # [n, N]
    dh = np.abs(wrap_angle(heading[:, None] - graph.tangent[None]))
    cost = np.where((d < max_dist) & (dh < max_angle), d + 2.0 * dh, np.inf)
    best = cost.argmin(1)
    found = np.isfinite(cost[np.arange(n), best])
    lane = np.where(found, lane_of_pt[best], -1)
    t = graph.tangent[best]
    dx, dy = pos[:, 0] - graph.points[best, 0], pos[:, 1] - graph.points[best, 1]
    along = dx * np.cos(t) + dy * np.sin(t)
    s = np.clip(graph.arclen[best] + along, 0.0, graph.length[np.maximum(lane, 0)])
    lat = np.abs(-dx * np.sin(t) + dy * np.cos(t))
    return lane, np.where(found, s, 0.0), np.where(found, lat, np.inf)


def build_paths(
    graph: LaneGraph,
    pos: np.ndarray,
    heading: np.ndarray,
    straight_heading: np.ndarray,
    follow_lanes: np.ndarray,
    num_rollouts: int,
    rng: np.random.Generator,
    random_route: bool,
    num_points: int,
    spacing: float,
    blend: float,
    signal_lane_index: np.ndarray,
    signal_stop_points: np.ndarray,
    max_stops: int = 4,
) -> AgentPaths:
    """Paths for ``n`` agents x ``M`` rollouts.

    Args:
        pos, heading: ``[n, 2]``, ``[n]`` agent poses at the current step.
        straight_heading: ``[n]`` direction of the straight-line path used off lanes.
        follow_lanes: ``[n]`` bool, agents allowed to follow lanes (others go straight).
        random_route: choose successors uniformly at random per rollout (else the straightest).
        num_points, spacing: path samples (``P``) and their spacing (m).
        blend: the lateral offset from the centreline fades out over this distance (m).
        signal_lane_index: ``[Ls]`` map feature index of each signalised lane (-1 unknown).
        signal_stop_points: ``[Ls, 2]`` stop points.

    Returns:
        :class:`AgentPaths` with rows ``i * M + m`` (agent-major, matching ``b * M + m`` per agent).
    """
    n, m = pos.shape[0], int(num_rollouts)
    lane, s0, lat = match_lanes(graph, pos, heading)
    lane = np.where(follow_lanes, lane, -1)
    on = lane >= 0
    r = n * m
    lane_r = np.repeat(lane, m)
    s0_r = np.repeat(s0, m)
    sigma = np.arange(num_points) * spacing  # [P]
    need = float(sigma[-1])
    depth_max = 64
    seq = np.full((r, depth_max), -1, np.int64)
    seq[:, 0] = lane_r
    start = np.zeros((r, depth_max))  # arc length (from the agent) where lane d starts
    start[:, 0] = -s0_r
    cur = lane_r.copy()
    # a map without lanes: every agent is off-lane (np.where evaluates both branches, so index a padded copy)
    length = np.append(graph.length, 0.0)
    reach = np.where(lane_r >= 0, length[lane_r] - s0_r, np.inf)
    d_used = 1
    for d in range(1, depth_max):  # walk depth, vectorised over every (agent, rollout)
        active = (cur >= 0) & (reach < need)
        if not active.any():
            break
        base = graph.succ_offsets[np.maximum(cur, 0)]
        cnt = np.where(cur >= 0, graph.succ_offsets[np.maximum(cur, 0) + 1] - base, 0)
        if random_route:
            pick = np.floor(rng.random(r) * np.maximum(cnt, 1)).astype(np.int64)
            succ = graph.succ if graph.succ.size else np.full(1, -1, np.int64)
            nxt = np.where(cnt > 0, succ[np.minimum(base + pick, succ.size - 1)], -1)
        else:
            nxt = np.where(cnt > 0, graph.straight[np.maximum(cur, 0)], -1)
        nxt = np.where(active, nxt, -1)
        seq[:, d] = nxt
        start[:, d] = np.where(nxt >= 0, reach, np.inf)
        reach = np.where(nxt >= 0, reach + graph.length[np.maximum(nxt, 0)], reach)
        cur = np.where(active, nxt, -1)
        d_used = d + 1
    seq, start = seq[:, :d_used], start[:, :d_used]
    # which lane of the sequence each sample falls on (last one extended straight)
    depth = (sigma[None, :, None] >= start[:, None, :]).sum(-1) - 1  # [r, P]
    depth = np.clip(depth, 0, d_used - 1)
    lane_at = np.take_along_axis(seq, depth, 1)
    lane_at_ok = lane_at >= 0
    # fall back to the last valid lane in the sequence
    last_valid = np.maximum((seq >= 0).sum(1) - 1, 0)
    lane_at = np.where(lane_at_ok, lane_at, np.take_along_axis(seq, last_valid[:, None], 1))
    local = sigma[None, :] - np.take_along_axis(start, np.where(lane_at_ok, depth, last_valid[:, None]), 1)
    pts = np.zeros((r, num_points, 2))
    hd = np.zeros((r, num_points))
    on_r = lane_r >= 0
    if on_r.any():
        p, h = graph.point_at(np.maximum(lane_at[on_r], 0), local[on_r])
        p0, _ = graph.point_at(np.maximum(lane_r[on_r], 0), s0_r[on_r])
        offset = np.repeat(pos, m, 0)[on_r] - p0  # [r_on, 2]
        w = np.clip(1.0 - sigma / max(blend, 1e-6), 0.0, 1.0)
        pts[on_r] = p + offset[:, None, :] * w[None, :, None]
        step = np.diff(pts[on_r], axis=1)
        hh = np.arctan2(step[..., 1], step[..., 0])
        hd[on_r] = np.concatenate([hh, hh[:, -1:]], 1)
        hd[on_r] = np.where(
            np.linalg.norm(np.concatenate([step, step[:, -1:]], 1), axis=-1) > 1e-6, hd[on_r], h
        )
    off = ~on_r
    if off.any():
        sh = np.repeat(straight_heading, m)[off]
        pts[off] = (
            np.repeat(pos, m, 0)[off][:, None, :]
            + sigma[None, :, None] * np.stack([np.cos(sh), np.sin(sh)], -1)[:, None, :]
        )
        hd[off] = sh[:, None]
    # signal stop lines: a signalised lane in the sequence stops the agent at the projection of its stop point
    stops = np.full((r, max_stops), np.inf)
    stop_sig = np.full((r, max_stops), -1, np.int64)
    if signal_lane_index.size and graph.num_lanes:
        sig_lane = np.where(
            signal_lane_index >= 0, graph.lane_of_feature[np.maximum(signal_lane_index, 0)], -1
        )
        row_of_lane = np.full(graph.num_lanes, -1, np.int64)
        good = sig_lane >= 0
        row_of_lane[sig_lane[good]] = np.flatnonzero(good)
        # arc length of the stop point along its lane
        stop_s = np.zeros(signal_lane_index.shape[0])
        for j in np.flatnonzero(good):  # per signalised lane, once per scene
            a, b = graph.offsets[sig_lane[j]], graph.offsets[sig_lane[j] + 1]
            k = int(np.linalg.norm(graph.points[a:b] - signal_stop_points[j], axis=1).argmin())
            stop_s[j] = graph.arclen[a + k]
        rows = np.where(seq >= 0, row_of_lane[np.maximum(seq, 0)], -1)  # [r, D]
        at = start + np.where(rows >= 0, stop_s[np.maximum(rows, 0)], 0.0)
        ok = (rows >= 0) & (at > -0.5) & np.isfinite(at)
        at = np.where(ok, at, np.inf)
        order = np.argsort(at, 1)[:, :max_stops]
        take = min(max_stops, order.shape[1])
        stops[:, :take] = np.take_along_axis(at, order, 1)[:, :take]
        stop_sig[:, :take] = np.where(
            np.isfinite(stops[:, :take]), np.take_along_axis(rows, order, 1)[:, :take], -1
        )
    return AgentPaths(
        pts,
        hd,
        np.repeat(on, m),
        np.repeat(
            np.where(on, graph.speed_limit[np.maximum(lane, 0)] if graph.num_lanes else np.nan, np.nan), m
        ),
        stops,
        stop_sig,
        np.repeat(lat, m),
    )
