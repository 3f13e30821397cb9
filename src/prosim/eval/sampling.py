"""Prompt sampling of the controllability evaluation (see :mod:`prosim.eval.runner`).

Prompts are labelled from the ground truth, then a seeded random order per (scene, prompt type) keeps the
first ``ceil(ratio * n)`` candidates, so the prompts at a lower ratio are a subset of those at a higher one.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from prosim.eval.config import TYPE_ORDER
from prosim.eval.controllability import PromptType, parse_condition
from prosim.eval.realism import sim_agent_indices
from prosim.prompts import AgentPrompts, ScenePrompts
from prosim.scene import Scene


def _scene_seed(seed: int, scene: Scene, index: int) -> list[int]:
    key = scene.scenario_id if scene.scenario_id else f"#{index}"
    return [int(seed) & 0xFFFFFFFF, zlib.crc32(key.encode())]


@dataclass(frozen=True)
class PromptPool:
    """All candidate prompts of one scene and a fixed random order per type (see the module doc).

    Attributes:
        full: the labelled prompts (:func:`prosim.labels.label_scene`).
        order: prompt type -> candidate indices in sampling order (goal/sketch: index into ``full.agents``;
            action: index into :attr:`actions`; text: index into :attr:`sentences`; interaction: index into
            ``full.interactions``).
    """

    full: ScenePrompts
    actions: tuple[tuple[int, int], ...]
    sentences: tuple[str, ...]
    order: Mapping[PromptType, np.ndarray]
    listed: tuple[str, ...] = ()

    @classmethod
    def build(cls, full: ScenePrompts, rng: np.random.Generator, listed: Sequence[str] = ()) -> PromptPool:
        """``listed``: agent ids that every sample names (with empty prompts where nothing is kept), e.g. the
        scene's agents valid at the current step (see :func:`listed_prompts`)."""
        goals = [i for i, a in enumerate(full.agents) if a.goal is not None]
        sketches = [i for i, a in enumerate(full.agents) if a.sketch is not None]
        actions = tuple((i, j) for i, a in enumerate(full.agents) for j in range(len(a.actions)))
        sentences = tuple(full.sentences()) if full.text else ()
        order = {
            PromptType.GOAL: np.asarray(goals, np.int64)[rng.permutation(len(goals))],
            PromptType.SKETCH: np.asarray(sketches, np.int64)[rng.permutation(len(sketches))],
            PromptType.ACTION: rng.permutation(len(actions)),
            PromptType.TEXT: rng.permutation(len(sentences)),
        }
        # drawn after the others, so their orders do not depend on whether interactions are evaluated
        order[PromptType.INTERACTION] = rng.permutation(len(full.interactions))
        return cls(full, actions, sentences, order, tuple(str(a) for a in listed))

    def count(self, kind: PromptType, ratio: float) -> int:
        """``ceil(ratio * n)`` candidates of ``kind`` are kept (``n`` = all of them)."""
        return math.ceil(float(ratio) * len(self.order[kind]) - 1e-9)

    def sample(self, condition: str | Sequence[PromptType], ratio: float) -> ScenePrompts:
        """The prompts of ``condition``'s types at ``ratio`` (nested across ratios; interactions only for a
        condition with the ``interaction`` type).

        Every labelled agent and every agent of :attr:`listed` is named (with empty prompts where nothing of
        its own was kept), so an empty condition gives the unconditional rollout with the same agent slots as
        the prompted ones.
        """
        types = parse_condition(condition) if isinstance(condition, str) else frozenset(condition)
        keep = {
            k: set(self.order[k][: self.count(k, ratio)].tolist()) if k in types else set()
            for k in (*TYPE_ORDER, PromptType.INTERACTION)
        }
        kept_actions: dict[int, list[int]] = {}
        for n in keep[PromptType.ACTION]:
            i, j = self.actions[n]
            kept_actions.setdefault(i, []).append(j)
        agents = []
        for i, ap in enumerate(self.full.agents):
            goal = ap.goal if i in keep[PromptType.GOAL] else None
            sketch = ap.sketch if i in keep[PromptType.SKETCH] else None
            acts = tuple(ap.actions[j] for j in sorted(kept_actions.get(i, [])))
            # every labelled (and listed) agent keeps an (possibly empty) entry: the collated agent slots, and
            # so the random draws per slot, are then the same for every condition (common random numbers)
            agents.append(AgentPrompts(agent=ap.agent, goal=goal, sketch=sketch, actions=acts))
        named = {a.agent for a in agents}
        agents += [AgentPrompts(agent=a) for a in self.listed if a not in named]
        lines = [self.sentences[n] for n in sorted(keep[PromptType.TEXT])]
        return ScenePrompts(
            scenario_id=self.full.scenario_id,
            agents=tuple(agents),
            interactions=tuple(self.full.interactions[n] for n in sorted(keep[PromptType.INTERACTION])),
            text="\n".join(lines) if lines else None,
        )

    def counts(self, ratio: float) -> dict[str, int]:
        return {k.value: self.count(k, ratio) for k in TYPE_ORDER}


def build_prompt_pools(scenes: Sequence[Scene], seed: int) -> list[PromptPool]:
    """Label every scene from its ground truth (``LabelConfig(seed)``, template text) and fix the sampling order."""
    return [build_prompt_pool(scene, seed, i) for i, scene in enumerate(scenes)]


def build_prompt_pool(scene: Scene, seed: int, index: int) -> PromptPool:
    """The pool of one scene, ``index`` its position in the evaluated scene list (see :func:`build_prompt_pools`)."""
    from prosim.labels import LabelConfig, label_scene

    full = label_scene(scene, LabelConfig(seed=int(seed)))
    live = [scene.agents.ids[k] for k in sim_agent_indices(scene)]
    return PromptPool.build(full, np.random.default_rng(_scene_seed(seed, scene, index)), live)


def listed_prompts(scene: Scene) -> ScenePrompts:
    """Empty prompts that name every agent valid at the current step.

    Collation keeps every agent valid at the current step anyway (``BatchConfig.agent_cap``); naming them
    all puts them in one tier, so every condition's rollout (prompted or not) has the same agent slots.
    """
    live = [scene.agents.ids[k] for k in sim_agent_indices(scene)]
    return ScenePrompts(scenario_id=scene.scenario_id, agents=tuple(AgentPrompts(agent=a) for a in live))
