"""Synthetic scenes for the simulator tests: straight roads, car-following, a signalised junction."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from prosim.scene import AgentType, MapBuilder, MapFeatureKind, MapRelation, Scene, SceneSource, make_scene

T_TOTAL = 91
CURRENT = 10
DT = 0.1


def straight_lane_scene(
    cars: list[tuple[float, float, float]],
    lane_length: float = 400.0,
    num_steps: int = T_TOTAL,
    signal: list[int] | None = None,
    stop_x: float | None = None,
    gaps: dict[int, list[int]] | None = None,
    scenario_id: str = "straight",
    extra_lanes: bool = False,
) -> Scene:
    """Cars on one straight lane along +x (y = 0), each logged at constant speed.

    Args:
        cars: ``(x, y, speed m/s[, heading rad])`` at the current step per car, logged at constant
            velocity; car 0 is the SDC.
        signal: optional per-step WOMD signal states of a lane that starts at ``stop_x``.
        gaps: ``{car: [steps]}`` where the log has no observation.
    """
    n = len(cars)
    off = np.array([1000.0, 2000.0])  # source-frame offset: the scene frame re-centres on the SDC
    t = np.arange(num_steps) - CURRENT
    pos = np.zeros((n, num_steps, 3))
    vel = np.zeros((n, num_steps, 2))
    heading = np.zeros((n, num_steps))
    for i, car in enumerate(cars):
        x0, y0, v = car[:3]
        h = car[3] if len(car) > 3 else 0.0
        pos[i, :, 0] = x0 + v * np.cos(h) * t * DT + off[0]
        pos[i, :, 1] = y0 + v * np.sin(h) * t * DT + off[1]
        pos[i, :, 2] = 5.0
        vel[i, :, 0] = v * np.cos(h)
        vel[i, :, 1] = v * np.sin(h)
        heading[i] = h
    valid = np.ones((n, num_steps), bool)
    for i, steps in (gaps or {}).items():
        valid[i, steps] = False
    size = np.tile(np.array([4.5, 2.0, 1.6]), (n, 1))
    mb = MapBuilder()
    if signal is None:
        xs = np.arange(-100.0, lane_length, 1.0)
        mb.add(
            100, MapFeatureKind.LANE, np.stack([xs, np.zeros_like(xs)], 1) + off, subtype=2, speed_limit=15.0
        )
    else:
        assert stop_x is not None
        xa = np.arange(-100.0, stop_x + 0.01, 1.0)
        xb = np.arange(stop_x, stop_x + 30.01, 1.0)
        xc = np.arange(stop_x + 30.0, lane_length, 1.0)
        for fid, xs in ((100, xa), (101, xb), (102, xc)):
            mb.add(
                fid,
                MapFeatureKind.LANE,
                np.stack([xs, np.zeros_like(xs)], 1) + off,
                subtype=2,
                speed_limit=15.0,
            )
        mb.connect(100, 101, MapRelation.EXIT)
        mb.connect(101, 102, MapRelation.EXIT)
    if extra_lanes:
        ys = np.arange(-60.0, 60.0, 1.0)
        mb.add(
            200,
            MapFeatureKind.LANE,
            np.stack([np.full_like(ys, 60.0), ys], 1) + off,
            subtype=2,
            speed_limit=15.0,
        )
    for fid, y in ((300, 2.0), (301, -2.0)):
        xs = np.arange(-100.0, lane_length, 5.0)
        mb.add(fid, MapFeatureKind.ROAD_EDGE, np.stack([xs, np.full_like(xs, y)], 1) + off, subtype=1)
    kwargs = {}
    if signal is not None:
        kwargs = {
            "signal_lane_ids": np.array([101]),
            "signal_states": np.array([signal], np.int8),
            "signal_stop_points": np.array([[stop_x + off[0], off[1], 5.0]]),
        }
    return make_scene(
        scenario_id=scenario_id,
        agent_ids=[str(10 + i) for i in range(n)],
        agent_types=np.full(n, int(AgentType.VEHICLE)),
        position=pos,
        heading=heading,
        velocity=vel,
        size=size,
        valid=valid,
        current_index=CURRENT,
        sdc_index=0,
        source=SceneSource("synthetic", "tests/sim"),
        frame_name="test",
        map_builder=mb,
        tracks_to_predict=list(range(n)),
        **kwargs,
    )


@pytest.fixture
def make_straight() -> Callable[..., Scene]:
    return straight_lane_scene
