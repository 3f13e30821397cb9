"""Rendering shared by the CLI, the demo and the web editor."""

from prosim.viz.render import (
    PromptMarks,
    SceneRenderer,
    Trajectories,
    box_corners,
    prompt_marks,
    render_frame,
    write_strip,
    write_video,
)

__all__ = [
    "PromptMarks",
    "SceneRenderer",
    "Trajectories",
    "box_corners",
    "prompt_marks",
    "render_frame",
    "write_strip",
    "write_video",
]
