"""Rendering writes real images and videos, and draws prompted agents in their own colours."""

from __future__ import annotations

import numpy as np
import pytest

from prosim.errors import ProsimError
from prosim.scene import (
    AgentType,
    LaneType,
    MapBuilder,
    MapFeatureKind,
    RoadEdgeType,
    RoadLineType,
    SceneSource,
    SignalState,
    make_scene,
)
from prosim.viz import SceneRenderer, Trajectories, box_corners, render_frame, write_strip, write_video
from prosim.viz.render import PROMPT_COLORS, UNPROMPTED_COLOR


def _road_scene():
    t = 91
    builder = MapBuilder()
    xs = np.linspace(-60, 60, 25)
    builder.add(1, MapFeatureKind.LANE, np.stack([xs, np.full_like(xs, -1.75)], 1), LaneType.SURFACE_STREET)
    builder.add(
        2, MapFeatureKind.LANE, np.stack([xs[::-1], np.full_like(xs, 1.75)], 1), LaneType.SURFACE_STREET
    )
    builder.add(
        3, MapFeatureKind.ROAD_LINE, np.stack([xs, np.zeros_like(xs)], 1), RoadLineType.SOLID_DOUBLE_YELLOW
    )
    builder.add(4, MapFeatureKind.ROAD_EDGE, np.stack([xs, np.full_like(xs, -3.5)], 1), RoadEdgeType.BOUNDARY)
    builder.add(
        5, MapFeatureKind.ROAD_EDGE, np.stack([xs[::-1], np.full_like(xs, 3.5)], 1), RoadEdgeType.BOUNDARY
    )
    builder.add(6, MapFeatureKind.CROSSWALK, np.array([[20, -3.5], [24, -3.5], [24, 3.5], [20, 3.5]]))
    steps = np.arange(t) * 0.1
    pos = np.zeros((3, t, 2))
    pos[0, :, 0] = -40 + 10 * steps
    pos[0, :, 1] = -1.75
    pos[1, :, 0] = -55 + 10 * steps
    pos[1, :, 1] = -1.75
    pos[2, :, 0] = 40 - 8 * steps
    pos[2, :, 1] = 1.75
    heading = np.zeros((3, t))
    heading[2] = np.pi
    scene = make_scene(
        scenario_id="road",
        agent_ids=["ego", "follower", "oncoming"],
        agent_types=np.array([AgentType.VEHICLE] * 3),
        position=pos,
        heading=heading,
        velocity=np.zeros((3, t, 2)),
        size=np.tile([4.5, 2.0, 1.5], (3, 1)),
        valid=np.ones((3, t), bool),
        current_index=10,
        sdc_index=0,
        source=SceneSource("test", "memory"),
        frame_name="test",
        map_builder=builder,
        signal_lane_ids=np.array([1]),
        signal_states=np.full((1, t), SignalState.STOP),
        signal_stop_points=np.array([[19.0, -1.75, 0.0]]),
    )
    return scene


def test_box_corners_of_rotated_box():
    c = box_corners(np.array([1.0, 2.0]), np.pi / 2, np.array([4.0, 2.0]))
    assert np.allclose(c, [[0.0, 4.0], [0.0, 0.0], [2.0, 0.0], [2.0, 4.0]])


def test_frame_png_is_an_image(tmp_path):
    import imageio.v3 as iio

    path = render_frame(_road_scene(), tmp_path / "frame.png")
    image = iio.imread(path)
    assert image.ndim == 3 and image.shape[0] > 200 and image.std() > 5


def test_prompted_agent_gets_its_own_colour():
    from types import SimpleNamespace as NS

    scene = _road_scene()
    prompts = NS(
        agents=[NS(agent="follower", goal=NS(x=30.0, y=-1.75, t=8.0), sketch=None, actions=[])],
        text="Let <A2> stop.",
    )
    renderer = SceneRenderer(scene, prompts=prompts)
    try:
        colors = renderer.agent_colors
        # the unprompted ego keeps the plain colour; the goal's agent and the text's agent get their own
        assert colors[0] == UNPROMPTED_COLOR
        assert colors[1] == PROMPT_COLORS[0] and colors[2] == PROMPT_COLORS[1]
        assert len(renderer.marks.captions) == 1 and renderer.marks.goals[1].tolist() == [30.0, -1.75]
        a = renderer.to_rgb(10)
        b = renderer.to_rgb(90)
        assert a.shape == b.shape and (a != b).any()
    finally:
        renderer.close()


def test_future_overrides_log_only_for_simulated_agents():
    scene = _road_scene()
    fut = np.full((1, 80, 2), 7.0, np.float32)
    traj = Trajectories.from_future(
        scene, fut, np.zeros((1, 80)), np.ones((1, 80), bool), agent_index=np.array([2])
    )
    assert traj.num_steps == 91
    assert np.allclose(traj.position[2, 11:], 7.0)
    assert np.allclose(traj.position[0], scene.agents.position[0, :, :2])


def test_video_and_strip(tmp_path):
    scene = _road_scene()
    mp4 = write_video(scene, tmp_path / "v.mp4", start=70)
    gif = write_video(scene, tmp_path / "v.gif", start=80)
    strip = write_strip(scene, tmp_path / "s.png")
    assert mp4.stat().st_size > 1000 and gif.stat().st_size > 1000 and strip.stat().st_size > 1000
    assert not list(tmp_path.glob(".*tmp*"))
    with pytest.raises(ProsimError, match="expected .mp4 or .gif"):
        write_video(scene, tmp_path / "v.avi")
