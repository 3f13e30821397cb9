"""Conflicting prompts: which prompt type a model follows when two disagree (paper: Goal > Sketch >
Action ≈ Text).

For each chosen agent two futures are built: its logged one and an *alternative*, the logged future of
another moving vehicle moved rigidly onto this agent's current pose (so it starts where the agent is,
heading its way, at a plausible speed), kept only when the two end at least ``min_separation_m`` apart.
From a future every prompt type is derived as the labels are from logs: the goal is its last position
and time, the sketch its positions every second, the action tags the labeler's tags on it
(:func:`prosim.labels.scoring.label_rollout`), the text the template sentences of those tags.

A pair ``(X, Y)`` gives the agent prompt X from one future and prompt Y from the other; the rollout
*follows X* when its mean distance to X's future is the smaller. Every pair runs twice with the futures
swapped (X from the log and Y from the alternative, then the reverse), so a model's pull toward the logged
behaviour cancels out: ``follow_first`` is the fraction of (agent, run) cases following X; 50 % means no
preference. Each type alone (from the alternative future) is the reference ``alone`` rows: how often that
type on its own moves the agent to the alternative.

Python: :func:`conflict_benchmark` -> :class:`ConflictReport` (``.markdown()``); CLI: ``prosim conflicts``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from prosim.errors import ConfigError
from prosim.prompts import AgentPrompts, GoalPoint, RouteSketch, ScenePrompts
from prosim.scene import AgentType, Scene

#: the conflicting pairs (first, second) of the benchmark
PAIRS: tuple[tuple[str, str], ...] = (
    ("goal", "sketch"),
    ("sketch", "action"),
    ("goal", "action"),
    ("action", "text"),
)
TYPES = ("goal", "sketch", "action", "text")


@dataclass(frozen=True)
class ConflictConfig:
    """Settings of the conflicting-prompt benchmark.

    Attributes:
        agents_per_scene: most agents per scene that get a conflict (the others are simulated unprompted).
        min_separation_m: the two futures must end at least this far apart (m).
        future_steps: steps rolled out and compared (10 Hz).
        seed: agent / alternative choice and rollout seed. temperature: sampling temperature (0 = the
            most likely rollout).
        pairs: the pairs to run; types: the single-type references to run.
    """

    agents_per_scene: int = 6
    min_separation_m: float = 8.0
    future_steps: int = 80
    seed: int = 0
    temperature: float = 0.0
    pairs: tuple[tuple[str, str], ...] = PAIRS
    types: tuple[str, ...] = TYPES

    def __post_init__(self) -> None:
        for a, b in self.pairs:
            for t in (a, b):
                if t not in TYPES:
                    raise ConfigError(f"unknown prompt type {t!r}; expected one of {TYPES}", field="pairs")
        for t in self.types:
            if t not in TYPES:
                raise ConfigError(f"unknown prompt type {t!r}; expected one of {TYPES}", field="types")


@dataclass
class ConflictRow:
    """One row: ``first`` vs ``second`` (``second`` None for a type alone); ``follow_first`` the
    fraction of cases following ``first``'s future; ``n`` cases; ``mean_gap_m`` the mean of
    ``d(second's future) - d(first's future)`` (m; positive = nearer ``first``)."""

    first: str
    second: str | None
    follow_first: float
    n: int
    mean_gap_m: float


@dataclass
class ConflictReport:
    """The benchmark result: rows, the scenes and agents used, and notes (types not evaluated)."""

    rows: list[ConflictRow] = field(default_factory=list)
    scenes: list[str] = field(default_factory=list)
    agents: int = 0
    notes: list[str] = field(default_factory=list)
    policy: str = ""

    def markdown(self) -> str:
        """The table as Markdown."""
        lines = [
            f"Conflicting prompts, {self.policy}: {self.agents} agents in {len(self.scenes)} scenes "
            f"({', '.join(self.scenes)}), each pair run with the two futures swapped.",
            "",
            "| prompts | follows the first | cases | mean distance gap (m) |",
            "|---|---|---|---|",
        ]
        for r in self.rows:
            name = f"{r.first} vs {r.second}" if r.second else f"{r.first} alone (vs the log)"
            lines.append(f"| {name} | {100 * r.follow_first:.0f} % | {r.n} | {r.mean_gap_m:+.2f} |")
        lines += [f"\n{n}" for n in self.notes]
        return "\n".join(lines) + "\n"


def _future(scene: Scene, i: int, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c = scene.current_index
    sl = slice(c, c + w)
    return (
        scene.agents.position[i, sl, :2].astype(np.float64),
        scene.agents.heading[i, sl].astype(np.float64),
        scene.agents.valid[i, sl],
    )


def _transplant(scene: Scene, src: int, dst: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """``src``'s future (window ``w`` steps from the current one) moved rigidly onto ``dst``'s current pose."""
    p, h, _ = _future(scene, src, w)
    q, g, _ = _future(scene, dst, 1)
    rot = g[0] - h[0]
    c, s = np.cos(rot), np.sin(rot)
    d = p - p[0]
    moved = np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]], -1) + q[0]
    return moved, h + rot


def choose_conflicts(
    scene: Scene, config: ConflictConfig, rng: np.random.Generator
) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """``(agent, log pos [W, 2], log heading [W], alt pos [W, 2], alt heading [W])`` per chosen agent
    (``W = future_steps + 1``, from the current step): moving vehicles valid over the whole window."""
    w = config.future_steps + 1
    c = scene.current_index
    if c + w > scene.num_steps:
        raise ConfigError(
            f"scene {scene.scenario_id!r} has {scene.num_steps - c - 1} future steps; the benchmark "
            f"needs {config.future_steps}",
            field="future_steps",
        )
    valid = scene.agents.valid[:, c : c + w].all(axis=1)
    moved = np.linalg.norm(scene.agents.position[:, c + w - 1, :2] - scene.agents.position[:, c, :2], axis=-1)
    cand = np.flatnonzero(valid & (scene.agents.types == int(AgentType.VEHICLE)) & (moved > 10.0))
    out = []
    for i in rng.permutation(cand):
        if len(out) >= config.agents_per_scene:
            break
        lp, lh, _ = _future(scene, int(i), w)
        for j in rng.permutation(cand):
            if j == i:
                continue
            ap, ah = _transplant(scene, int(j), int(i), w)
            if np.linalg.norm(ap[-1] - lp[-1]) >= config.min_separation_m:
                out.append((int(i), lp, lh, ap, ah))
                break
    return out


def prompts_of_future(
    scene: Scene, agent: int, pos: np.ndarray, head: np.ndarray, rng: np.random.Generator
) -> dict[str, Any]:
    """Every prompt type of one future (``pos [W, 2]``, ``head [W]`` from the current step):
    ``{"goal": GoalPoint, "sketch": RouteSketch, "action": [ActionTag], "text": str | None}``."""
    from prosim.labels.labeler import tags_from_labels
    from prosim.labels.scoring import label_rollout
    from prosim.labels.text import describe_prompts

    dt = scene.dt
    aid = scene.agents.ids[agent]
    last = pos.shape[0] - 1
    goal = GoalPoint(x=float(pos[last, 0]), y=float(pos[last, 1]), t=round(last * dt, 6))
    step = max(1, round(1.0 / dt))
    sketch = RouteSketch(points=tuple((float(x), float(y)) for x, y in pos[step::step]))
    labels, _, _ = label_rollout(scene, pos[None, 1:], head[None, 1:], agent_ids=[aid])
    tags = tags_from_labels(scene, labels, np.array([agent]))[0].get(agent, [])
    tags = [t for t in tags if t.t_end > t.t_start]
    sentences = describe_prompts(
        scene, ScenePrompts(agents=(AgentPrompts(agent=aid, actions=tuple(tags)),)), rng
    )
    text = "\n".join(s.text for s in sentences) or None
    return {"goal": goal, "sketch": sketch, "action": tags, "text": text}


def _entry(aid: str, kinds: dict[str, dict[str, Any]]) -> tuple[AgentPrompts, list[str]]:
    """``kinds``: type -> prompts of the future that type comes from."""
    goal = kinds["goal"]["goal"] if "goal" in kinds else None
    sketch = kinds["sketch"]["sketch"] if "sketch" in kinds else None
    actions = tuple(kinds["action"]["action"]) if "action" in kinds else ()
    text = [kinds["text"]["text"]] if "text" in kinds and kinds["text"]["text"] else []
    return AgentPrompts(agent=aid, goal=goal, sketch=sketch, actions=actions), text


def conflict_benchmark(
    policy: Any,
    scenes: Sequence[Scene],
    config: ConflictConfig = ConflictConfig(),
    supports_text: bool = True,
    label: str = "",
) -> ConflictReport:
    """Run the benchmark (see the module doc) with ``policy`` (a :class:`prosim.sim.RolloutPolicy`)."""
    import torch

    from prosim.sim import SimConfig, Simulator

    sim = Simulator(policy, SimConfig(future_steps=config.future_steps, temperature=config.temperature))
    rng = np.random.default_rng(config.seed)
    report = ConflictReport(scenes=[s.scenario_id or "?" for s in scenes], policy=label)
    acc: dict[tuple[str, str | None], list[tuple[bool, float]]] = {}
    pairs = [p for p in config.pairs if supports_text or "text" not in p]
    types = [t for t in config.types if supports_text or t != "text"]
    if len(pairs) < len(config.pairs) or len(types) < len(config.types):
        report.notes.append("the policy reads no text: the text rows are not evaluated")
    for scene in scenes:
        chosen = choose_conflicts(scene, config, rng)
        if not chosen:
            report.notes.append(f"{scene.scenario_id}: no agent with a conflicting alternative")
            continue
        report.agents += len(chosen)
        futures = [
            (
                i,
                (lp, prompts_of_future(scene, i, lp, lh, rng)),
                (ap, prompts_of_future(scene, i, ap, ah, rng)),
            )
            for i, lp, lh, ap, ah in chosen
        ]
        runs: list[tuple[tuple[str, str | None], dict[str, int]]] = []  # key, type -> 0 log / 1 alt
        for a, b in pairs:
            runs.append(((a, b), {a: 0, b: 1}))
            runs.append(((a, b), {a: 1, b: 0}))
        for t in types:
            runs.append(((t, None), {t: 1}))
        for key, source in runs:
            entries, texts = [], []
            for i, log_f, alt_f in futures:
                kinds = {t: (log_f, alt_f)[s][1] for t, s in source.items()}
                entry, text = _entry(scene.agents.ids[i], kinds)
                entries.append(entry)
                texts += text
            prompts = ScenePrompts(agents=tuple(entries), text="\n".join(texts) if texts else None)
            with torch.no_grad():
                ro = sim.rollout([scene], [prompts], seed=config.seed)
            ids = list(ro.agent_ids[0])
            first = key[0]
            for i, log_f, alt_f in futures:
                slot = ids.index(scene.agents.ids[i])
                path = ro.position[0, 0, slot]  # [T, 2]
                target = (log_f, alt_f)[source[first]][0][1:]
                other = (log_f, alt_f)[1 - source[first]][0][1:]
                d_first = float(np.linalg.norm(path - target, axis=-1).mean())
                d_other = float(np.linalg.norm(path - other, axis=-1).mean())
                acc.setdefault(key, []).append((d_first < d_other, d_other - d_first))
    for key in [*pairs, *[(t, None) for t in types]]:
        vals = acc.get(key, [])
        if vals:
            report.rows.append(
                ConflictRow(
                    key[0],
                    key[1],
                    float(np.mean([v[0] for v in vals])),
                    len(vals),
                    float(np.mean([v[1] for v in vals])),
                )
            )
    return report
