"""Interaction labeling between agent pairs, vectorised over ``[A, A, W]`` (a, b, step).

For a pair ``(a, b)`` at each step, ``long`` / ``lat`` is ``b``'s position in ``a``'s heading frame
(ahead / to the left, metres) and ``dyaw`` the heading difference. Only vehicles and cyclists that
move at some step of the window take part. Rules (thresholds in :class:`TagThresholds`):

* **Following(a, b)**: both moving, headings within ``interaction_heading_tol_rad``, ``b`` ahead by at
  most ``follow_max_gap_m`` and within ``follow_max_lat_m`` laterally, and ``b`` is the nearest such
  agent (``a``'s leader).
* **ParallelDriving(a, b)**: both moving the same way, ``b`` to the right of ``a`` by
  ``parallel_lat_min_m``..``parallel_lat_max_m``, within ``parallel_max_long_m`` along, speeds within
  ``parallel_max_dspeed_mps``.
* **ByPassing(a, b)**: both moving the same way, ``b`` in an adjacent lane (lateral range as above)
  within ``bypass_max_long_m`` along, ``a`` faster by ``bypass_min_dspeed_mps``; the interval is a
  stretch of such steps during which ``b`` passes from ahead of ``a`` to behind it.
* **Merging(a, b)**: ``a``'s lane change (Left/RightLaneChange interval) ends in ``b``'s lane, at most
  ``merge_max_gap_m`` ahead of ``b``; the interval is ``a``'s lane change.
* **Overtakes(a, b)**: a ByPassing(a, b) run preceded, within ``overtake_window_s``, by a step where
  ``a`` is behind ``b`` in the same lane (``b`` ahead by at most ``follow_max_gap_m``, within
  ``follow_max_lat_m`` laterally) and followed, within ``overtake_window_s``, by a step where ``a`` is
  ahead of ``b`` in ``b``'s lane (in ``b``'s frame: ahead by at most ``merge_max_gap_m``, within
  ``follow_max_lat_m``); the interval runs from the last such step before to the first such step after.
* **CutsIn(a, b)**: a Merging(a, b) whose gap (``a`` ahead of ``b`` in ``b``'s frame, m) at the end of
  the lane change, divided by ``b``'s speed then, is at most ``cut_in_max_headway_s``; the interval is
  the lane change.
* **Yielding(a, b)**: ``a`` (which moves at some point of the window) is slower than
  ``yield_max_speed_mps`` while ``b``, faster than ``yield_other_min_speed_mps`` and heading across
  (``yield_min_cross_angle_rad``), is ahead within ``yield_max_dist_m`` / ``yield_max_lat_m``; the
  interval is a stretch of such steps during which ``b`` crosses ``a``'s line of travel.

All masks are smoothed like the action tags.
"""

from __future__ import annotations

import numpy as np

from prosim.labels.actions import ActionMasks
from prosim.labels.intervals import run_ids, runs, runs_containing, smooth
from prosim.labels.thresholds import DEFAULT_THRESHOLDS, TagThresholds
from prosim.prompts import ActionType, InteractionType
from prosim.scene import AgentType, wrap_angle

#: Row order of the interaction masks.
INTERACTION_ORDER: tuple[InteractionType, ...] = tuple(InteractionType)


def label_interactions(
    am: ActionMasks, agent_types: np.ndarray | None = None, thresholds: TagThresholds = DEFAULT_THRESHOLDS
) -> tuple[np.ndarray, dict[InteractionType, np.ndarray]]:
    """Interaction masks.

    Returns:
        ``(agents, masks)``: ``agents [C]`` indices (into the scene's agents) of the participating
        agents and, per :class:`InteractionType`, a ``[C, C, W]`` bool mask (``[i, j]`` = tag(agents[i],
        agents[j])).
    """
    th = thresholds
    dt = am.dt
    n, w = am.valid.shape
    types = np.full(n, int(AgentType.VEHICLE)) if agent_types is None else np.asarray(agent_types)
    kin = am.kin
    cand = np.flatnonzero((types != int(AgentType.PEDESTRIAN)) & kin.moving.any(axis=1))
    c = cand.size
    empty = {t: np.zeros((c, c, w), bool) for t in INTERACTION_ORDER}
    if c < 2:
        return cand, empty
    pos = am.position[cand]
    yaw = kin.yaw[cand]
    ok = am.valid[cand] & kin.valid[cand]
    speed = kin.speed[cand]
    moving = kin.moving[cand]
    d = pos[None, :, :, :] - pos[:, None, :, :]  # [a, b, W, 2]: b - a
    ca, sa = np.cos(yaw)[:, None, :], np.sin(yaw)[:, None, :]
    lon = ca * d[..., 0] + sa * d[..., 1]
    lat = -sa * d[..., 0] + ca * d[..., 1]
    dyaw = np.abs(wrap_angle(yaw[None, :, :] - yaw[:, None, :]))
    both = ok[:, None, :] & ok[None, :, :]
    np.einsum("iij->ij", both)[...] = False  # no self pairs
    both_moving = both & moving[:, None, :] & moving[None, :, :]
    aligned = both_moving & (dyaw <= th.interaction_heading_tol_rad)
    dspeed = speed[:, None, :] - speed[None, :, :]  # a - b
    merge, min_s = th.merge_gap_s, th.min_duration_s

    def sm(m: np.ndarray) -> np.ndarray:
        return smooth(m.reshape(c * c, w), dt, merge, min_s).reshape(c, c, w)

    # Following: nearest leader ahead in the same lane
    cond = aligned & (lon > 0) & (lon <= th.follow_max_gap_m) & (np.abs(lat) <= th.follow_max_lat_m)
    gap = np.where(cond, lon, np.inf)
    leader = gap.argmin(axis=1)  # [a, W]
    follow = cond & (np.arange(c)[None, :, None] == leader[:, None, :])
    # ParallelDriving: b on a's right, side by side
    par = (
        aligned
        & (lat <= -th.parallel_lat_min_m)
        & (lat >= -th.parallel_lat_max_m)
        & (np.abs(lon) <= th.parallel_max_long_m)
        & (np.abs(dspeed) <= th.parallel_max_dspeed_mps)
    )
    # ByPassing: a faster, b in an adjacent lane, b goes from ahead to behind
    side = (np.abs(lat) >= th.parallel_lat_min_m) & (np.abs(lat) <= th.parallel_lat_max_m)
    byp = aligned & side & (np.abs(lon) <= th.bypass_max_long_m) & (dspeed >= th.bypass_min_dspeed_mps)
    passed = np.zeros_like(byp)
    passed[..., 1:] = byp[..., 1:] & byp[..., :-1] & (lon[..., :-1] > 0) & (lon[..., 1:] <= 0)
    byp = runs_containing(byp.reshape(c * c, w), passed.reshape(c * c, w)).reshape(c, c, w)
    # Yielding: a slow while b crosses a's line of travel ahead of it
    active = kin.moving[cand].any(axis=1)
    yld = (
        both
        & active[:, None, None]
        & (speed[:, None, :] <= th.yield_max_speed_mps)
        & (speed[None, :, :] >= th.yield_other_min_speed_mps)
        & (dyaw >= th.yield_min_cross_angle_rad)
        & (lon > 0)
        & (lon <= th.yield_max_dist_m)
        & (np.abs(lat) <= th.yield_max_lat_m)
    )
    crossed = np.zeros_like(yld)
    crossed[..., 1:] = yld[..., 1:] & yld[..., :-1] & (np.sign(lat[..., 1:]) != np.sign(lat[..., :-1]))
    yld = runs_containing(yld.reshape(c * c, w), crossed.reshape(c * c, w)).reshape(c, c, w)
    # Overtakes: behind b in its lane, a ByPassing, then ahead of b in its lane
    lon_t, lat_t = lon.transpose(1, 0, 2), lat.transpose(1, 0, 2)  # a's position in b's frame
    behind = aligned & (lon > 0) & (lon <= th.follow_max_gap_m) & (np.abs(lat) <= th.follow_max_lat_m)
    ahead = aligned & (lon_t > 0) & (lon_t <= th.merge_max_gap_m) & (np.abs(lat_t) <= th.follow_max_lat_m)
    ovt = np.zeros((c, c, w), bool)
    win = th.steps(th.overtake_window_s, dt)
    for row, s0, e0 in zip(*runs(byp.reshape(c * c, w))):
        ia, ib = divmod(int(row), c)
        lo, hi = max(0, s0 - win), min(w, e0 + 1 + win)
        before = np.flatnonzero(behind[ia, ib, lo : s0 + 1])
        after = np.flatnonzero(ahead[ia, ib, e0:hi])
        if before.size and after.size:
            ovt[ia, ib, lo + before[-1] : e0 + after[0] + 1] = True
    # Merging: a's lane change ends in b's lane, ahead of b
    cut = np.zeros((c, c, w), bool)
    lc = am.mask(ActionType.LEFT_LANE_CHANGE)[cand] | am.mask(ActionType.RIGHT_LANE_CHANGE)[cand]
    mrg = np.zeros((c, c, w), bool)
    if lc.any():
        lane = am.lanes.lane[cand]
        r, s, e = runs(lc)
        ids = run_ids(lc)  # [a, W]
        run_id = ids[r, s]
        # at the end step of each run: which b share a's lane with a ahead of b (in b's frame)?
        lon_ab = lon[:, r, e].T if False else None
        del lon_ab
        b_idx = np.arange(c)
        lon_b = lon[b_idx[None, :], r[:, None], e[:, None]]  # a's position in b's frame: [runs, b]
        lat_b = lat[b_idx[None, :], r[:, None], e[:, None]]
        same = (lane[b_idx[None, :], e[:, None]] == lane[r, e][:, None]) & (lane[r, e][:, None] >= 0)
        okb = (
            ok[b_idx[None, :], e[:, None]]
            & moving[b_idx[None, :], e[:, None]]
            & (b_idx[None, :] != r[:, None])
        )
        hit = (
            okb & same & (lon_b > 0) & (lon_b <= th.merge_max_gap_m) & (np.abs(lat_b) <= th.follow_max_lat_m)
        )
        speed_b = speed[b_idx[None, :], e[:, None]]  # [runs, b]
        short = lon_b <= th.cut_in_max_headway_s * np.maximum(speed_b, 1e-6)

        def expand(hits: np.ndarray) -> np.ndarray:
            ri, bi = np.nonzero(hits)
            if not ri.size:
                return np.zeros((c, c, w), bool)
            sel = np.zeros((c, c, int(ids.max()) + 1), bool)
            sel[r[ri], bi, run_id[ri]] = True
            return np.take_along_axis(sel, np.broadcast_to(ids[:, None, :], (c, c, w)), axis=2) & (
                ids[:, None, :] > 0
            )

        mrg = expand(hit)
        cut = expand(hit & short)
    masks = {
        InteractionType.FOLLOWING: sm(follow),
        InteractionType.PARALLEL_DRIVING: sm(par),
        InteractionType.MERGING: mrg,
        InteractionType.BYPASSING: sm(byp),
        InteractionType.YIELDING: sm(yld),
        InteractionType.OVERTAKES: ovt,
        InteractionType.CUTS_IN: cut,
    }
    return cand, masks
