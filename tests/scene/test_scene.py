"""The scene model validates on construction and is immutable."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from prosim.errors import SceneValidationError
from prosim.scene import (
    AgentType,
    LaneType,
    MapBuilder,
    MapFeatureKind,
    MapRelation,
    SceneSource,
    SignalState,
    make_scene,
    wrap_angle,
)


def _scene(num_agents: int = 3, steps: int = 91, **overrides):
    rng = np.random.default_rng(0)
    builder = MapBuilder()
    builder.add(101, MapFeatureKind.LANE, np.array([[0.0, 0.0], [10.0, 0.0]]), LaneType.SURFACE_STREET, 13.4)
    builder.add(102, MapFeatureKind.LANE, np.array([[10.0, 0.0], [20.0, 0.0]]), LaneType.SURFACE_STREET)
    builder.add(7, MapFeatureKind.STOP_SIGN, np.array([[10.0, -2.0]]))
    builder.connect(101, 102, MapRelation.EXIT)
    builder.connect(102, 101, MapRelation.ENTRY)
    builder.connect(7, 101, MapRelation.STOP_CONTROLS)
    builder.connect(101, 999, MapRelation.LEFT_NEIGHBOR)  # unknown id: dropped
    kwargs = dict(
        scenario_id="s1",
        agent_ids=[f"a{i}" for i in range(num_agents)],
        agent_types=np.full(num_agents, AgentType.VEHICLE),
        position=rng.normal(size=(num_agents, steps, 3)) + 1000.0,
        heading=rng.normal(size=(num_agents, steps)) * 5,
        velocity=rng.normal(size=(num_agents, steps, 2)),
        size=np.tile([4.5, 2.0, 1.6], (num_agents, 1)),
        valid=np.ones((num_agents, steps), bool),
        current_index=10,
        sdc_index=1,
        source=SceneSource("test", "memory"),
        frame_name="test",
        map_builder=builder,
        signal_lane_ids=np.array([101]),
        signal_states=np.full((1, steps), SignalState.GO),
        signal_stop_points=np.array([[1010.0, 1000.0, 0.0]]),
        tracks_to_predict=[0, 2],
    )
    kwargs.update(overrides)
    return make_scene(**kwargs), builder


def test_recentred_on_sdc_and_headings_wrapped():
    scene, builder = _scene()
    assert np.allclose(scene.agents.position[1, 10], 0.0, atol=1e-5)
    origin = np.array(scene.frame.origin)
    assert origin.shape == (3,) and np.all(np.abs(origin) > 900)
    h = scene.agents.heading
    assert (h > -np.pi).all() and (h <= np.pi).all()
    assert builder.dropped_references == 1
    assert scene.map.neighbors(0, MapRelation.EXIT).tolist() == [1]
    assert scene.map.neighbors(2, MapRelation.STOP_CONTROLS).tolist() == [0]
    assert scene.signals.lane_index.tolist() == [0]
    assert np.allclose(scene.signals.stop_points[0] + origin, [1010, 1000, 0], atol=1e-3)


def test_arrays_are_read_only_and_scene_is_frozen():
    scene, _ = _scene()
    with pytest.raises(ValueError):
        scene.agents.position[0, 0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        scene.sdc_index = 0  # type: ignore[misc]


def test_invalid_steps_are_zeroed():
    valid = np.ones((3, 91), bool)
    valid[2, 50:] = False
    scene, _ = _scene(valid=valid)
    assert (scene.agents.position[2, 50:] == 0).all() and (scene.agents.heading[2, 50:] == 0).all()


def test_nan_coordinate_names_agent():
    pos = np.zeros((3, 91, 3)) + 5
    pos[2, 40, 0] = np.nan
    with pytest.raises(SceneValidationError, match=r"agents.position\[2, 40, 0\].*'a2'"):
        _scene(position=pos)


def test_bad_indices_and_duplicate_ids():
    with pytest.raises(SceneValidationError, match="sdc_index"):
        _scene(sdc_index=5)
    with pytest.raises(SceneValidationError, match="current_index"):
        _scene(current_index=91)
    with pytest.raises(SceneValidationError, match="tracks_to_predict"):
        _scene(tracks_to_predict=[3])
    with pytest.raises(SceneValidationError, match="duplicate agent id"):
        _scene(agent_ids=["x", "y", "x"])
    with pytest.raises(SceneValidationError, match="type"):
        _scene(agent_types=np.array([1, 2, 9]))


def test_error_names_source_file():
    with pytest.raises(SceneValidationError, match=r"^memory, field sdc_index: sdc_index -1"):
        _scene(sdc_index=-1)


def test_summary_counts():
    scene, _ = _scene()
    s = scene.summary()
    assert s["num_agents"] == 3 and s["agents_by_type"]["vehicle"] == 3
    assert s["map_features"]["lane"] == 2 and s["map_features"]["stop_sign"] == 1
    assert s["lanes_with_signal_states"] == 1 and s["sdc_id"] == "a1"


@pytest.mark.parametrize("angle", [-7.0, -np.pi, np.pi, 0.0, 3.5, 100.0])
def test_wrap_angle_range(angle):
    w = float(wrap_angle(np.array(angle)))
    assert -np.pi < w <= np.pi
    assert np.isclose(np.cos(w), np.cos(angle)) and np.isclose(np.sin(w), np.sin(angle))


def test_coordinates_beyond_float32_precision_are_refused():
    pos = np.zeros((3, 91, 3))
    pos[2, 5, 1] = 1e39  # overflows float32
    with pytest.raises(SceneValidationError, match=r"agents.position\[2, 5, 1\].*expected \|value\|"):
        _scene(position=pos)
