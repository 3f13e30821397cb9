"""Prompt-following scores: did a rollout obey its prompts?

Each prompt gets a pass/fail and a continuous score in ``[0, 1]`` (1 = perfectly followed), from the
same rules that made the labels:

* **goal** ``GoalPoint(x, y, t)``: distance ``d`` (m) between the agent at time ``t`` and the goal;
  passes when ``d <= goal_radius_m``; score ``exp(-d / goal_radius_m)``.
* **sketch**: each sketch point is matched to the rollout path (its polyline from the current
  position), in order (matched path positions never go backwards; a dynamic programme minimises the
  summed distance); ``d`` = mean matched distance (m); passes when ``d <= sketch_radius_m``; score
  ``exp(-d / sketch_radius_m)``.
* **action tag**: the labeler (:func:`prosim.labels.labeler.label_tracks`, same thresholds) runs on the
  rollout; the agreement is the fraction of the tag's steps ``round(t_start/dt)..round(t_end/dt)`` at
  which the rollout has the same tag; passes when it is at least ``tag_agreement``; score = agreement.
* **interaction**: the same for the pair's interaction masks.
* **text**: the sentence grammar (:func:`prosim.labels.text.parse_sentence`) turns each sentence into
  tags, scored as above; a sentence passes when all its tags pass, its score is their mean. Scene
  property sentences and sentences the grammar does not cover are not scored (``skipped``).

Rollout arrays cover the ``T`` steps *after* the current step (row ``j`` is time ``(j + 1) * dt``), the
layout of ``prosim.sim.Rollout``; the scene's history up to the current step is prepended so the
labeler's windows match the ground truth's. Prompts of agents missing from the rollout are skipped.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from prosim.errors import PromptValidationError
from prosim.labels.labeler import TrackLabels, horizon_steps, label_tracks
from prosim.labels.lanes import LaneIndex
from prosim.labels.thresholds import TagThresholds
from prosim.prompts import ActionType, InteractionType, ScenePrompts
from prosim.scene import Scene


class PromptKind(str, Enum):
    GOAL = "goal"
    SKETCH = "sketch"
    ACTION = "action"
    INTERACTION = "interaction"
    TEXT = "text"


@dataclass(frozen=True)
class ScoreConfig:
    """Pass criteria.

    Attributes:
        goal_radius_m: a goal passes within this distance (m) at its time.
        sketch_radius_m: a sketch passes when its points lie on average within this distance (m)
            of the path, in order.
        tag_agreement: an action / interaction tag passes when the rollout's labels agree over at
            least this fraction of its interval.
        horizon_s: label window (s), as for the labels.
        thresholds: labeler thresholds (must be those that made the labels).
    """

    goal_radius_m: float = 2.0
    sketch_radius_m: float = 1.0
    tag_agreement: float = 0.7
    horizon_s: float = 8.0
    thresholds: TagThresholds = field(default_factory=TagThresholds)


DEFAULT_SCORE_CONFIG = ScoreConfig()


@dataclass(frozen=True)
class PromptScore:
    """One prompt's result: ``value`` is metres (goal, sketch) or the agreement fraction (tags, text)."""

    kind: PromptKind
    agents: tuple[str, ...]
    tag: str | None
    passed: bool
    score: float
    value: float
    detail: str = ""


@dataclass(frozen=True)
class ScoreReport:
    """All prompt scores of one rollout, plus the number of prompts not scored."""

    scores: tuple[PromptScore, ...]
    skipped: int = 0

    def _sel(self, kind: PromptKind | str | None) -> list[PromptScore]:
        return [s for s in self.scores if kind is None or s.kind == PromptKind(kind)]

    def pass_rate(self, kind: PromptKind | str | None = None) -> float:
        """Fraction of (``kind``) prompts passed; NaN if none."""
        sel = self._sel(kind)
        return float(np.mean([s.passed for s in sel])) if sel else float("nan")

    def mean_score(self, kind: PromptKind | str | None = None) -> float:
        sel = self._sel(kind)
        return float(np.mean([s.score for s in sel])) if sel else float("nan")

    def summary(self) -> dict[str, Any]:
        """``{kind: {"n", "pass_rate", "mean_score"}}`` plus ``all`` and ``skipped``."""
        out: dict[str, Any] = {}
        for k in [None, *PromptKind]:
            sel = self._sel(k)
            if sel:
                out["all" if k is None else k.value] = {
                    "n": len(sel),
                    "pass_rate": self.pass_rate(k),
                    "mean_score": self.mean_score(k),
                }
        out["skipped"] = self.skipped
        return out


def _sketch_distance(sketch: np.ndarray, path: np.ndarray) -> float:
    """Mean distance of ordered ``sketch [N, 2]`` points to ordered ``path [P, 2]`` with monotone matching."""
    if path.shape[0] == 1:
        return float(np.linalg.norm(sketch - path[0], axis=1).mean())
    a, b = path[:-1], path[1:]
    ab = b - a
    denom = np.maximum((ab * ab).sum(-1), 1e-12)
    u = np.clip(((sketch[:, None, :] - a[None]) * ab[None]).sum(-1) / denom[None], 0.0, 1.0)
    proj = a[None] + u[..., None] * ab[None]
    cost = np.linalg.norm(sketch[:, None, :] - proj, axis=-1)  # [N, S]
    best = cost[0]
    for i in range(1, cost.shape[0]):  # N <= a few dozen points
        best = cost[i] + np.minimum.accumulate(best)
    return float(best.min() / cost.shape[0])


def _fraction(mask: np.ndarray, t0: float, t1: float, dt: float) -> float:
    k0, k1 = round(t0 / dt), round(t1 / dt)
    n = k1 - k0 + 1
    seg = mask[k0 : k1 + 1]
    return float(seg.sum() / n) if n > 0 else 0.0


def _track_arrays(
    scene: Scene, position: np.ndarray, heading: np.ndarray, valid: np.ndarray, agent_ids: Sequence[str]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scene history (steps ``0..current``) + rollout future, for all scene agents: ``[A, cur+1+T, ...]``."""
    cur = scene.current_index
    n, t = scene.num_agents, position.shape[1]
    rows = np.array([scene.agents.index_of(a) for a in agent_ids], dtype=np.int64)
    pos = np.zeros((n, cur + 1 + t, 2))
    head = np.zeros((n, cur + 1 + t))
    val = np.zeros((n, cur + 1 + t), bool)
    pos[:, : cur + 1] = scene.agents.position[:, : cur + 1, :2]
    head[:, : cur + 1] = scene.agents.heading[:, : cur + 1]
    val[:, : cur + 1] = scene.agents.valid[:, : cur + 1]
    pos[rows, cur + 1 :] = position[..., :2]
    head[rows, cur + 1 :] = heading
    val[rows, cur + 1 :] = valid
    present = np.zeros(n, bool)
    present[rows] = True
    return pos, head, val, present


def label_rollout(
    scene: Scene,
    position: np.ndarray,
    heading: np.ndarray,
    valid: np.ndarray | None = None,
    *,
    agent_ids: Sequence[str] | None = None,
    config: ScoreConfig = DEFAULT_SCORE_CONFIG,
    lane_index: LaneIndex | None = None,
) -> tuple[TrackLabels, np.ndarray, np.ndarray]:
    """Run the labeler on a rollout of ``scene`` (``position [A, T, 2]`` etc., steps after the current one).

    Returns ``(labels, window positions [A_scene, W, 2], present [A_scene])``."""
    position = np.asarray(position, np.float64)
    heading = np.asarray(heading, np.float64)
    if position.ndim != 3 or heading.shape != position.shape[:2]:
        raise PromptValidationError(
            f"expected position [A, T, 2] and heading [A, T], got {list(position.shape)} "
            f"and {list(heading.shape)}",
            field="rollout",
        )
    valid = np.ones(heading.shape, bool) if valid is None else np.asarray(valid, bool)
    ids = list(scene.agents.ids[: position.shape[0]]) if agent_ids is None else [str(a) for a in agent_ids]
    if len(ids) != position.shape[0]:
        raise PromptValidationError(
            f"{len(ids)} agent ids for {position.shape[0]} rollout rows", field="agent_ids"
        )
    pos, head, val, present = _track_arrays(scene, position, heading, valid, ids)
    w = min(horizon_steps(scene, config.horizon_s), position.shape[1] + 1)
    li = lane_index if lane_index is not None else LaneIndex.build(scene.map, config.thresholds)
    end = scene.current_index + w  # as for the ground truth: nothing after the horizon
    labels = label_tracks(
        pos[:, :end],
        head[:, :end],
        val[:, :end],
        scene.dt,
        start=scene.current_index,
        steps=w,
        agent_types=scene.agents.types,
        lane_index=li,
        thresholds=config.thresholds,
    )
    return labels, pos[:, scene.current_index : scene.current_index + w], present


def score_rollout(
    scene: Scene,
    prompts: ScenePrompts,
    position: np.ndarray,
    heading: np.ndarray,
    valid: np.ndarray | None = None,
    *,
    agent_ids: Sequence[str] | None = None,
    config: ScoreConfig = DEFAULT_SCORE_CONFIG,
    lane_index: LaneIndex | None = None,
) -> ScoreReport:
    """Score one rollout of ``scene`` against ``prompts``.

    Args:
        position: ``[A, T, 2]`` metres, scene frame, the ``T`` steps after ``scene.current_index``.
        heading: ``[A, T]`` rad. valid: ``[A, T]`` (default all True).
        agent_ids: scene agent id of each row (default: ``scene.agents.ids[:A]``).
    """
    labels, win_pos, present = label_rollout(
        scene, position, heading, valid, agent_ids=agent_ids, config=config, lane_index=lane_index
    )
    dt = scene.dt
    w = win_pos.shape[1]
    win_val = labels.actions.valid
    idx = {a: i for i, a in enumerate(scene.agents.ids)}
    out: list[PromptScore] = []
    skipped = 0

    def action_score(agent: str, tag: ActionType, t0: float, t1: float) -> PromptScore | None:
        i = idx.get(agent)
        if i is None or not present[i]:
            return None
        frac = _fraction(labels.actions.mask(tag)[i], t0, t1, dt)
        return PromptScore(PromptKind.ACTION, (agent,), tag.value, frac >= config.tag_agreement, frac, frac)

    def pair_score(tag: InteractionType, a: str, b: str, t0: float, t1: float) -> PromptScore | None:
        ia, ib = idx.get(a), idx.get(b)
        if ia is None or ib is None or not (present[ia] and present[ib]):
            return None
        frac = _fraction(labels.interaction_mask(tag, ia, ib), t0, t1, dt)
        return PromptScore(
            PromptKind.INTERACTION, (a, b), tag.value, frac >= config.tag_agreement, frac, frac
        )

    for ap in prompts.agents:
        i = idx.get(ap.agent)
        if i is None or not present[i]:
            skipped += (ap.goal is not None) + (ap.sketch is not None) + len(ap.actions)
            continue
        if ap.goal is not None:
            k = round(ap.goal.t / dt)
            if k < w and win_val[i, k]:
                d = float(np.hypot(win_pos[i, k, 0] - ap.goal.x, win_pos[i, k, 1] - ap.goal.y))
            else:
                d = float("inf")
            out.append(
                PromptScore(
                    PromptKind.GOAL,
                    (ap.agent,),
                    None,
                    d <= config.goal_radius_m,
                    float(np.exp(-d / config.goal_radius_m)),
                    d,
                )
            )
        if ap.sketch is not None:
            path = win_pos[i][win_val[i]]
            d = _sketch_distance(ap.sketch.as_array(), path) if path.shape[0] else float("inf")
            out.append(
                PromptScore(
                    PromptKind.SKETCH,
                    (ap.agent,),
                    None,
                    d <= config.sketch_radius_m,
                    float(np.exp(-d / config.sketch_radius_m)),
                    d,
                )
            )
        for tag in ap.actions:
            r = action_score(ap.agent, tag.tag, tag.t_start, tag.t_end)
            out.append(r) if r is not None else None
    for it in prompts.interactions:
        r = pair_score(it.tag, it.agents[0], it.agents[1], it.t_start, it.t_end)
        if r is None:
            skipped += 1
        else:
            out.append(r)
    if prompts.text:
        from prosim.labels.text import parse_sentence

        horizon = (horizon_steps(scene, config.horizon_s) - 1) * dt
        for line in prompts.sentences():
            parsed = parse_sentence(line, scene, horizon)
            if parsed is None or not parsed.tags:
                skipped += 1
                continue
            parts = []
            for pt in parsed.tags:
                if len(pt.agents) == 1:
                    parts.append(action_score(pt.agents[0], ActionType(pt.tag), pt.t_start, pt.t_end))
                else:
                    parts.append(
                        pair_score(InteractionType(pt.tag), pt.agents[0], pt.agents[1], pt.t_start, pt.t_end)
                    )
            if any(p is None for p in parts):
                skipped += 1
                continue
            sc = float(np.mean([p.score for p in parts]))  # type: ignore[union-attr]
            out.append(
                PromptScore(
                    PromptKind.TEXT,
                    tuple(a for pt in parsed.tags for a in pt.agents),
                    None,
                    all(p.passed for p in parts),
                    sc,
                    sc,
                    line,
                )
            )  # type: ignore[union-attr]
    return ScoreReport(tuple(out), skipped)


def score_rollouts(
    rollout: Any,
    scenes: Sequence[Scene],
    prompts: Sequence[ScenePrompts],
    *,
    config: ScoreConfig = DEFAULT_SCORE_CONFIG,
) -> list[list[ScoreReport]]:
    """Score a batched rollout (``position [B, M, A, T, 2]``, ``heading [B, M, A, T]``, ``valid``,
    ``agent_ids`` per scene, as ``prosim.sim.Rollout``): ``[B][M]`` reports."""
    pos = np.asarray(rollout.position)
    head = np.asarray(rollout.heading)
    val = np.asarray(rollout.valid)
    out = []
    for b, (scene, pr) in enumerate(zip(scenes, prompts)):
        ids = [str(a) for a in rollout.agent_ids[b]]
        keep = [j for j, a in enumerate(ids) if a not in ("", "None")]
        li = LaneIndex.build(scene.map, config.thresholds)
        out.append(
            [
                score_rollout(
                    scene,
                    pr,
                    pos[b, m][keep],
                    head[b, m][keep],
                    val[b, m][keep],
                    agent_ids=[ids[j] for j in keep],
                    config=config,
                    lane_index=li,
                )
                for m in range(pos.shape[1])
            ]
        )
    return out
