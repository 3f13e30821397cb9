"""Rendering of scenes, rollouts and prompts (PNG frames, PNG strips, MP4/GIF videos).

One module used by ``prosim demo``, ``prosim simulate`` and the web editor. The style follows the
paper's figures: unprompted agents are green; each prompted agent gets its own colour; goal points
are crosses, route sketches are dots, and action tags and text are captions under the figure.

All coordinates are in the scene frame (metres). Matplotlib runs with the Agg backend, so no screen is
needed.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection, PolyCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from prosim.errors import ProsimError  # noqa: E402
from prosim.scene import MapFeatureKind, RoadLineType, Scene, SignalState  # noqa: E402
from prosim.utils.atomic import atomic_write  # noqa: E402

UNPROMPTED_COLOR = "#2ca02c"
SDC_COLOR = "#1f1f1f"
PROMPT_COLORS = ("#1f77b4", "#d62728", "#9467bd", "#ff7f0e", "#e377c2", "#17becf", "#8c564b", "#bcbd22")
SIGNAL_COLORS = {
    SignalState.STOP: "#d62728",
    SignalState.ARROW_STOP: "#d62728",
    SignalState.FLASHING_STOP: "#d62728",
    SignalState.CAUTION: "#ffbf00",
    SignalState.ARROW_CAUTION: "#ffbf00",
    SignalState.FLASHING_CAUTION: "#ffbf00",
    SignalState.GO: "#2ca02c",
    SignalState.ARROW_GO: "#2ca02c",
}
_YELLOW_LINES = {
    RoadLineType.BROKEN_SINGLE_YELLOW,
    RoadLineType.BROKEN_DOUBLE_YELLOW,
    RoadLineType.SOLID_SINGLE_YELLOW,
    RoadLineType.SOLID_DOUBLE_YELLOW,
    RoadLineType.PASSING_DOUBLE_YELLOW,
}
_BROKEN_LINES = {
    RoadLineType.BROKEN_SINGLE_WHITE,
    RoadLineType.BROKEN_SINGLE_YELLOW,
    RoadLineType.BROKEN_DOUBLE_YELLOW,
}


@dataclass(frozen=True)
class Trajectories:
    """Agent poses over a timeline, scene frame.

    Attributes:
        position: ``[A, T, 2]`` metres.
        heading: ``[A, T]`` radians.
        valid: ``[A, T]`` bool.
        size: ``[A, 2]`` (length, width) metres, used for the drawn boxes.
        current_index: the step that separates history (log) from the simulated future.
    """

    position: np.ndarray
    heading: np.ndarray
    valid: np.ndarray
    size: np.ndarray
    current_index: int

    @classmethod
    def from_scene(cls, scene: Scene) -> Trajectories:
        """The logged trajectories of ``scene`` (all steps)."""
        return cls(
            np.asarray(scene.agents.position[..., :2]),
            np.asarray(scene.agents.heading),
            np.asarray(scene.agents.valid),
            _agent_box_size(scene),
            scene.current_index,
        )

    @classmethod
    def from_future(
        cls,
        scene: Scene,
        position: np.ndarray,
        heading: np.ndarray,
        valid: np.ndarray,
        agent_index: np.ndarray | None = None,
    ) -> Trajectories:
        """History from the log up to ``current_index``, then a simulated future.

        Args:
            position: ``[A', T_f, 2]`` simulated future positions (scene frame).
            heading: ``[A', T_f]``; valid: ``[A', T_f]``.
            agent_index: ``[A']`` index of each simulated agent in ``scene.agents`` (default
                ``arange(A')``); ``-1`` entries are padding. Agents not simulated keep their log.
        """
        position = np.asarray(position, np.float32)
        a_sim, t_f = position.shape[:2]
        idx = np.arange(a_sim) if agent_index is None else np.asarray(agent_index)
        ci = scene.current_index
        t = ci + 1 + t_f
        a = scene.num_agents
        pos = np.zeros((a, t, 2), np.float32)
        head = np.zeros((a, t), np.float32)
        val = np.zeros((a, t), bool)
        n_log = min(t, scene.num_steps)
        pos[:, :n_log] = scene.agents.position[:, :n_log, :2]
        head[:, :n_log] = scene.agents.heading[:, :n_log]
        val[:, :n_log] = scene.agents.valid[:, :n_log]
        keep = idx >= 0
        rows = idx[keep]
        pos[rows, ci + 1 :] = position[keep]
        head[rows, ci + 1 :] = np.asarray(heading)[keep]
        val[rows, ci + 1 :] = np.asarray(valid, bool)[keep]
        return cls(pos, head, val, _agent_box_size(scene), ci)

    @property
    def num_steps(self) -> int:
        return int(self.position.shape[1])


def _agent_box_size(scene: Scene) -> np.ndarray:
    size = scene.agents.size[:, :, :2]
    valid = scene.agents.valid
    ci = scene.current_index
    out = np.where(valid[:, ci, None], size[:, ci], 0.0)
    # agents invalid at the current step: use their first valid size
    first = np.argmax(valid, axis=1)
    fallback = size[np.arange(scene.num_agents), first]
    out = np.where((out <= 0).any(axis=1, keepdims=True), fallback, out)
    return np.maximum(out, 0.3).astype(np.float32)


def box_corners(position: np.ndarray, heading: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Corners ``[..., 4, 2]`` of oriented boxes at ``position [..., 2]``, ``heading [...]``,
    ``size [..., 2]`` (length, width), counter-clockwise from front-left."""
    half = np.asarray(size, np.float64)[..., None, :] / 2.0
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], np.float64)
    local = signs * half
    c, s = np.cos(heading)[..., None], np.sin(heading)[..., None]
    x = local[..., 0] * c - local[..., 1] * s
    y = local[..., 0] * s + local[..., 1] * c
    return np.stack([x, y], axis=-1) + np.asarray(position)[..., None, :]


@dataclass(frozen=True)
class PromptMarks:
    """What to draw for the prompts of one scene: agent colours, goals, sketches, captions."""

    colors: dict[int, str]
    goals: dict[int, np.ndarray]
    sketches: dict[int, np.ndarray]
    captions: list[tuple[str, str]]

    @classmethod
    def empty(cls) -> PromptMarks:
        return cls({}, {}, {}, [])


def prompt_marks(scene: Scene, prompts: Any | None) -> PromptMarks:
    """Translate a ``prosim.prompts.ScenePrompts`` (or None) into drawable marks.

    Agents referenced in the text (``<A_i>``, ``<ego>``) count as prompted too.
    """
    if prompts is None:
        return PromptMarks.empty()
    import re

    colors: dict[int, str] = {}
    goals: dict[int, np.ndarray] = {}
    sketches: dict[int, np.ndarray] = {}
    captions: list[tuple[str, str]] = []

    def color_of(index: int) -> str:
        if index not in colors:
            colors[index] = PROMPT_COLORS[len(colors) % len(PROMPT_COLORS)]
        return colors[index]

    for agent_prompt in getattr(prompts, "agents", []) or []:
        index = scene.agents.index_of(str(agent_prompt.agent))
        color = color_of(index)
        label = f"A{index}"
        goal = getattr(agent_prompt, "goal", None)
        if goal is not None:
            goals[index] = np.array([goal.x, goal.y], np.float32)
        sketch = getattr(agent_prompt, "sketch", None)
        if sketch is not None:
            sketches[index] = np.asarray([tuple(p)[:2] for p in sketch.points], np.float32)
        for tag in getattr(agent_prompt, "actions", []) or []:
            name = getattr(tag.tag, "value", tag.tag)
            captions.append((color, f"{label}: {name} {tag.t_start:.1f}-{tag.t_end:.1f} s"))
    text = getattr(prompts, "text", None)
    if text:
        for match in re.finditer(r"<A_?(\d+)>|<ego>", text):
            index = scene.sdc_index if match.group(1) is None else int(match.group(1))
            if 0 <= index < scene.num_agents:
                color_of(index)
        captions.append(("#333333", f"Text: {text}"))
    return PromptMarks(colors, goals, sketches, captions)


class SceneRenderer:
    """Draws one scene's map once, then agent boxes for any step quickly (for videos).

    Args:
        scene: the scene whose map is drawn.
        trajectories: the poses to draw (default: the log).
        prompts: optional ``ScenePrompts`` drawn as in the paper's figures.
        view_radius: half-width of the view in metres around ``center`` (default: fit the agents).
        center: view centre ``[2]`` (default: the SDC at ``current_index``).
        figsize: inches.
        dpi: dots per inch.
    """

    def __init__(
        self,
        scene: Scene,
        trajectories: Trajectories | None = None,
        prompts: Any | None = None,
        view_radius: float | None = None,
        center: Sequence[float] | None = None,
        figsize: tuple[float, float] = (6.0, 6.0),
        dpi: int = 100,
        title: str | None = None,
        label_agents: bool = True,
    ) -> None:
        self.scene = scene
        self.traj = trajectories or Trajectories.from_scene(scene)
        self.marks = prompt_marks(scene, prompts)
        self.label_agents = label_agents
        n_captions = min(len(self.marks.captions), 8)
        height = figsize[1] + 0.22 * n_captions
        self.fig: Figure = plt.figure(figsize=(figsize[0], height), dpi=dpi)
        bottom = (0.22 * n_captions + 0.1) / height
        self.ax = self.fig.add_axes((0.02, bottom, 0.96, 1 - bottom - 0.06))
        self.ax.set_aspect("equal")
        self.ax.set_xticks([])
        self.ax.set_yticks([])
        self.ax.set_facecolor("#f4f4f4")
        ci = self.traj.current_index
        if center is None:
            sdc = scene.sdc_index
            center = (
                self.traj.position[sdc, ci]
                if self.traj.valid[sdc, ci]
                else self.traj.position[self.traj.valid].mean(0)
            )
        self.center = np.asarray(center, np.float32)
        if view_radius is None:
            pts = self.traj.position[self.traj.valid]
            spread = np.abs(pts - self.center).max() if len(pts) else 50.0
            view_radius = float(np.clip(spread + 10.0, 30.0, 120.0))
        self.view_radius = float(view_radius)
        self.ax.set_xlim(self.center[0] - view_radius, self.center[0] + view_radius)
        self.ax.set_ylim(self.center[1] - view_radius, self.center[1] + view_radius)
        self._draw_map()
        self._draw_prompts()
        for row, (color, text) in enumerate(self.marks.captions[:8]):
            short = text if len(text) < 110 else text[:107] + "..."
            self.fig.text(
                0.03, (0.22 * (n_captions - row - 1) + 0.08) / height, short, color=color, fontsize=8
            )
        self.label = title or ""
        self.title = self.ax.set_title(self.label, fontsize=9)
        self._boxes = PolyCollection([], zorder=5, linewidths=0.6)
        self.ax.add_collection(self._boxes)
        self._signals = self.ax.scatter([], [], s=14, zorder=4, marker="s")
        self._labels: list[Any] = []
        self._trails = LineCollection([], zorder=3, linewidths=1.0, alpha=0.5)
        self.ax.add_collection(self._trails)
        self.agent_colors = np.array([self._agent_color(i) for i in range(scene.num_agents)], dtype=object)

    def _agent_color(self, index: int) -> str:
        if index in self.marks.colors:
            return self.marks.colors[index]
        return UNPROMPTED_COLOR

    def _draw_map(self) -> None:
        rm = self.scene.map
        lanes, edges, white, yellow, white_b, yellow_b = [], [], [], [], [], []
        polys = []
        stops = []
        for f in range(rm.num_features):
            pts = rm.polyline(f)[:, :2]
            kind = MapFeatureKind(int(rm.kinds[f]))
            if kind == MapFeatureKind.LANE:
                lanes.append(pts)
            elif kind == MapFeatureKind.ROAD_EDGE:
                edges.append(pts)
            elif kind == MapFeatureKind.ROAD_LINE:
                sub = int(rm.subtypes[f])
                yellow_line = sub in {int(v) for v in _YELLOW_LINES}
                broken = sub in {int(v) for v in _BROKEN_LINES}
                if yellow_line:
                    (yellow_b if broken else yellow).append(pts)
                else:
                    (white_b if broken else white).append(pts)
            elif kind in (MapFeatureKind.CROSSWALK, MapFeatureKind.SPEED_BUMP, MapFeatureKind.DRIVEWAY):
                if len(pts) >= 3:
                    polys.append((kind, pts))
            elif kind == MapFeatureKind.STOP_SIGN and len(pts):
                stops.append(pts[0])
        ax = self.ax
        ax.add_collection(LineCollection(lanes, colors="#b0b0b0", linewidths=0.6, zorder=1))
        ax.add_collection(LineCollection(edges, colors="#202020", linewidths=1.2, zorder=2))
        ax.add_collection(LineCollection(white, colors="#8a8a8a", linewidths=0.7, zorder=1))
        ax.add_collection(
            LineCollection(white_b, colors="#8a8a8a", linewidths=0.7, linestyles="--", zorder=1)
        )
        ax.add_collection(LineCollection(yellow, colors="#d4a000", linewidths=0.9, zorder=1))
        ax.add_collection(
            LineCollection(yellow_b, colors="#d4a000", linewidths=0.9, linestyles="--", zorder=1)
        )
        fill = {
            MapFeatureKind.CROSSWALK: "#c8c8ff",
            MapFeatureKind.SPEED_BUMP: "#ffd0a0",
            MapFeatureKind.DRIVEWAY: "#e0e0e0",
        }
        if polys:
            ax.add_collection(
                PolyCollection(
                    [p for _, p in polys],
                    facecolors=[fill[k] for k, _ in polys],
                    edgecolors="none",
                    alpha=0.7,
                    zorder=0,
                )
            )
        if stops:
            s = np.asarray(stops)
            ax.scatter(s[:, 0], s[:, 1], marker="8", s=30, c="#c00000", zorder=4)

    def _draw_prompts(self) -> None:
        for index, goal in self.marks.goals.items():
            self.ax.scatter(
                [goal[0]], [goal[1]], marker="x", s=80, linewidths=2.5, c=self.marks.colors[index], zorder=7
            )
        for index, pts in self.marks.sketches.items():
            if len(pts):
                self.ax.scatter(pts[:, 0], pts[:, 1], marker="o", s=10, c=self.marks.colors[index], zorder=6)

    def draw(self, step: int, trail: bool = True) -> Figure:
        """Update the figure to show the agents at ``step``; returns the figure."""
        traj = self.traj
        step = int(np.clip(step, 0, traj.num_steps - 1))
        valid = traj.valid[:, step]
        corners = box_corners(traj.position[valid, step], traj.heading[valid, step], traj.size[valid])
        colors = self.agent_colors[valid]
        edge = np.where(np.flatnonzero(valid) == self.scene.sdc_index, SDC_COLOR, "#303030")
        self._boxes.set_verts(list(corners))
        self._boxes.set_facecolor(list(colors))
        self._boxes.set_edgecolor(list(edge))
        if trail:
            lo = max(0, step - 30)
            segs = []
            trail_colors = []
            for i in np.flatnonzero(valid):
                seg = traj.position[i, lo : step + 1][traj.valid[i, lo : step + 1]]
                if len(seg) > 1:
                    segs.append(seg)
                    trail_colors.append(self.agent_colors[i])
            self._trails.set_segments(segs)
            self._trails.set_color(trail_colors)
        sig = self.scene.signals
        if sig.num_lanes and step < sig.states.shape[1]:
            states = sig.states[:, step]
            known = states != SignalState.UNKNOWN
            self._signals.set_offsets(sig.stop_points[known, :2] if known.any() else np.zeros((0, 2)))
            self._signals.set_color(
                [SIGNAL_COLORS.get(SignalState(int(s)), "#888888") for s in states[known]]
            )
        for label in self._labels:
            label.remove()
        self._labels = []
        if self.label_agents:
            lo, hi = self.center - self.view_radius, self.center + self.view_radius
            for i in np.flatnonzero(valid):
                p = traj.position[i, step]
                prompted = i in self.marks.colors or i == self.scene.sdc_index
                if prompted and (p >= lo).all() and (p <= hi).all():
                    name = "ego" if i == self.scene.sdc_index else f"A{i}"
                    self._labels.append(
                        self.ax.text(
                            p[0] + 1.5,
                            p[1] + 1.5,
                            name,
                            fontsize=7,
                            zorder=8,
                            color=self.agent_colors[i] if i != self.scene.sdc_index else SDC_COLOR,
                        )
                    )
        t = (step - traj.current_index) * self.scene.dt
        prefix = f"{self.label}\n" if self.label else ""
        self.title.set_text(f"{prefix}{self.scene.scenario_id or ''}  t = {t:+.1f} s")
        return self.fig

    def to_rgb(self, step: int) -> np.ndarray:
        """``[H, W, 3]`` uint8 image of ``step``."""
        self.draw(step)
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        plt.close(self.fig)


def save_png(fig: Figure, path: str | os.PathLike[str]) -> Path:
    """Write ``fig`` as PNG atomically."""
    target = Path(path)
    with atomic_write(target, "wb") as handle:
        fig.savefig(handle, format="png")
    return target


def render_frame(
    scene: Scene,
    path: str | os.PathLike[str],
    trajectories: Trajectories | None = None,
    prompts: Any | None = None,
    step: int | None = None,
    **kwargs: Any,
) -> Path:
    """Render one step (default the current step) of ``scene`` to a PNG."""
    renderer = SceneRenderer(scene, trajectories, prompts, **kwargs)
    try:
        renderer.draw(renderer.traj.current_index if step is None else step)
        return save_png(renderer.fig, path)
    finally:
        renderer.close()


def write_strip(
    scene: Scene,
    path: str | os.PathLike[str],
    trajectories: Trajectories | None = None,
    prompts: Any | None = None,
    steps: Iterable[int] | None = None,
    **kwargs: Any,
) -> Path:
    """A PNG strip of several steps side by side (default: current, +2.5 s, +5 s, end)."""
    renderer = SceneRenderer(scene, trajectories, prompts, **kwargs)
    try:
        ci, last = renderer.traj.current_index, renderer.traj.num_steps - 1
        steps = (
            list(steps) if steps is not None else sorted({ci, min(ci + 25, last), min(ci + 50, last), last})
        )
        images = [renderer.to_rgb(s) for s in steps]
    finally:
        renderer.close()
    strip = np.concatenate(images, axis=1)
    import imageio.v3 as iio

    target = Path(path)
    with atomic_write(target, "wb") as handle:
        handle.write(iio.imwrite("<bytes>", strip, extension=".png"))
    return target


def write_video(
    scene: Scene,
    path: str | os.PathLike[str],
    trajectories: Trajectories | None = None,
    prompts: Any | None = None,
    fps: int = 10,
    start: int | None = None,
    **kwargs: Any,
) -> Path:
    """Write the rollout as MP4 (``.mp4``, via imageio-ffmpeg) or GIF (``.gif``).

    Frames run from ``start`` (default: the current step) to the last step.
    """
    target = Path(path)
    suffix = target.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise ProsimError(f"unsupported video suffix {suffix!r}; expected .mp4 or .gif", path=target)
    renderer = SceneRenderer(scene, trajectories, prompts, **kwargs)
    try:
        first = renderer.traj.current_index if start is None else start
        frames = [renderer.to_rgb(s) for s in range(first, renderer.traj.num_steps)]
    finally:
        renderer.close()
    import imageio.v2 as imageio

    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.tmp{suffix}")
    try:
        if suffix == ".mp4":
            # even frame sizes for yuv420p
            h, w = frames[0].shape[:2]
            frames = [f[: h - h % 2, : w - w % 2] for f in frames]
            writer = imageio.get_writer(
                tmp, fps=fps, codec="libx264", quality=7, macro_block_size=1, ffmpeg_log_level="error"
            )
        else:
            writer = imageio.get_writer(tmp, mode="I", duration=1.0 / fps, loop=0)
        with writer:
            for frame in frames:
                writer.append_data(frame)
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()
    return target
