"""The IDM baseline: car following, signals, yielding, lane connectivity, parked cars, batching."""

from __future__ import annotations

import numpy as np
import pytest

from prosim.scene import SignalState
from prosim.sim import IDM, ConstantVelocity, IDMConfig, RouteChoice, Simulator
from prosim.sim.lanes import LaneGraph


def _speed(ro, slot, t=-1):
    return float(np.linalg.norm(ro.velocity[0, 0, slot, t]))


def test_follower_brakes_behind_a_stopped_car_without_collision(make_straight):
    scene = make_straight([(0, 0, 12), (45, 0, 0)])
    ro = Simulator(IDM()).rollout([scene], num_rollouts=4, controllers={"11": "log"})
    gap = ro.position[0, :, 1, :, 0] - ro.position[0, :, 0, :, 0] - 4.5
    assert gap.min() > 0.5
    speed = np.linalg.norm(ro.velocity[0, :, 0], axis=-1)
    assert speed[:, -1].max() < 1.0, "the follower comes to (near) standstill"
    assert (np.diff(speed[:, 20:], axis=1) < 0.05).all(), "it brakes, not accelerates, while closing in"
    # constant velocity drives straight through the stopped car
    cv = Simulator(ConstantVelocity()).rollout([scene])
    assert (cv.position[0, 0, 1, :, 0] - cv.position[0, 0, 0, :, 0] - 4.5).min() < 0


def test_free_road_accelerates_to_desired_speed(make_straight):
    scene = make_straight([(0, 0, 5)])
    ro = Simulator(IDM(IDMConfig(speed_noise=0.0))).rollout([scene])
    v = np.linalg.norm(ro.velocity[0, 0, 0], axis=-1)
    assert v[0] < v[-1] <= 15.0 + 1e-3 and v[-1] > 12.0  # the lane limit is 15 m/s
    assert np.abs(ro.position[0, 0, 0, :, 1]).max() < 1e-3  # stays on the centreline
    assert (np.diff(ro.position[0, 0, 0, :, 0]) > 0).all()


@pytest.mark.parametrize(
    "state,stops",
    [
        (SignalState.STOP, True),
        (SignalState.ARROW_STOP, True),
        (SignalState.GO, False),
        (SignalState.FLASHING_CAUTION, False),
    ],
)
def test_signal_at_stop_line(make_straight, state, stops):
    scene = make_straight([(0, 0, 10)], signal=[int(state)] * 91, stop_x=35.0)
    ro = Simulator(IDM()).rollout([scene])
    front = ro.position[0, 0, 0, :, 0] + 4.5 / 2
    if stops:
        assert front.max() < 35.0 and _speed(ro, 0) < 0.5
    else:
        assert front.max() > 60.0


def test_red_turning_green_releases_the_queue(make_straight):
    scene = make_straight(
        [(0, 0, 10), (-15, 0, 10)],
        signal=[int(SignalState.STOP)] * 45 + [int(SignalState.GO)] * 46,
        stop_x=35.0,
    )
    ro = Simulator(IDM()).rollout([scene])
    front = ro.position[0, 0, 0, :, 0] + 2.25
    red_until = 45 - 11  # future step index where the signal turns green
    assert front[:red_until].max() < 35.0
    assert front[-1] > 40.0
    gap = ro.position[0, 0, 0, :, 0] - ro.position[0, 0, 1, :, 0] - 4.5
    assert gap.min() > 0.5


def test_yields_to_a_crossing_car(make_straight):
    """A car crossing on the perpendicular lane (log replay, it does not react) reaches the conflict
    point at the same time: IDM slows down and lets it pass; constant velocity collides."""
    scene = make_straight([(20, 0, 10), (60, -40, 10, np.pi / 2)], extra_lanes=True)
    for policy, ok in ((IDM(), True), (ConstantVelocity(), False)):
        ro = Simulator(policy).rollout([scene], controllers={"11": "log"})
        d = np.linalg.norm(ro.position[0, 0, 0] - ro.position[0, 0, 1], axis=-1)
        assert (d.min() > 5.0) == ok, type(policy).__name__


def test_follows_lane_connectivity_through_a_turn():
    """Lane 1 (+x) exits into lane 2, which curves left to +y: the IDM car follows it."""
    from prosim.scene import AgentType, MapBuilder, MapFeatureKind, MapRelation, SceneSource, make_scene

    mb = MapBuilder()
    xs = np.arange(-50.0, 0.01, 1.0)
    mb.add(1, MapFeatureKind.LANE, np.stack([xs, np.zeros_like(xs)], 1), subtype=2, speed_limit=10.0)
    phi = np.linspace(
        0.0, np.pi / 2, 30
    )  # quarter circle around (0, 20): (0, 0) heading +x -> (20, 20) heading +y
    mb.add(
        2,
        MapFeatureKind.LANE,
        np.stack([20 * np.sin(phi), 20 - 20 * np.cos(phi)], 1),
        subtype=2,
        speed_limit=10.0,
    )
    ys = np.arange(20.0, 200.0, 1.0)
    mb.add(3, MapFeatureKind.LANE, np.stack([np.full_like(ys, 20.0), ys], 1), subtype=2, speed_limit=10.0)
    mb.connect(1, 2, MapRelation.EXIT)
    mb.connect(2, 3, MapRelation.EXIT)
    t = np.arange(91) - 10
    pos = np.stack([-40 + 8 * t * 0.1, np.zeros(91)], -1)[None]
    scene = make_scene(
        scenario_id="turn",
        agent_ids=["1"],
        agent_types=np.array([int(AgentType.VEHICLE)]),
        position=pos,
        heading=np.zeros((1, 91)),
        velocity=np.tile([8.0, 0.0], (1, 91, 1)),
        size=np.array([[4.5, 2.0, 1.5]]),
        valid=np.ones((1, 91), bool),
        current_index=10,
        sdc_index=0,
        source=SceneSource("synthetic", "turn"),
        frame_name="t",
        map_builder=mb,
    )
    graph = LaneGraph.build(scene.map)
    assert graph.num_lanes == 3 and graph.succ.tolist() == [1, 2]
    ro = Simulator(IDM(IDMConfig(route=RouteChoice.STRAIGHT))).rollout([scene])
    end = ro.position[0, 0, 0, -1] + np.asarray(scene.frame.origin[:2])
    assert end[1] > 25.0 and abs(end[0] - 20.0) < 1.0, f"ended at {end}"
    assert ro.heading[0, 0, 0, -1] == pytest.approx(np.pi / 2, abs=0.05)


def test_parked_car_stays_and_batch_of_two_scenes(make_straight):
    parked = make_straight([(0, 0, 8), (30, 3.5, 0)], scenario_id="parked")
    other = make_straight([(0, 0, 10), (40, 0, 0), (-30, 0, 10)], scenario_id="queue")
    ro = Simulator(IDM()).rollout([parked, other], num_rollouts=2)
    assert ro.position.shape[:3] == (2, 2, 3)
    start = parked.agents.position[1, 10, :2] - parked.agents.position[0, 10, :2]
    np.testing.assert_allclose(ro.position[0, :, 1], np.broadcast_to(start, (2, 80, 2)), atol=1e-5)
    single = Simulator(IDM()).rollout([parked], num_rollouts=2)
    assert single.valid[0].sum() == ro.valid[0, :, :2].sum()
    assert np.isfinite(ro.position).all()


def test_idm_paths_on_a_map_without_lanes_go_straight() -> None:
    """A scene whose map has no lanes (e.g. road edges only) gives straight off-lane paths, not an IndexError."""
    import numpy as np

    from prosim.sim.lanes import LaneGraph, build_paths

    empty = np.zeros(0)
    graph = LaneGraph(
        feature=np.zeros(0, np.int64),
        offsets=np.zeros(1, np.int64),
        points=np.zeros((0, 2)),
        tangent=empty,
        arclen=empty,
        length=empty,
        speed_limit=empty,
        succ_offsets=np.zeros(1, np.int64),
        succ=np.zeros(0, np.int64),
        straight=np.zeros(0, np.int64),
        lane_of_feature=np.zeros(0, np.int64),
        spacing=1.0,
    )
    pos = np.array([[0.0, 0.0], [5.0, 1.0]])
    heading = np.array([0.0, 0.5])
    paths = build_paths(
        graph,
        pos,
        heading,
        heading,
        np.ones(2, bool),
        2,
        np.random.default_rng(0),
        False,
        10,
        1.0,
        5.0,
        np.zeros(0, np.int64),
        np.zeros((0, 2)),
    )
    assert paths.points.shape == (4, 10, 2) and not paths.on_lane.any()
    assert np.isfinite(paths.points).all()
    # agent-major rows: agent 1's paths start at its position and follow its heading
    step = paths.points[2, 1] - paths.points[2, 0]
    assert np.allclose(paths.points[2, 0], pos[1], atol=1e-6)
    assert np.allclose(step / np.linalg.norm(step), [np.cos(0.5), np.sin(0.5)], atol=1e-6)
