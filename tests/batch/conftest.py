"""Synthetic scenes for the batch tests, built with :func:`prosim.scene.make_scene`."""

from __future__ import annotations

import numpy as np
import pytest

from prosim.scene import (
    AgentType,
    LaneType,
    MapBuilder,
    MapFeatureKind,
    RoadEdgeType,
    RoadLineType,
    Scene,
    SceneSource,
    SignalState,
    make_scene,
)


def synthetic_scene(
    num_agents: int = 20,
    num_steps: int = 91,
    current_index: int = 10,
    seed: int = 0,
    sdc_index: int = 3,
    tracks_to_predict: tuple[int, ...] = (0, 7),
    scenario_id: str | None = "synthetic-0",
    origin: tuple[float, float] = (1000.0, -2000.0),
) -> Scene:
    """A scene with agents on a line (agent i at x = 5 * (i - sdc_index) m from the SDC at the
    current step, moving +x at 10 m/s) and one feature of every map kind."""
    rng = np.random.default_rng(seed)
    a, t = num_agents, num_steps
    ox, oy = origin
    time = (np.arange(t) - current_index) * 0.1
    x0 = 5.0 * (np.arange(a) - sdc_index)
    pos = np.zeros((a, t, 3))
    pos[..., 0] = ox + x0[:, None] + 10.0 * time[None, :]
    pos[..., 1] = oy + rng.normal(0, 0.1, size=(a, 1))
    heading = np.zeros((a, t))
    vel = np.zeros((a, t, 2))
    vel[..., 0] = 10.0
    size = np.tile(np.array([4.5, 2.0, 1.6]), (a, 1))
    valid = np.ones((a, t), bool)
    valid[1, :5] = False
    valid[2, 50:] = False
    types = np.full(a, int(AgentType.VEHICLE), np.int8)
    types[1] = AgentType.PEDESTRIAN
    types[2] = AgentType.CYCLIST
    mb = MapBuilder()
    lane_x = np.linspace(-100.0, 100.0, 11) + ox
    lane = np.stack([lane_x, np.full(11, oy), np.zeros(11)], axis=1)
    mb.add(100, MapFeatureKind.LANE, lane, subtype=int(LaneType.SURFACE_STREET), speed_limit=13.4)
    mb.add(101, MapFeatureKind.LANE, lane + [0, 3.5, 0], subtype=int(LaneType.FREEWAY))
    mb.add(200, MapFeatureKind.ROAD_LINE, lane + [0, 1.75, 0], subtype=int(RoadLineType.BROKEN_SINGLE_WHITE))
    mb.add(300, MapFeatureKind.ROAD_EDGE, lane + [0, -1.75, 0], subtype=int(RoadEdgeType.BOUNDARY))
    square = np.array([[0, 0, 0], [4, 0, 0], [4, 3, 0], [0, 3, 0]], float) + [ox + 20, oy + 5, 0]
    mb.add(400, MapFeatureKind.CROSSWALK, square)
    mb.add(500, MapFeatureKind.SPEED_BUMP, square + [10, 0, 0])
    mb.add(600, MapFeatureKind.DRIVEWAY, square + [20, 0, 0])
    mb.add(700, MapFeatureKind.STOP_SIGN, np.array([[ox + 30, oy - 3, 0]]))
    states = np.full((1, t), int(SignalState.GO), np.int8)
    states[0, 40:] = SignalState.STOP
    return make_scene(
        scenario_id=scenario_id,
        agent_ids=[f"agent{i}" for i in range(a)],
        agent_types=types,
        position=pos,
        heading=heading,
        velocity=vel,
        size=size,
        valid=valid,
        current_index=current_index,
        sdc_index=sdc_index,
        source=SceneSource("synthetic", "memory"),
        frame_name="test",
        map_builder=mb,
        signal_lane_ids=np.array([100]),
        signal_states=states,
        signal_stop_points=np.array([[ox + 50, oy, 0.0]]),
        tracks_to_predict=tracks_to_predict,
    )


@pytest.fixture
def scene() -> Scene:
    return synthetic_scene()


@pytest.fixture
def synth():
    """The :func:`synthetic_scene` factory."""
    return synthetic_scene
