"""Action-tag labeling: per-step heuristics on sliding windows, temporal aggregation, smoothing and
conflict resolution, for all agents at once.

Pipeline (every step ``k`` of the label window, ``k = 0`` the current step):

1. Kinematics (:mod:`prosim.labels.kinematics`): windowed speed, acceleration and yaw rate.
2. Speed: stationary steps (speed < ``stop_speed_mps``) are **Parked** while the agent has not moved
   since the window start, **Stopping** after it has moved; moving steps are **Accelerate** /
   **Decelerate** / **KeepSpeed** by the windowed acceleration against ``accel_mps2``. Accelerate and
   Decelerate intervals that change the speed by less than ``min_speed_change_mps`` become KeepSpeed.
3. Turning (moving steps): **LeftTurn** / **RightTurn** where the yaw rate exceeds
   ``turn_rate_radps``, kept only if the interval's heading change reaches ``turn_min_angle_rad``
   (the agent moves from one lane to another, i.e. through a junction, or there is no map) or
   ``turn_min_angle_same_lane_rad`` (it stays on one lane: a curving road) over a path of at least
   ``turn_min_distance_m``; **Straight** elsewhere.
4. Lanes (moving vehicles and cyclists on a map): the assigned lane over time
   (:mod:`prosim.labels.lanes`); a switch to a LEFT/RIGHT_NEIGHBOR lane (or, without such an edge, a
   jump of the centreline offset of at least ``lane_change_min_jump_m``), after holding the old lane
   for ``lane_change_min_hold_s``, is a lane-change event. The interval is the stretch of lateral
   motion toward the new lane (speed across the lanes above ``lateral_speed_mps``, from the
   centreline offset) around it, padded by ``lane_change_pad_s``, kept if it moves the agent across
   by ``lane_change_min_shift_m`` and turns it by at most ``lane_change_max_yaw_rad``:
   **LeftLaneChange** / **RightLaneChange**. Switches between a lane and its successor/predecessor
   are not lane changes, nor is a lane change during a turn. **KeepLane** elsewhere on a lane.
5. Smoothing of every tag: merge gaps of at most ``merge_gap_s``, drop intervals shorter than
   ``min_duration_s``.
6. Conflicts, by priority within a group (speed: Stopping > Parked > Accelerate > Decelerate >
   KeepSpeed; turn: LeftTurn > RightTurn > Straight; lane: LeftLaneChange > RightLaneChange >
   KeepLane); Parked and Stopping exclude Straight and KeepLane; fragments shorter than
   ``min_duration_s`` are dropped again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prosim.labels.intervals import drop_short, runs, runs_containing, smooth
from prosim.labels.kinematics import Kinematics, compute_kinematics, ffill, windowed_rate
from prosim.labels.lanes import LaneAssignment, LaneIndex, assign_lanes
from prosim.labels.thresholds import DEFAULT_THRESHOLDS, TagThresholds
from prosim.prompts import ActionType
from prosim.scene import AgentType, wrap_angle

#: Row order of the ``[A, K, T]`` action masks.
ACTION_ORDER: tuple[ActionType, ...] = tuple(ActionType)
ACTION_ROW = {t: i for i, t in enumerate(ACTION_ORDER)}


@dataclass(frozen=True)
class ActionMasks:
    """Labels of one scene's label window.

    Attributes:
        masks: ``[A, K, W]`` bool, ``K = len(ActionType)`` in :data:`ACTION_ORDER`, ``W`` window steps
            (step ``k`` is ``k * dt`` seconds after the current step).
        kin: :class:`Kinematics` over the window.
        lanes: :class:`LaneAssignment` over the window.
        position: ``[A, W, 2]`` metres; heading ``[A, W]`` rad; valid ``[A, W]``.
        dt: seconds per step.
    """

    masks: np.ndarray
    kin: Kinematics
    lanes: LaneAssignment
    position: np.ndarray
    heading: np.ndarray
    valid: np.ndarray
    dt: float

    def mask(self, tag: ActionType) -> np.ndarray:
        """``[A, W]`` mask of one tag."""
        return self.masks[:, ACTION_ROW[ActionType(tag)]]


def _slice_kin(k: Kinematics, sl: slice) -> Kinematics:
    return Kinematics(
        valid=k.valid[:, sl],
        speed=k.speed[:, sl],
        velocity=k.velocity[:, sl],
        accel=k.accel[:, sl],
        yaw=k.yaw[:, sl],
        yaw_rate=k.yaw_rate[:, sl],
        moving=k.moving[:, sl],
    )


def _run_delta(mask: np.ndarray, values: np.ndarray) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    r, s, e = runs(mask)
    return (r, s, e), values[r, e] - values[r, s]


def _keep_runs(
    shape: tuple[int, int], r: np.ndarray, s: np.ndarray, e: np.ndarray, keep: np.ndarray
) -> np.ndarray:
    from prosim.labels.intervals import paint

    return paint(r[keep], s[keep], e[keep], shape)


def _resolve(order: list[np.ndarray], dt: float, min_s: float) -> list[np.ndarray]:
    claimed = np.zeros_like(order[0])
    out = []
    for m in order:
        m = m & ~claimed
        claimed |= m
        out.append(m)
    return [drop_short(m, dt, min_s) for m in out]


def label_actions(
    position: np.ndarray,
    heading: np.ndarray,
    valid: np.ndarray,
    dt: float,
    *,
    start: int = 0,
    steps: int | None = None,
    agent_types: np.ndarray | None = None,
    lane_index: LaneIndex | None = None,
    thresholds: TagThresholds = DEFAULT_THRESHOLDS,
) -> ActionMasks:
    """Action masks of all agents.

    Args:
        position: ``[A, T, 2|3]`` metres, heading ``[A, T]`` rad, valid ``[A, T]`` (history may precede
            the label window; it sharpens the windows at its start).
        dt: seconds per step.
        start: index of the window's step 0 (the current step) in the arrays.
        steps: window length ``W`` in steps (default: to the end of the arrays).
        agent_types: ``[A]`` :class:`AgentType` values; pedestrians get no lane tags (default: all vehicles).
        lane_index: lanes of the map (None: no lane tags, turn threshold without lane topology).
    """
    th = thresholds
    pos = np.asarray(position, dtype=np.float64)[..., :2]
    head = np.asarray(heading, dtype=np.float64)
    val = np.asarray(valid, dtype=bool)
    n_agents, t_all = val.shape
    w = t_all - start if steps is None else min(steps, t_all - start)
    sl = slice(start, start + w)
    kin = _slice_kin(compute_kinematics(pos, head, val, dt, th), sl)
    pos_w, head_w, val_w = pos[:, sl], head[:, sl], val[:, sl]
    shape = (n_agents, w)
    merge, min_s = th.merge_gap_s, th.min_duration_s

    # ---------------------------------------------------------------- speed
    ok = kin.valid
    stationary = ok & ~kin.moving
    before_first = np.cumsum(ok, axis=1) == 0
    parked = stationary & np.logical_and.accumulate(stationary | before_first, axis=1)
    stopping = stationary & ~parked
    acc = smooth(kin.moving & (kin.accel > th.accel_mps2), dt, merge, min_s)
    dec = smooth(kin.moving & (kin.accel < -th.accel_mps2), dt, merge, min_s)
    (r, s, e), dv = _run_delta(acc, kin.speed)
    acc = _keep_runs(shape, r, s, e, dv >= th.min_speed_change_mps)
    (r, s, e), dv = _run_delta(dec, kin.speed)
    dec = _keep_runs(shape, r, s, e, dv <= -th.min_speed_change_mps)
    keep = smooth(kin.moving & ~acc & ~dec, dt, merge, min_s)
    parked = smooth(parked, dt, merge, min_s)
    stopping = smooth(stopping, dt, merge, min_s)
    stopping, parked, acc, dec, keep = _resolve([stopping, parked, acc, dec, keep], dt, min_s)

    # ---------------------------------------------------------------- lanes
    types = np.full(n_agents, int(AgentType.VEHICLE)) if agent_types is None else np.asarray(agent_types)
    on_road = types != int(AgentType.PEDESTRIAN)
    if lane_index is not None and not lane_index.empty:
        lanes = assign_lanes(lane_index, pos_w, head_w, val_w & on_road[:, None], th)
    else:
        lanes = LaneAssignment(np.full(shape, -1, np.int64), np.zeros(shape), np.zeros(shape))
    has_lane = lanes.lane >= 0
    lane_f = ffill(lanes.lane, has_lane)
    off_f = ffill(lanes.offset, has_lane)
    dir_f = ffill(lanes.direction, has_lane)
    prev_lane = np.concatenate([lane_f[:, :1], lane_f[:, :-1]], axis=1)
    prev_off = np.concatenate([off_f[:, :1], off_f[:, :-1]], axis=1)
    switch = has_lane & (prev_lane >= 0) & (lane_f != prev_lane)
    left_ev = np.zeros(shape, bool)
    right_ev = np.zeros(shape, bool)
    if switch.any():
        ai, ki = np.nonzero(switch)
        src, dst = prev_lane[ai, ki], lane_f[ai, ki]
        li = lane_index  # not None when a switch exists
        succ = li.has_edge(li.succ, src, dst)
        is_left = li.has_edge(li.left, src, dst)
        is_right = li.has_edge(li.right, src, dst) & ~is_left
        jump = off_f[ai, ki] - prev_off[ai, ki]
        no_edge = ~is_left & ~is_right & ~succ
        is_left |= no_edge & (jump <= -th.lane_change_min_jump_m)
        is_right |= no_edge & (jump >= th.lane_change_min_jump_m)
        # the agent must have held the lane it leaves (not arrive there from off the lanes)
        raw = lanes.lane
        k = np.arange(w)[None, :]
        brk = np.ones(shape, bool)
        brk[:, 1:] = raw[:, 1:] != raw[:, :-1]
        held = k - np.maximum.accumulate(np.where(brk, k, 0), axis=1) + 1
        kp = np.maximum(ki - 1, 0)
        steady = (ki > 0) & (raw[ai, kp] == src) & (held[ai, kp] >= th.steps(th.lane_change_min_hold_s, dt))
        is_left &= steady
        is_right &= steady
        left_ev[ai[is_left], ki[is_left]] = True
        right_ev[ai[is_right], ki[is_right]] = True
    # lateral position across the lanes: the centreline offset, integrated over steps on one lane (the
    # offset jumps by a lane width where the assigned lane switches, so those steps do not count)
    same_lane_step = has_lane & (prev_lane == lane_f)
    d_off = np.where(same_lane_step, off_f - prev_off, 0.0)
    lat_pos = np.cumsum(d_off, axis=1)
    v_lat = windowed_rate(lat_pos, kin.valid, th.speed_window_s, dt)
    pad = th.steps(th.lane_change_pad_s, dt)

    def around(ev: np.ndarray) -> np.ndarray:
        c = np.cumsum(np.pad(ev, ((0, 0), (pad + 1, pad))).astype(np.int32), axis=1)
        return (c[:, 2 * pad + 1 :] - c[:, : -2 * pad - 1]) > 0

    aligned = has_lane & (np.abs(wrap_angle(kin.yaw - dir_f)) <= th.lane_heading_tol_rad)
    moving_road = kin.moving & on_road[:, None] & aligned
    llc = runs_containing(moving_road & ((v_lat > th.lateral_speed_mps) | around(left_ev)), left_ev)
    rlc = runs_containing(moving_road & ((v_lat < -th.lateral_speed_mps) | around(right_ev)), right_ev)
    changes = []
    for m, sign in ((llc, 1.0), (rlc, -1.0)):
        # a lane change moves the agent sideways by most of a lane and ends with about the heading it
        # started with (else it is a turn)
        m = smooth(m, dt, merge, min_s)
        (r, s, e), dyaw = _run_delta(m, kin.yaw)
        moved = sign * (lat_pos[r, e] - lat_pos[r, s]) >= th.lane_change_min_shift_m
        changes.append(_keep_runs(shape, r, s, e, (np.abs(dyaw) <= th.lane_change_max_yaw_rad) & moved))
    llc, rlc = changes
    keep_lane = smooth(moving_road & has_lane & ~llc & ~rlc, dt, merge, min_s)
    llc, rlc, keep_lane = _resolve([llc, rlc, keep_lane], dt, min_s)

    # ---------------------------------------------------------------- turning
    left = smooth(kin.moving & (kin.yaw_rate > th.turn_rate_radps), dt, merge, min_s)
    right = smooth(kin.moving & (kin.yaw_rate < -th.turn_rate_radps), dt, merge, min_s)
    turns = []
    travel = np.cumsum(np.where(kin.valid, kin.speed, 0.0) * dt, axis=1)  # path length, m
    for m, sign in ((left, 1.0), (right, -1.0)):
        (r, s, e), dyaw = _run_delta(m, kin.yaw)
        same_lane = (lane_f[r, s] >= 0) & (lane_f[r, s] == lane_f[r, e])
        need = np.where(same_lane, th.turn_min_angle_same_lane_rad, th.turn_min_angle_rad)
        far = travel[r, e] - travel[r, s] >= th.turn_min_distance_m
        turns.append(_keep_runs(shape, r, s, e, (sign * dyaw >= need) & far))
    left, right = turns
    straight = smooth(kin.moving & ~left & ~right, dt, merge, min_s)
    left, right, straight = _resolve([left, right, straight], dt, min_s)
    turning = left | right  # a turn is not a lane change
    llc = drop_short(llc & ~turning, dt, min_s)
    rlc = drop_short(rlc & ~turning, dt, min_s)

    # ---------------------------------------------------------------- cross-group exclusions
    still = parked | stopping
    straight = drop_short(straight & ~still, dt, min_s)
    keep_lane = drop_short(keep_lane & ~still, dt, min_s)

    by_type = {
        ActionType.ACCELERATE: acc,
        ActionType.DECELERATE: dec,
        ActionType.KEEP_SPEED: keep,
        ActionType.STOPPING: stopping,
        ActionType.PARKED: parked,
        ActionType.LEFT_TURN: left,
        ActionType.RIGHT_TURN: right,
        ActionType.STRAIGHT: straight,
        ActionType.LEFT_LANE_CHANGE: llc,
        ActionType.RIGHT_LANE_CHANGE: rlc,
        ActionType.KEEP_LANE: keep_lane,
    }
    masks = np.stack([by_type[t] for t in ACTION_ORDER], axis=1)
    return ActionMasks(masks=masks, kin=kin, lanes=lanes, position=pos_w, heading=head_w, valid=val_w, dt=dt)


def mask_intervals(masks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Intervals of ``[A, K, W]`` masks: ``(agent, kind, start_step, end_step)`` arrays (inclusive ends)."""
    a, k, w = masks.shape
    r, s, e = runs(masks.reshape(a * k, w))
    return r // k, r % k, s, e
