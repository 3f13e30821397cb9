"""Analytic trajectories give exactly the expected tags, bounds within ±0.5 s (issue 4 acceptance)."""

from __future__ import annotations

import labels_synth as S
import numpy as np
import pytest

from prosim.labels import TagThresholds
from prosim.labels.intervals import runs, smooth
from prosim.scene import AgentType


def test_constant_speed_straight() -> None:
    acts, inter, _ = S.label(S.scene([S.straight(10.0)], S.two_lane_map()))
    S.assert_tags(acts["100"], [("KeepSpeed", 0, 8), ("Straight", 0, 8), ("KeepLane", 0, 8)])
    assert inter == []


def test_decelerate_to_stop() -> None:
    speed = np.clip(10 - 2.5 * np.clip(S.times(), 0, None), 0, None)  # stops at 4 s
    acts, _, _ = S.label(S.scene([S.from_speed(speed)], S.two_lane_map()))
    S.assert_tags(
        acts["100"], [("Decelerate", 0, 4), ("Stopping", 4, 8), ("Straight", 0, 4), ("KeepLane", 0, 4)]
    )


def test_accelerate_from_rest() -> None:
    speed = np.clip(1.5 * S.times(), 0, None)
    acts, _, _ = S.label(S.scene([S.from_speed(speed)], S.two_lane_map()))
    S.assert_tags(acts["100"], [("Accelerate", 0, 8), ("Straight", 0, 8), ("KeepLane", 0, 8)])


@pytest.mark.parametrize("direction,name", [(1, "LeftTurn"), (-1, "RightTurn")])
def test_90_degree_turns(direction: int, name: str) -> None:
    acts, _, _ = S.label(S.scene([S.turn(direction, v=8.0, t0=2.0, dur=3.0)]))
    S.assert_tags(acts["100"], [("KeepSpeed", 0, 8), ("Straight", 0, 2), (name, 2, 5), ("Straight", 5, 8)])


@pytest.mark.parametrize("direction,name,y0", [(1, "LeftLaneChange", 0.0), (-1, "RightLaneChange", S.LANE_W)])
def test_lane_change_on_two_lane_map(direction: int, name: str, y0: float) -> None:
    acts, _, _ = S.label(
        S.scene([S.lane_change(direction, v=10.0, t0=3.0, dur=3.0, y0=y0)], S.two_lane_map())
    )
    S.assert_tags(
        acts["100"],
        [("KeepSpeed", 0, 8), ("Straight", 0, 8), ("KeepLane", 0, 3), (name, 3, 6), ("KeepLane", 6, 8)],
    )


def test_lane_change_without_neighbor_edges_uses_offset_jump() -> None:
    b = S.MapBuilder()
    xs = np.linspace(-100, 400, 60)
    b.add(1, S.MapFeatureKind.LANE, np.stack([xs, np.zeros_like(xs)], -1))
    b.add(2, S.MapFeatureKind.LANE, np.stack([xs, np.full_like(xs, S.LANE_W)], -1))
    acts, _, _ = S.label(S.scene([S.lane_change(1)], b))
    assert [t for t in acts["100"] if t[0] == "LeftLaneChange"]


def test_parked_car() -> None:
    track = (np.tile([5.0, 3.0], (S.T, 1)), np.full(S.T, 0.3))
    acts, _, _ = S.label(S.scene([track], S.two_lane_map()))
    S.assert_tags(acts["100"], [("Parked", 0, 8)])


def test_following_pair() -> None:
    acts, inter, _ = S.label(S.scene([S.straight(10.0, x0=15.0), S.straight(10.0)], S.two_lane_map()))
    assert [(i[0], i[1]) for i in inter] == [("Following", ("101", "100"))]
    assert abs(inter[0][2]) <= 0.5 and abs(inter[0][3] - 8) <= 0.5
    for a in ("100", "101"):
        S.assert_tags(acts[a], [("KeepSpeed", 0, 8), ("Straight", 0, 8), ("KeepLane", 0, 8)])


def test_parallel_driving_pair() -> None:
    _, inter, _ = S.label(S.scene([S.straight(10.0, y=S.LANE_W), S.straight(10.0, y=0.0)], S.two_lane_map()))
    assert [(i[0], i[1]) for i in inter] == [("ParallelDriving", ("100", "101"))]


def test_bypassing_pair() -> None:
    fast = S.straight(12.0, y=S.LANE_W, x0=-12.0)  # passes the slow one at 3 s
    slow = S.straight(8.0, y=0.0)
    _, inter, _ = S.label(S.scene([fast, slow], S.two_lane_map()))
    byp = [i for i in inter if i[0] == "ByPassing"]
    assert [(i[1]) for i in byp] == [("100", "101")]
    assert byp[0][2] <= 3.0 <= byp[0][3]


def test_merging_ahead_of_another() -> None:
    merger = S.lane_change(1, v=10.0, t0=2.0, dur=3.0, y0=0.0)
    other = S.straight(9.0, y=S.LANE_W, x0=-15.0)
    acts, inter, _ = S.label(S.scene([merger, other], S.two_lane_map()))
    assert [t for t in acts["100"] if t[0] == "LeftLaneChange"]
    merges = [i for i in inter if i[0] == "Merging"]
    assert [m[1] for m in merges] == [("100", "101")]


def test_yielding_to_crossing_agent() -> None:
    speed = np.clip(6 - 3.0 * np.clip(S.times(), 0, None), 0, None)  # stops at 2 s, 6 m before x=10
    waiter = S.from_speed(speed)
    crosser = S.crossing(v=8.0, x=14.0, t_cross=4.0)
    _, inter, _ = S.label(S.scene([waiter, crosser]))
    assert [(i[0], i[1]) for i in inter if i[0] == "Yielding"] == [("Yielding", ("100", "101"))]


def test_pedestrians_get_no_lane_tags() -> None:
    acts, _, _ = S.label(S.scene([S.straight(1.5)], S.two_lane_map(), types=[int(AgentType.PEDESTRIAN)]))
    S.assert_tags(acts["100"], [("KeepSpeed", 0, 8), ("Straight", 0, 8)])


def test_smoothing_merges_short_gaps_and_drops_short_runs() -> None:
    m = np.zeros((1, 81), bool)
    m[0, 0:20] = True  # 1.9 s
    m[0, 28:50] = True  # gap of 0.8 s -> merged
    m[0, 70:75] = True  # 0.4 s, and 2.0 s after the previous run -> dropped
    out = smooth(m, 0.1, 1.0, 1.0)
    _, s, e = runs(out)
    assert list(zip(s.tolist(), e.tolist())) == [(0, 49)]


def test_thresholds_change_the_result() -> None:
    speed = np.clip(10 - 0.4 * np.clip(S.times(), 0, None), 0, None)  # -0.4 m/s²: below the default 0.5
    sc = S.scene([S.from_speed(speed)])
    acts, _, _ = S.label(sc)
    assert [t[0] for t in acts["100"] if t[0] in ("Decelerate", "KeepSpeed")] == ["KeepSpeed"]
    acts, _, _ = S.label(sc, thresholds=TagThresholds(accel_mps2=0.2))
    assert [t[0] for t in acts["100"] if t[0] in ("Decelerate", "KeepSpeed")] == ["Decelerate"]


def test_labels_are_deterministic_and_seeded() -> None:
    sc = S.scene([S.turn(1), S.straight(10.0, y=S.LANE_W)], S.two_lane_map())
    _, _, a = S.label(sc, seed=3)
    _, _, b = S.label(sc, seed=3)
    _, _, c = S.label(sc, seed=4)
    assert a == b
    assert a.agents[0].sketch != c.agents[0].sketch
    assert a.agents[0].actions == c.agents[0].actions


def test_goal_and_sketch_follow_the_paper_recipe() -> None:
    sc = S.scene([S.straight(10.0)])
    _, _, p = S.label(sc, seed=0)
    ap = p.agents[0]
    assert (
        ap.goal is not None and ap.goal.t == pytest.approx(8.0) and ap.goal.x == pytest.approx(80.0, abs=1e-3)
    )
    pts = ap.sketch.as_array()
    assert 5 <= len(pts) <= 16
    # every point is a noisy 5th future step: x = 5 m * k (10 m/s * 0.5 s), |noise| small
    k = np.round(pts[:, 0] / 5.0)
    assert np.all(np.diff(k) == 1)
    assert np.abs(pts[:, 0] - 5.0 * k).max() < 0.5 and np.abs(pts[:, 1]).max() < 0.5
