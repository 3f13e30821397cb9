"""Every threshold of the ProSim-Instruct labelers, with its physical meaning and unit."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TagThresholds:
    """Thresholds of the action-tag and interaction labelers (SI units: m, s, m/s, m/s², rad, rad/s).

    Kinematics (sliding windows, centred on each 10 Hz step and clipped at the track ends):
        speed_window_s: window over which speed is the displacement divided by the elapsed time (s).
        accel_window_s: window over which acceleration is the change of speed over time (s).
        yaw_window_s: window over which the yaw rate is the change of heading over time (s).

    Speed tags:
        stop_speed_mps: below this speed an agent is stationary (Parked / Stopping) (m/s).
        accel_mps2: acceleration above it is Accelerate, below minus it Decelerate, in between
            KeepSpeed (m/s²).
        min_speed_change_mps: an Accelerate / Decelerate interval must change the speed by at least
            this much, else it becomes KeepSpeed (m/s).

    Turning tags:
        turn_rate_radps: yaw rate above it (in magnitude) is turning, left if positive (rad/s).
        turn_min_angle_rad: a turn interval must change the heading by at least this much when the
            agent passes from one lane to another during it (a junction manoeuvre, from the lane
            topology), or when no map is available (rad; 0.6 rad ≈ 34°).
        turn_min_distance_m: a turn interval must cover at least this path length, so that heading
            changes of (nearly) standing agents are not turns (m).
        turn_min_angle_same_lane_rad: heading change needed while the agent stays on one lane, so
            that a curving road is Straight rather than a turn (rad; 1.2 rad ≈ 69°).

    Lane tags (need a map with lanes):
        lane_max_dist_m: farthest an agent's centre may be from a lane centreline to be assigned to
            that lane (m).
        lane_heading_tol_rad: largest difference between agent heading and lane direction for the
            assignment (rad).
        lane_point_spacing_m: lanes are resampled to at most this spacing for the nearest-lane search (m).
        lateral_speed_mps: speed across the lane (toward the new lane) that counts as changing lanes (m/s).
        lane_change_min_jump_m: without a LEFT/RIGHT_NEIGHBOR edge, a change of assigned lane is a lane
            change only if the offset from the centreline jumps by at least this much (m).
        lane_change_min_hold_s: the agent must have been on the lane it leaves for at least this long
            just before the switch (s).
        lane_change_min_shift_m: a lane change interval must move the agent at least this far across
            the lane direction, toward the new lane (m).
        lane_change_max_yaw_rad: largest net heading change over a lane-change interval; more is a
            turn (rad).
        lane_change_pad_s: a lane change interval always covers this much time either side of the
            moment the assigned lane switches (s).

    Smoothing (paper Appendix B.2):
        merge_gap_s: intervals of one tag separated by at most this much are merged (s).
        min_duration_s: intervals shorter than this are dropped (s).

    Interactions (b relative to a, in a's heading frame: ``long`` ahead, ``lat`` to the left):
        interaction_heading_tol_rad: largest heading difference of two agents driving the same way (rad).
        follow_max_gap_m: largest centre-to-centre distance of a follower behind its leader (m).
        follow_max_lat_m: largest lateral offset of a leader in the same lane (m).
        parallel_lat_min_m / parallel_lat_max_m: lateral offset range of an agent in the adjacent lane (m).
        parallel_max_long_m: largest longitudinal offset of two agents driving side by side (m).
        parallel_max_dspeed_mps: largest speed difference of two agents driving side by side (m/s).
        bypass_max_long_m: longitudinal range (either way) around the moment one passes the other (m).
        bypass_min_dspeed_mps: the passing agent is at least this much faster (m/s).
        merge_max_gap_m: largest gap ahead of the agent whose lane is merged into (m).
        cut_in_max_headway_s: a Merging(a, b) is also CutsIn(a, b) when the gap from ``b`` to ``a`` at
            the end of the lane change, divided by ``b``'s speed, is at most this (s).
        overtake_window_s: an Overtakes(a, b) needs ``a`` behind ``b`` in ``b``'s lane at most this long
            before the ByPassing(a, b) and ahead of ``b`` in its lane (within ``merge_max_gap_m``) at most
            this long after it (s).
        yield_max_dist_m: farthest ahead a crossing agent makes the other one yield (m).
        yield_max_lat_m: largest lateral offset of the crossing agent while it counts as in front (m).
        yield_min_cross_angle_rad: smallest heading difference of crossing paths (rad).
        yield_max_speed_mps: the yielding agent is slower than this (m/s).
        yield_other_min_speed_mps: the agent yielded to moves faster than this (m/s).
    """

    speed_window_s: float = 0.4
    accel_window_s: float = 1.0
    yaw_window_s: float = 1.0

    stop_speed_mps: float = 0.3
    accel_mps2: float = 0.5
    min_speed_change_mps: float = 1.0

    turn_rate_radps: float = 0.1
    turn_min_angle_rad: float = 0.6
    turn_min_angle_same_lane_rad: float = 1.2
    turn_min_distance_m: float = 4.0

    lane_max_dist_m: float = 2.5
    lane_heading_tol_rad: float = 0.6
    lane_point_spacing_m: float = 1.0
    lateral_speed_mps: float = 0.25
    lane_change_min_jump_m: float = 1.5
    lane_change_min_hold_s: float = 1.0
    lane_change_min_shift_m: float = 2.0
    lane_change_max_yaw_rad: float = 0.3
    lane_change_pad_s: float = 0.5

    merge_gap_s: float = 1.0
    min_duration_s: float = 1.0

    interaction_heading_tol_rad: float = 0.35
    follow_max_gap_m: float = 30.0
    follow_max_lat_m: float = 1.6
    parallel_lat_min_m: float = 2.0
    parallel_lat_max_m: float = 5.0
    parallel_max_long_m: float = 5.0
    parallel_max_dspeed_mps: float = 2.0
    bypass_max_long_m: float = 10.0
    bypass_min_dspeed_mps: float = 1.0
    merge_max_gap_m: float = 30.0
    cut_in_max_headway_s: float = 1.5
    overtake_window_s: float = 5.0
    yield_max_dist_m: float = 20.0
    yield_max_lat_m: float = 6.0
    yield_min_cross_angle_rad: float = 0.8
    yield_max_speed_mps: float = 2.0
    yield_other_min_speed_mps: float = 2.0

    def steps(self, seconds: float, dt: float) -> int:
        """``seconds`` as a whole number of steps of ``dt`` (at least 1)."""
        return max(1, round(seconds / dt))


DEFAULT_THRESHOLDS = TagThresholds()
