"""Label one scene: goal points, route sketches, action tags, interactions and text.

Seeded and deterministic: the random parts (sketch noise and subset, text choices) draw from
``numpy.random.default_rng([seed, crc32(scenario_id)])``.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from prosim.labels.actions import ACTION_ORDER, ActionMasks, label_actions, mask_intervals
from prosim.labels.interactions import INTERACTION_ORDER, label_interactions
from prosim.labels.intervals import runs
from prosim.labels.lanes import LaneIndex
from prosim.labels.thresholds import DEFAULT_THRESHOLDS, TagThresholds
from prosim.prompts import (
    ActionTag,
    AgentPrompts,
    GoalPoint,
    InteractionTag,
    InteractionType,
    RouteSketch,
    ScenePrompts,
)
from prosim.prompts.schema import MIN_SKETCH_EXTENT_M
from prosim.scene import Scene


class TextMode(str, Enum):
    """How the scene text is produced: none, offline templates, or an OpenAI-compatible LLM server."""

    NONE = "none"
    TEMPLATE = "template"
    LLM = "llm"


@dataclass(frozen=True)
class LabelConfig:
    """Settings of :func:`label_scene`.

    Attributes:
        seed: random seed (combined with the scenario id).
        horizon_s: label window after the current step, seconds (8 s = 80 steps at 10 Hz).
        sketch_stride: route sketch keeps every ``sketch_stride``-th future step (paper: 5).
        sketch_noise_m: standard deviation of the Gaussian noise added to sketch points, metres (0.1).
        sketch_min_points: the random consecutive subset has at least this many points (5); agents with
            fewer sketch points get no sketch.
        text: :class:`TextMode`.
        num_sentences: sentences per scene (about 20, paper Appendix B.3).
        thresholds: :class:`TagThresholds`.
        llm_base_url / llm_model / llm_timeout_s: the OpenAI-compatible server for ``TextMode.LLM``.
    """

    seed: int = 0
    horizon_s: float = 8.0
    sketch_stride: int = 5
    sketch_noise_m: float = 0.1
    sketch_min_points: int = 5
    text: TextMode = TextMode.TEMPLATE
    num_sentences: int = 20
    thresholds: TagThresholds = field(default_factory=TagThresholds)
    llm_base_url: str = "http://127.0.0.1:8080"
    llm_model: str = "local"
    llm_timeout_s: float = 60.0


DEFAULT_LABEL_CONFIG = LabelConfig()


@dataclass(frozen=True)
class TrackLabels:
    """Tag masks of a set of tracks (the ground truth or a rollout) over one label window.

    Attributes:
        actions: :class:`ActionMasks` (``masks [A, K, W]``).
        pair_agents: ``[C]`` agent indices taking part in interactions.
        pair_masks: per :class:`InteractionType`, ``[C, C, W]`` bool.
    """

    actions: ActionMasks
    pair_agents: np.ndarray
    pair_masks: dict[InteractionType, np.ndarray]

    @property
    def dt(self) -> float:
        return self.actions.dt

    def interaction_mask(self, tag: InteractionType, a: int, b: int) -> np.ndarray:
        """``[W]`` mask of ``tag(a, b)`` for scene agent indices ``a``, ``b`` (all False if not a pair)."""
        w = self.actions.valid.shape[1]
        pa = np.flatnonzero(self.pair_agents == a)
        pb = np.flatnonzero(self.pair_agents == b)
        if pa.size == 0 or pb.size == 0:
            return np.zeros(w, bool)
        return self.pair_masks[InteractionType(tag)][pa[0], pb[0]]


def label_tracks(
    position: np.ndarray,
    heading: np.ndarray,
    valid: np.ndarray,
    dt: float,
    *,
    start: int,
    steps: int,
    agent_types: np.ndarray | None = None,
    lane_index: LaneIndex | None = None,
    thresholds: TagThresholds = DEFAULT_THRESHOLDS,
) -> TrackLabels:
    """Action and interaction masks of tracks ``position [A, T, 2]``, ``heading [A, T]``, ``valid [A, T]``
    over the window ``start .. start + steps - 1`` (see :func:`prosim.labels.actions.label_actions`)."""
    am = label_actions(
        position,
        heading,
        valid,
        dt,
        start=start,
        steps=steps,
        agent_types=agent_types,
        lane_index=lane_index,
        thresholds=thresholds,
    )
    cand, pm = label_interactions(am, agent_types, thresholds)
    return TrackLabels(am, cand, pm)


def horizon_steps(scene: Scene, horizon_s: float) -> int:
    """Number of window steps ``W`` (current step included) for ``horizon_s`` seconds, clipped to the scene."""
    return min(round(horizon_s / scene.dt), scene.num_steps - 1 - scene.current_index) + 1


def label_scene_tracks(
    scene: Scene, config: LabelConfig = DEFAULT_LABEL_CONFIG, lane_index: LaneIndex | None = None
) -> TrackLabels:
    """:func:`label_tracks` on the scene's ground truth (history included for the windows, steps after
    the horizon excluded)."""
    w = horizon_steps(scene, config.horizon_s)
    li = lane_index if lane_index is not None else LaneIndex.build(scene.map, config.thresholds)
    ag = scene.agents
    end = scene.current_index + w  # nothing after the horizon: a rollout of the horizon labels the same
    return label_tracks(
        ag.position[:, :end, :2],
        ag.heading[:, :end],
        ag.valid[:, :end],
        scene.dt,
        start=scene.current_index,
        steps=w,
        agent_types=ag.types,
        lane_index=li,
        thresholds=config.thresholds,
    )


def scene_rng(scene: Scene, seed: int) -> np.random.Generator:
    """The labeler's generator for ``scene``: ``default_rng([seed, crc32(scenario_id)])``."""
    key = zlib.crc32((scene.scenario_id or "").encode("utf-8"))
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, key])


def prompted_agents(scene: Scene, w: int) -> np.ndarray:
    """Indices of agents that get prompts: valid at the current step and at some later window step."""
    v = scene.agents.valid[:, scene.current_index : scene.current_index + w]
    return np.flatnonzero(v[:, 0] & v[:, 1:].any(axis=1))


def goals_and_sketches(
    scene: Scene, agents: np.ndarray, w: int, config: LabelConfig, rng: np.random.Generator
) -> tuple[list[GoalPoint | None], list[RouteSketch | None]]:
    """Goal = last valid future position and its time; sketch = every ``sketch_stride``-th future
    point + N(0, ``sketch_noise_m``²) noise, then a random consecutive subset of at least
    ``sketch_min_points`` points (paper Appendix B.1). Vectorised over ``agents``."""
    cur, dt = scene.current_index, scene.dt
    pos = scene.agents.position[agents, cur : cur + w, :2].astype(np.float64)
    val = scene.agents.valid[agents, cur : cur + w]
    fut = val.copy()
    fut[:, 0] = False
    last = w - 1 - fut[:, ::-1].argmax(axis=1)
    has_goal = fut.any(axis=1)
    steps_s = np.arange(config.sketch_stride, w, config.sketch_stride)
    sp = pos[:, steps_s]  # [n, S, 2]
    sv = val[:, steps_s]
    noise = rng.normal(0.0, config.sketch_noise_m, size=sp.shape)
    order = np.argsort(~sv, axis=1, kind="stable")  # valid points first, in time order
    sp = np.take_along_axis(sp + noise, order[..., None], axis=1)
    n_valid = sv.sum(axis=1)
    u1, u2 = rng.random(len(agents)), rng.random(len(agents))
    lo = config.sketch_min_points
    length = lo + np.floor(u1 * np.maximum(n_valid - lo + 1, 1)).astype(np.int64)
    length = np.minimum(length, n_valid)
    first = np.floor(u2 * np.maximum(n_valid - length + 1, 1)).astype(np.int64)
    goals: list[GoalPoint | None] = []
    sketches: list[RouteSketch | None] = []
    for i in range(len(agents)):  # object construction only; the arithmetic above is vectorised
        goals.append(
            GoalPoint(
                x=float(pos[i, last[i], 0]), y=float(pos[i, last[i], 1]), t=round(float(last[i] * dt), 6)
            )
            if has_goal[i]
            else None
        )
        if n_valid[i] >= lo:
            pts = sp[i, first[i] : first[i] + length[i]]
            ext = np.hypot(*(pts.max(axis=0) - pts.min(axis=0)))
            sketches.append(
                RouteSketch(points=tuple(map(tuple, np.round(pts, 3).tolist())))
                if ext >= MIN_SKETCH_EXTENT_M
                else None
            )
        else:
            sketches.append(None)
    return goals, sketches


def tags_from_labels(
    scene: Scene, labels: TrackLabels, agents: np.ndarray
) -> tuple[dict[int, list[ActionTag]], list[InteractionTag]]:
    """Action tags per agent index and interaction tags, from masks, for the ``agents`` given."""
    dt = labels.dt
    keep = np.zeros(scene.num_agents, bool)
    keep[agents] = True
    a, k, s, e = mask_intervals(labels.actions.masks)
    actions: dict[int, list[ActionTag]] = {}
    for ai, ki, si, ei in zip(a.tolist(), k.tolist(), s.tolist(), e.tolist()):
        if keep[ai]:
            actions.setdefault(ai, []).append(
                ActionTag(tag=ACTION_ORDER[ki], t_start=round(si * dt, 6), t_end=round(ei * dt, 6))
            )
    inter: list[InteractionTag] = []
    ids = scene.agents.ids
    c = labels.pair_agents.size
    for it in INTERACTION_ORDER:
        m = labels.pair_masks[it]
        if c == 0 or not m.any():
            continue
        r, s, e = runs(m.reshape(c * c, -1))
        for ri, si, ei in zip(r.tolist(), s.tolist(), e.tolist()):
            ia, ib = int(labels.pair_agents[ri // c]), int(labels.pair_agents[ri % c])
            if keep[ia] and keep[ib]:
                inter.append(
                    InteractionTag(
                        tag=it, agents=(ids[ia], ids[ib]), t_start=round(si * dt, 6), t_end=round(ei * dt, 6)
                    )
                )
    return actions, inter


def label_scene(
    scene: Scene, config: LabelConfig = DEFAULT_LABEL_CONFIG, lane_index: LaneIndex | None = None
) -> ScenePrompts:
    """All ProSim-Instruct prompts of ``scene`` from its ground truth (see the module doc)."""
    w = horizon_steps(scene, config.horizon_s)
    rng = scene_rng(scene, config.seed)
    labels = label_scene_tracks(scene, config, lane_index)
    agents = prompted_agents(scene, w)
    goals, sketches = goals_and_sketches(scene, agents, w, config, rng)
    actions, inter = tags_from_labels(scene, labels, agents)
    ids = scene.agents.ids
    per_agent = tuple(
        AgentPrompts(agent=ids[a], goal=goals[i], sketch=sketches[i], actions=tuple(actions.get(int(a), ())))
        for i, a in enumerate(agents.tolist())
    )
    prompts = ScenePrompts(scenario_id=scene.scenario_id, agents=per_agent, interactions=tuple(inter))
    if config.text != TextMode.NONE:
        from prosim.labels.text import generate_text

        horizon = (w - 1) * scene.dt
        if config.text == TextMode.LLM:
            from prosim.labels.llm import LLMTextGenerator

            text = LLMTextGenerator(config.llm_base_url, config.llm_model, config.llm_timeout_s).generate(
                scene, prompts, horizon=horizon, num_sentences=config.num_sentences, seed=config.seed
            )
        else:
            text = "\n".join(
                s.text
                for s in generate_text(
                    scene, prompts, rng, horizon=horizon, num_sentences=config.num_sentences
                )
            )
        prompts = prompts.model_copy(update={"text": text or None})
    return prompts
