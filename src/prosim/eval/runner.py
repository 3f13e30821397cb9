"""The evaluation pipeline behind ``prosim eval``: realism, controllability and runtime of one policy.

One call of :func:`evaluate` (or :func:`evaluate_rollout_file` for precomputed rollouts) produces
everything the paper reports for a model or a baseline on a set of scenes:

* **Realism** (paper Table 2, WOSAC 2024): ``M`` unconditional rollouts per scene (default 32), scored with
  :func:`prosim.eval.realism.score_scene` (composite / kinematic / interactive / map-based, each feature,
  minADE) and averaged over scenes with :func:`prosim.eval.realism.aggregate_results`.
* **Controllability** (paper Section 5.2, Appendix B.4): prompts are labelled from the ground truth with
  :func:`prosim.labels.label_scene` (seeded), then *sampled*: for each prompt type the candidate prompts of a
  scene are goal points (one per agent), route sketches (one per agent), action tags (one per tag) and text
  sentences (one per sentence); a seeded random permutation per (scene, type) keeps the first
  ``ceil(ratio * n)`` of them, so the prompts at 25 % are a subset of those at 50 %, 75 % and 100 %.
  Interaction tags are not a prompt type of the paper's tables (text carries them) and are dropped. Every
  condition (a set of prompt types) is rolled out with the sampled prompts of its types; the empty
  condition is the unconditional rollout of the same policy. ADE pools every valid (rollout, agent, step)
  of the simulated agents (valid at the current step) whose log is valid at that step; % Gain =
  (ADE_uncond - ADE_prompted) / ADE_uncond x 100. Prompt-following pass rates come from
  :func:`prosim.labels.score_rollouts` (each condition's rollout against its own prompts; the unconditional
  rollout against the all-types prompts, as the reference a policy gets without being told).
* **Runtime**: wall time of the ``Simulator.rollout`` calls only (no loading, labelling or metrics):
  scene-rollouts/s (one scene simulated once for 8 s), scenes/s (a scene with all its rollouts) and
  simulated agent-steps/s.

Batching: up to ``batch_size`` scenes are stacked into one ``Simulator.rollout`` call, each with ``M``
rollouts (rows ``b*M + m``). Every rollout names all agents valid at the current step in its prompts (empty
prompts where none is given, :func:`listed_prompts`), and collation never drops an agent valid at the
current step (``BatchConfig.agent_cap``), however many a scene has: every agent WOSAC needs is simulated (it
scores them all as obstacles), and every prompt condition sees the same agent slots. Scenes that cannot be
read, or exceed ``max_sim_agents``, are skipped before any rollout (:mod:`prosim.eval.screen`).

Determinism and variance: realism chunk ``j`` uses the torch seed ``seed + j``; controllability chunk ``j``
uses ``seed + n_realism_chunks + j`` for *every* condition (common random numbers: the unconditional and the
prompted rollouts of a scene draw the same noise, so % Gain measures the prompts, not the sampling noise).
Labels and prompt sampling derive from ``seed`` and the scenario id. The same config, data, batch size and
device reproduce the same numbers.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum
from itertools import combinations
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from prosim.errors import ConfigError, FormatError, ProsimError, UnknownFormatError
from prosim.eval.controllability import (
    PROMPT_RATIOS,
    TABLE1,
    TABLE_A1,
    UNCONDITIONAL,
    ADEAccumulator,
    PromptType,
    TableRow,
    all_combinations_table,
    build_table,
    condition_key,
    parse_condition,
    prompt_quantity_table,
)
from prosim.eval.realism import (
    Challenge,
    RealismConfig,
    RealismResult,
    RolloutMismatchError,
    aggregate_results,
    prepare_tracks,
    score_scene,
    sim_agent_indices,
)
from prosim.prompts import AgentPrompts, ScenePrompts
from prosim.scene import Scene

log = logging.getLogger(__name__)

_TYPE_ORDER = (PromptType.GOAL, PromptType.SKETCH, PromptType.ACTION, PromptType.TEXT)


class Baseline(str, Enum):
    """Non-learned policies selectable by name (``--model``)."""

    LOG_REPLAY = "log-replay"
    CONST_VELOCITY = "const-velocity"
    IDM = "idm"


class ConditionSet(str, Enum):
    """Which prompt conditions the controllability evaluation rolls out at the main ratio.

    ALL: all 15 non-empty subsets of {goal, sketch, action, text} (covers Table 1 and Table A1).
    PAPER: only the 12 conditions of Table 1 and Table A1.
    TABLE1: only the 6 conditions of Table 1 (fastest).
    """

    ALL = "all"
    PAPER = "paper"
    TABLE1 = "table1"

    def conditions(self) -> list[str]:
        if self is ConditionSet.ALL:
            keys = [condition_key(c) for n in range(1, 5) for c in combinations(_TYPE_ORDER, n)]
        elif self is ConditionSet.PAPER:
            keys = [condition_key(c.condition) for c in TABLE1 + TABLE_A1]
        else:
            keys = [condition_key(c.condition) for c in TABLE1]
        return list(dict.fromkeys(keys))


#: conditions of the prompt-quantity ablation at the non-main ratios (the paper's figure: each type alone,
#: all without text, all types)
QUANTITY_CONDITIONS: tuple[str, ...] = tuple(condition_key(c.condition) for c in TABLE1)


@dataclass(frozen=True)
class EvalConfig:
    """Settings of one evaluation run.

    Attributes:
        rollouts: ``M``, unconditional rollouts per scene for realism (WOSAC: 32).
        control_rollouts: rollouts per scene and condition for controllability (ADE pools them).
        prompt_ratios: prompt sampling ratios in (0, 1]; the tables use :attr:`main_ratio`, every ratio
            enters the prompt-quantity ablation (paper: 0.25, 0.5, 0.75, 1.0).
        conditions: the prompt conditions rolled out at the main ratio (:class:`ConditionSet`).
        batch_size: scenes per ``Simulator.rollout`` call (each with its ``M`` rollouts).
        seed: base seed of labels, prompt sampling and rollouts.
        realism / controllability: which parts to run.
        challenge: WOSAC config of the realism metric (2024 = the paper's Table 2).
        device: torch device of the rollouts (``"cpu"``, ``"cuda"``).
        progress: show a tqdm bar on stderr.
        max_agents: agent slots of the collate config; caps only the log-context agents (every agent valid
            at the current step is simulated, however many).
        max_sim_agents: memory guard, the most agents to simulate one scene may have (None = no limit);
            ``prosim eval`` skips a scene over it (one logged line, counted in the notes).
        workers: processes that score realism in parallel with the rollouts (0 = in this process);
            results do not depend on it.
    """

    rollouts: int = 32
    control_rollouts: int = 1
    prompt_ratios: tuple[float, ...] = (0.5,)
    conditions: ConditionSet = ConditionSet.ALL
    batch_size: int = 4
    seed: int = 0
    realism: bool = True
    controllability: bool = True
    challenge: Challenge = Challenge.WOSAC_2024
    device: str = "cpu"
    progress: bool = True
    max_agents: int = 128
    max_sim_agents: int | None = None
    workers: int = 0

    def __post_init__(self) -> None:
        for name in ("rollouts", "control_rollouts", "batch_size", "max_agents"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"expected a positive integer, got {v!r}", field=f"EvalConfig.{name}")
        m = self.max_sim_agents
        if m is not None and (not isinstance(m, int) or isinstance(m, bool) or m < 1):
            raise ConfigError(f"expected None or a positive integer, got {m!r}", field="EvalConfig.max_sim_agents")
        if not isinstance(self.workers, int) or isinstance(self.workers, bool) or self.workers < 0:
            raise ConfigError(f"expected an integer >= 0, got {self.workers!r}", field="EvalConfig.workers")
        if not self.prompt_ratios:
            raise ConfigError("at least one prompt ratio is needed", field="EvalConfig.prompt_ratios")
        for r in self.prompt_ratios:
            if not (isinstance(r, (int, float)) and 0.0 < float(r) <= 1.0):
                raise ConfigError(f"prompt ratio {r!r} is outside (0, 1]", field="EvalConfig.prompt_ratios")
        object.__setattr__(self, "prompt_ratios", tuple(sorted({float(r) for r in self.prompt_ratios})))
        object.__setattr__(self, "conditions", ConditionSet(self.conditions))
        object.__setattr__(self, "challenge", Challenge(self.challenge))

    @property
    def main_ratio(self) -> float:
        """The ratio of Table 1 / Table A1: 0.5 when asked for, else the first (smallest) ratio."""
        return 0.5 if 0.5 in self.prompt_ratios else self.prompt_ratios[0]


# --------------------------------------------------------------------------------------------------
# Policies and data
# --------------------------------------------------------------------------------------------------


@dataclass
class PolicySpec:
    """A policy to evaluate.

    Attributes:
        name: report name (``log-replay``, ``const-velocity``, ``idm`` or the checkpoint's stem, with its
            directory prepended for generic stems such as ``model``).
        policy: the :class:`prosim.sim.RolloutPolicy`.
        uses_prompts: False for baselines (they ignore prompts; their % Gain is ~0 by construction).
        supports_text: False when text prompts cannot be given (a model without a text module); text
            conditions are then reported as not evaluated.
        source: what ``--model`` said (a name or a checkpoint path).
    """

    name: str
    policy: Any
    uses_prompts: bool
    supports_text: bool
    source: str


#: checkpoint file stems too generic to name a model in the tables (the parent directory is prepended)
_GENERIC_STEMS = frozenset({"model", "checkpoint", "last", "best", "final", "weights"})


def default_checkpoint() -> Path | None:
    """The shipped checkpoint, as ``prosim.api.default_checkpoint`` finds it (``$PROSIM_MODEL``, then
    ``prosim/assets/models/default.safetensors``, then the first ``*.safetensors`` there), or None."""
    from prosim.api import default_checkpoint as find

    return find()


def resolve_policy(spec: str, device: str = "cpu") -> PolicySpec:
    """A :class:`PolicySpec` from a baseline name, ``prosim`` / ``default`` (the shipped checkpoint) or a path.

    Raises :class:`ConfigError` (unknown name, no shipped checkpoint) or :class:`FormatError` (a file that
    is not a ProSim checkpoint).
    """
    from prosim.sim import IDM, ConstantVelocity, LogReplay

    text = str(spec).strip()
    low = text.lower().replace("_", "-")
    aliases = {"log": Baseline.LOG_REPLAY, "logreplay": Baseline.LOG_REPLAY, "constvel": Baseline.CONST_VELOCITY,
               "const-vel": Baseline.CONST_VELOCITY, "constant-velocity": Baseline.CONST_VELOCITY}
    base = aliases.get(low)
    if base is None and low in {b.value for b in Baseline}:
        base = Baseline(low)
    if base is not None:
        policy = {Baseline.LOG_REPLAY: LogReplay, Baseline.CONST_VELOCITY: ConstantVelocity,
                  Baseline.IDM: IDM}[base]()
        return PolicySpec(base.value, policy, uses_prompts=False, supports_text=True, source=text)
    path = Path(text)
    if low in ("prosim", "default"):
        found = default_checkpoint()
        if found is None:
            raise ConfigError("no shipped checkpoint in prosim/assets/models/ (and $PROSIM_MODEL is unset); pass "
                              "a checkpoint path or a "
                              f"baseline ({', '.join(b.value for b in Baseline)})", field="--model")
        path = found
    elif not path.exists():
        raise ConfigError(f"{text!r} is neither a baseline ({', '.join(b.value for b in Baseline)}), 'prosim' "
                          "(the shipped checkpoint) nor an existing checkpoint file", field="--model")
    from prosim.model import ProSimModel

    model = ProSimModel.load(path, map_location=device)
    model.eval()
    has_text = getattr(model.generator, "text", None) is not None
    name = path.stem
    if name.lower() in _GENERIC_STEMS and path.resolve().parent.name:
        name = f"{path.resolve().parent.name}-{name}"  # runs/s1/model.safetensors -> "s1-model"
    return PolicySpec(name, model, uses_prompts=True, supports_text=has_text, source=str(path))


def expand_sources(paths: Sequence[str | os.PathLike[str]], format: str | None = None) -> list[Path]:
    """Dataset paths to open: each path as is, or, for a directory no reader recognises, its readable children.

    Raises :class:`UnknownFormatError` naming the path when nothing in it is a scene source.
    """
    from prosim.io.registry import detect_format

    out: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if format is not None or not p.is_dir():
            out.append(p)
            continue
        try:
            detect_format(p)
            out.append(p)
            continue
        except UnknownFormatError as err:
            children = []
            for c in sorted(p.iterdir()):
                if c.name.startswith("."):
                    continue
                try:
                    detect_format(c)
                    children.append(c)
                except UnknownFormatError:
                    continue
            if not children:
                raise err from None
            out.extend(children)
    return out


class SceneList(Sequence[Scene]):
    """The selected scenes of one or more readers, loaded on access (a few kept in an LRU cache).

    An evaluation touches each scene a few times (realism, then controllability, per policy), so a large
    dataset is never held in memory at once; ``cache_size`` should be at least the batch size.
    """

    def __init__(self, entries: Sequence[tuple[Any, int]], cache_size: int = 16) -> None:
        self._entries = list(entries)
        self._cache: dict[int, Scene] = {}
        self._cache_size = max(1, int(cache_size))

    def __len__(self) -> int:
        return len(self._entries)

    def location(self, index: int) -> str:
        """Where scene ``index`` comes from, without loading it: ``<source file name>#<index in it>``."""
        reader, k = self._entries[index]
        return f"{Path(reader.path).name}#{k}"

    def __getitem__(self, index: Any) -> Any:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        i = int(index)
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(index)
        scene = self._cache.pop(i, None)
        if scene is None:
            reader, k = self._entries[i]
            scene = reader.load(k)
        self._cache[i] = scene  # most recently used last
        while len(self._cache) > self._cache_size:
            self._cache.pop(next(iter(self._cache)))
        return scene


def load_scenes(paths: Sequence[str | os.PathLike[str]], max_scenes: int | None = None,
                format: str | None = None, held_out: int | None = None, cache_size: int = 16) -> SceneList:
    """Scenes of every source in ``paths`` (see :func:`expand_sources`), in order, loaded lazily.

    Args:
        max_scenes: keep only the first ``max_scenes`` (after the ``held_out`` selection); None = all.
        held_out: keep only the last ``held_out`` scenes of the concatenated sources, the split that
            ``prosim train`` holds out with ``data.holdout`` (``prosim.train.data.split_indices``).
        cache_size: scenes kept in memory (see :class:`SceneList`).
    """
    from prosim.io.registry import open_source

    if not paths:
        raise ConfigError("no dataset given", field="--data")
    if max_scenes is not None and max_scenes < 1:
        raise ConfigError(f"--max-scenes must be >= 1, got {max_scenes}", field="--max-scenes")
    readers = [open_source(p, format) for p in expand_sources(paths, format)]
    total = sum(len(r) for r in readers)
    start = 0
    if held_out is not None:
        if not 1 <= held_out <= total:
            raise ConfigError(f"--held-out {held_out} must be between 1 and the dataset's {total} scenes",
                              field="--held-out")
        start = total - held_out
    stop = total if max_scenes is None else min(total, start + max_scenes)
    entries: list[tuple[Any, int]] = []
    offset = 0
    for reader in readers:
        n = len(reader)
        entries += [(reader, i) for i in range(max(0, start - offset), min(n, stop - offset))]
        offset += n
    if not entries:
        raise ProsimError("the dataset holds no scenes", path=", ".join(str(p) for p in paths), field="--data")
    return SceneList(entries, cache_size)


def scene_name(scene: Scene, index: int) -> str:
    """The scenario id, or ``scene<index>`` when the source has none."""
    return scene.scenario_id if scene.scenario_id else f"scene{index}"


# --------------------------------------------------------------------------------------------------
# Prompt sampling
# --------------------------------------------------------------------------------------------------


def _scene_seed(seed: int, scene: Scene, index: int) -> list[int]:
    key = scene.scenario_id if scene.scenario_id else f"#{index}"
    return [int(seed) & 0xFFFFFFFF, zlib.crc32(key.encode())]


@dataclass(frozen=True)
class PromptPool:
    """All candidate prompts of one scene and a fixed random order per type (see the module doc).

    Attributes:
        full: the labelled prompts (:func:`prosim.labels.label_scene`).
        order: prompt type -> candidate indices in sampling order (goal/sketch: index into ``full.agents``;
            action: index into :attr:`actions`; text: index into :attr:`sentences`).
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
        return cls(full, actions, sentences, order, tuple(str(a) for a in listed))

    def count(self, kind: PromptType, ratio: float) -> int:
        """``ceil(ratio * n)`` candidates of ``kind`` are kept (``n`` = all of them)."""
        return math.ceil(float(ratio) * len(self.order[kind]) - 1e-9)

    def sample(self, condition: str | Sequence[PromptType], ratio: float) -> ScenePrompts:
        """The prompts of ``condition``'s types at ``ratio`` (nested across ratios; no interactions).

        Every labelled agent and every agent of :attr:`listed` is named (with empty prompts where nothing of
        its own was kept), so an empty condition gives the unconditional rollout with the same agent slots as
        the prompted ones.
        """
        types = parse_condition(condition) if isinstance(condition, str) else frozenset(condition)
        keep = {k: set(self.order[k][: self.count(k, ratio)].tolist()) if k in types else set() for k in _TYPE_ORDER}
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
        return ScenePrompts(scenario_id=self.full.scenario_id, agents=tuple(agents), interactions=(),
                            text="\n".join(lines) if lines else None)

    def counts(self, ratio: float) -> dict[str, int]:
        return {k.value: self.count(k, ratio) for k in _TYPE_ORDER}


def build_prompt_pools(scenes: Sequence[Scene], seed: int) -> list[PromptPool]:
    """Label every scene from its ground truth (``LabelConfig(seed)``, template text) and fix the sampling order."""
    from prosim.labels import LabelConfig, label_scene

    pools = []
    for i, scene in enumerate(scenes):
        full = label_scene(scene, LabelConfig(seed=int(seed)))
        live = [scene.agents.ids[k] for k in sim_agent_indices(scene)]
        pools.append(PromptPool.build(full, np.random.default_rng(_scene_seed(seed, scene, i)), live))
    return pools


def listed_prompts(scene: Scene) -> ScenePrompts:
    """Empty prompts that name every agent valid at the current step.

    Collation keeps every agent valid at the current step anyway (``BatchConfig.agent_cap``); naming them
    all puts them in one tier, so every condition's rollout (prompted or not) has the same agent slots.
    """
    live = [scene.agents.ids[k] for k in sim_agent_indices(scene)]
    return ScenePrompts(scenario_id=scene.scenario_id, agents=tuple(AgentPrompts(agent=a) for a in live))


# --------------------------------------------------------------------------------------------------
# Rollouts <-> metrics
# --------------------------------------------------------------------------------------------------


@dataclass
class Throughput:
    """Accumulated rollout wall time and sizes (``Simulator.rollout`` calls only)."""

    seconds: float = 0.0
    calls: int = 0
    scenes: int = 0
    scene_rollouts: int = 0
    agent_steps: int = 0

    def add(self, seconds: float, rollout: Any) -> None:
        self.seconds += seconds
        self.calls += 1
        self.scenes += int(rollout.num_scenes)
        self.scene_rollouts += int(rollout.num_scenes * rollout.num_rollouts)
        self.agent_steps += int(np.asarray(rollout.valid).sum())

    def to_dict(self) -> dict[str, float | int]:
        s = self.seconds
        rate = (lambda n: n / s if s > 0 else float("nan"))
        return {"seconds": s, "calls": self.calls, "scenes": self.scenes, "scene_rollouts": self.scene_rollouts,
                "agent_steps": self.agent_steps, "scenes_per_s": rate(self.scenes),
                "scene_rollouts_per_s": rate(self.scene_rollouts), "agent_steps_per_s": rate(self.agent_steps)}


def rollout_to_wosac(rollout: Any, b: int, scene: Scene, where: str | None = None) -> np.ndarray:
    """Scene ``b`` of a :class:`prosim.sim.Rollout` as WOSAC ``[M, A_sim, F, 4]`` (x, y, z, heading), scene frame.

    Rows follow :func:`prosim.eval.realism.sim_agent_indices` (agents valid at the current step). Steps the
    rollout marks invalid (log replay at log gaps) get the WOMD proto's invalid state, the source-frame origin
    with heading 0, exactly like :func:`prosim.eval.realism.log_replay_rollouts` (the canonical oracle).
    ``F`` = the scene's future length; a rollout that is shorter, or that lacks a sim agent, raises
    :class:`prosim.eval.realism.RolloutMismatchError` naming the scenario and the agent.
    """
    sim_idx = sim_agent_indices(scene)
    index = np.asarray(rollout.agent_index[b])
    mask = np.asarray(rollout.agent_mask[b])
    slot_of = {int(i): k for k, i in enumerate(index) if mask[k] and i >= 0}
    sid = scene_name(scene, b)
    missing = [scene.agents.ids[int(i)] for i in sim_idx if int(i) not in slot_of]
    if missing:
        raise RolloutMismatchError(
            f"scenario {sid} has {len(sim_idx)} agents valid at the current step but the rollout has "
            f"{len(slot_of)} agents and lacks {len(missing)} of them (first {missing[0]!r})", path=where,
            field=f"agent_ids[{b}]")
    ids = np.asarray(rollout.agent_ids[b])
    for i in sim_idx:
        k = slot_of[int(i)]
        if str(ids[k]) and str(ids[k]) != scene.agents.ids[int(i)]:
            raise RolloutMismatchError(
                f"scenario {sid}: slot {k} is agent {str(ids[k])!r} but agent_index points at "
                f"{scene.agents.ids[int(i)]!r}", path=where, field=f"agent_ids[{b}]")
    f = scene.num_steps - scene.current_index - 1
    t = int(rollout.num_steps)
    if t < f:
        raise RolloutMismatchError(
            f"scenario {sid} has {f} future steps but the rollout covers {t}; realism needs the whole future",
            path=where, field="position")
    slots = np.array([slot_of[int(i)] for i in sim_idx], dtype=np.int64)
    valid = np.asarray(rollout.valid[b])[:, slots, :f]
    xyz = np.concatenate([np.asarray(rollout.position[b])[:, slots, :f],
                          np.asarray(rollout.z[b])[:, slots, :f, None]], -1).astype(np.float64)
    xyz = np.where(valid[..., None], xyz, -np.asarray(scene.frame.origin, dtype=np.float64))
    head = np.where(valid, np.asarray(rollout.heading[b])[:, slots, :f].astype(np.float64), 0.0)
    return np.concatenate([xyz, head[..., None]], -1)


def check_rollout_for_scenes(rollout: Any, scenes: Sequence[Scene], where: str | None = None) -> None:
    """The eval's consistency check of a rollout against its scenes (ids, agent count, steps).

    Raises :class:`FormatError` / :class:`RolloutMismatchError` with a one-line message naming the file,
    scene and agent.
    """
    try:
        rollout.check_scenes(list(scenes))
    except FormatError as err:
        raise err.with_context(path=where) from None
    for b, scene in enumerate(scenes):
        rollout_to_wosac(rollout, b, scene, where)


def _gt_future(scene: Scene, index: np.ndarray, t: int) -> tuple[np.ndarray, np.ndarray]:
    """Logged positions ``[A, t, 2]`` and validity ``[A, t]`` of slots ``index`` (-1 = padding) after the current step."""
    ci = scene.current_index
    steps = np.arange(ci + 1, ci + 1 + t)
    inside = steps < scene.num_steps
    safe = np.clip(steps, 0, scene.num_steps - 1)
    ok = index >= 0
    rows = np.where(ok, index, 0)
    pos = scene.agents.position[rows][:, safe, :2].astype(np.float64)
    val = scene.agents.valid[rows][:, safe] & inside[None] & ok[:, None]
    return pos, val


def _simulator(policy: Any, scenes: Sequence[Scene], config: EvalConfig) -> Any:
    """A Simulator whose batches keep every simulated agent (see :func:`prosim.eval.screen.eval_simulator`)."""
    from prosim.eval.screen import eval_simulator

    return eval_simulator(policy, config.device, config.max_agents, config.max_sim_agents)


def _chunks(n: int, size: int) -> Iterator[range]:
    for start in range(0, n, size):
        yield range(start, min(n, start + size))


class _Progress:
    def __init__(self, total: int, desc: str, enabled: bool) -> None:
        self.bar = None
        if enabled:
            import sys

            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=desc, file=sys.stderr, unit="call", leave=False)

    def update(self, n: int = 1) -> None:
        if self.bar is not None:
            self.bar.update(n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@dataclass
class PolicyEvaluation:
    """Everything measured for one policy (JSON-ready through :meth:`to_dict`)."""

    name: str
    source: str
    data: str
    num_scenes: int
    config: dict[str, Any]
    realism: dict[str, Any] | None = None
    realism_scenes: list[dict[str, Any]] = field(default_factory=list)
    controllability: dict[str, Any] | None = None
    runtime: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _score_worker_init() -> None:
    import torch

    torch.set_num_threads(1)  # one process per core: no oversubscription


def _realism(spec: PolicySpec, scenes: Sequence[Scene], config: EvalConfig, seed_counter: list[int],
             tput: Throughput, progress: _Progress, notes: list[str]) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    rconf = RealismConfig.for_challenge(config.challenge)
    pending: list[tuple[str, Any]] = []  # (scene name, RealismResult or Future), in scene order
    skipped: list[str] = []
    pool = None
    if config.workers > 0:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(config.workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_score_worker_init)
    try:
        for chunk in _chunks(len(scenes), config.batch_size):
            batch = [scenes[i] for i in chunk]
            sim = _simulator(spec.policy, batch, config)
            t0 = time.perf_counter()
            ro = sim.rollout(batch, [listed_prompts(x) for x in batch], num_rollouts=config.rollouts,
                             seed=config.seed + seed_counter[0])
            tput.add(time.perf_counter() - t0, ro)
            seed_counter[0] += 1
            for b, i in enumerate(chunk):
                scene = scenes[i]
                name = scene_name(scene, i)
                try:
                    prepare_tracks(scene)
                except ProsimError as err:
                    skipped.append(name)
                    log.warning("realism: skipping %s (%s)", name, err)
                    continue
                arr = rollout_to_wosac(ro, b, scene)
                if pool is None:
                    pending.append((name, score_scene(scene, arr, rconf)))
                else:  # scoring overlaps the next chunk's rollout
                    pending.append((name, pool.submit(score_scene, scene, arr, rconf)))
            progress.update()
        results: list[RealismResult] = [r if pool is None else r.result() for _, r in pending]
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    per_scene: list[dict[str, Any]] = []
    for (name, _), res in zip(pending, results):
        d = res.to_dict()
        d.pop("per_object_log_likelihood", None)
        d["scene"] = name
        per_scene.append(d)
    if skipped:
        notes.append(f"realism skipped {len(skipped)} scene(s) without an evaluated agent (SDC or "
                     f"tracks_to_predict valid at the current step): {skipped[:5]}")
    if not results:
        notes.append("realism: no scene could be scored")
        return None, per_scene
    summary = aggregate_results(results, rconf)
    summary["num_rollouts"] = config.rollouts
    summary["skipped_scenes"] = skipped
    return summary, per_scene


def _pool_scores(reports: Sequence[Sequence[Any]], into: dict[str, list[float]]) -> None:
    for per_scene in reports:
        for rep in per_scene:
            for s in rep.scores:
                acc = into.setdefault(s.kind.value, [0.0, 0.0, 0.0])
                acc[0] += 1
                acc[1] += float(s.passed)
                acc[2] += float(s.score)


def _finish_scores(acc: Mapping[str, list[float]]) -> dict[str, dict[str, float]]:
    out = {k: {"n": int(v[0]), "pass_rate": v[1] / v[0], "mean_score": v[2] / v[0]} for k, v in acc.items() if v[0]}
    n = sum(v[0] for v in acc.values())
    if n:
        out["all"] = {"n": int(n), "pass_rate": sum(v[1] for v in acc.values()) / n,
                      "mean_score": sum(v[2] for v in acc.values()) / n}
    return out


def _rows_without_gain(ades: Mapping[str, float], columns: Sequence[Any]) -> list[dict[str, Any]]:
    from prosim.eval.controllability import PAPER_RESULTS

    rows = []
    for col in columns:
        key = condition_key(col.condition)
        paper = PAPER_RESULTS.get(key)
        rows.append(dataclasses.asdict(TableRow(col.label, key, ades.get(key), None,
                                                None if paper is None else paper[0],
                                                None if paper is None else paper[1])))
    return rows


def _controllability(spec: PolicySpec, scenes: Sequence[Scene], config: EvalConfig, seed_counter: list[int],
                     tput: Throughput, progress: _Progress, notes: list[str],
                     pools: Sequence[PromptPool]) -> dict[str, Any]:
    from prosim.labels import score_rollouts

    main = config.main_ratio
    conds = config.conditions.conditions()
    if not spec.supports_text:
        dropped = [c for c in conds if PromptType.TEXT.value in c.split("+")]
        conds = [c for c in conds if c not in dropped]
        notes.append(f"the model has no text module: text conditions not evaluated ({', '.join(dropped)})")
    # work list: (ratio or None for the unconditional rollout, condition key)
    jobs: list[tuple[float | None, str]] = [(None, UNCONDITIONAL)] + [(main, c) for c in conds]
    for r in config.prompt_ratios:
        if r != main:
            jobs += [(r, c) for c in QUANTITY_CONDITIONS if c in conds]
    acc_main = ADEAccumulator()
    acc_ratio: dict[float, ADEAccumulator] = {r: ADEAccumulator() for r in config.prompt_ratios}
    follow: dict[str, dict[str, list[float]]] = {}
    all_key = condition_key(_TYPE_ORDER)
    follow_keys = {UNCONDITIONAL, all_key} | {t.value for t in _TYPE_ORDER}
    chunk_seed = config.seed + seed_counter[0]
    for ci, chunk in enumerate(_chunks(len(scenes), config.batch_size)):
        batch = [scenes[i] for i in chunk]
        sim = _simulator(spec.policy, batch, config)
        for r, c in jobs:
            prompts = [pools[i].sample((), main) if r is None else pools[i].sample(c, r) for i in chunk]
            t0 = time.perf_counter()
            # common random numbers: every condition of a chunk uses the same seed
            ro = sim.rollout(batch, prompts, num_rollouts=config.control_rollouts, seed=chunk_seed + ci)
            tput.add(time.perf_counter() - t0, ro)
            for b, i in enumerate(chunk):
                scene = scenes[i]
                gt, gv = _gt_future(scene, np.asarray(ro.agent_index[b]), ro.num_steps)
                pred, pv = ro.position[b], ro.valid[b]                                # [M, A, T, 2], [M, A, T]
                if r is None:
                    for a in (acc_main, *acc_ratio.values()):
                        a.add(UNCONDITIONAL, pred, gt[None], gv[None], pv)
                else:
                    if r == main:
                        acc_main.add(c, pred, gt[None], gv[None], pv)
                    acc_ratio[r].add(c, pred, gt[None], gv[None], pv)
                if (r is None or r == main) and c in follow_keys:
                    target = pools[i].sample(all_key if r is None else c, main)
                    _pool_scores(score_rollouts(_slice_rollout(ro, b), [scene], [target]), follow.setdefault(c, {}))
            progress.update()
    seed_counter[0] += math.ceil(len(scenes) / config.batch_size)
    ades = acc_main.result()
    base = ades.get(UNCONDITIONAL, float("nan"))
    report: dict[str, Any] = {"data_ratio": main, "ratios": list(config.prompt_ratios), "ade": ades,
                              "control_rollouts": config.control_rollouts,
                              "prompts_per_scene": _mean_counts(pools, main)}
    if np.isfinite(base) and base > 0:
        report["table1"] = [dataclasses.asdict(x) for x in build_table(ades, TABLE1)]
        report["table_a1"] = [dataclasses.asdict(x) for x in build_table(ades, TABLE_A1)]
        report["all_combinations"] = [dataclasses.asdict(x) for x in all_combinations_table(ades)]
        by_ratio = {r: a.result() for r, a in acc_ratio.items()}
        report["prompt_quantity"] = prompt_quantity_table(by_ratio) if len(by_ratio) > 1 else None
        if not spec.uses_prompts:
            notes.append("ignores prompts: its prompted rollouts equal the unconditional one (same seed), so "
                         "% Gain is 0 and the pass rates measure how often the log's prompts hold without "
                         "being asked")
    else:
        notes.append(f"the unconditional ADE is {base!r} m (0 = the policy reproduces the log), so % Gain is "
                     "undefined")
        report["table1"] = _rows_without_gain(ades, TABLE1)
        report["table_a1"] = _rows_without_gain(ades, TABLE_A1)
        report["all_combinations"] = []
        report["prompt_quantity"] = None
    report["prompt_following"] = {k: _finish_scores(v) for k, v in follow.items()}
    return report


def _mean_counts(pools: Sequence[PromptPool], ratio: float) -> dict[str, float]:
    if not pools:
        return {}
    keys = [t.value for t in _TYPE_ORDER]
    return {k: float(np.mean([p.counts(ratio)[k] for p in pools])) for k in keys}


def _slice_rollout(ro: Any, b: int) -> Any:
    """A view of scene ``b`` of a rollout with the attributes :func:`prosim.labels.score_rollouts` reads."""
    return SimpleNamespace(position=ro.position[b: b + 1], heading=ro.heading[b: b + 1],
                           valid=ro.valid[b: b + 1], agent_ids=ro.agent_ids[b: b + 1])


def evaluate(spec: PolicySpec, scenes: Sequence[Scene], config: EvalConfig, data_label: str = "",
             pools: Sequence[PromptPool] | None = None) -> PolicyEvaluation:
    """Run realism and/or controllability of one policy on ``scenes`` (see the module doc).

    ``pools`` (from :func:`build_prompt_pools`) may be shared across policies so that every policy gets the
    same prompts; built here when None.
    """
    if not scenes:
        raise ConfigError("no scenes to evaluate", field="scenes")
    notes: list[str] = []
    counter = [0]
    t_real, t_ctrl = Throughput(), Throughput()
    n_calls = 0
    if config.realism:
        n_calls += math.ceil(len(scenes) / config.batch_size)
    if config.controllability:
        n_jobs = 1 + len(config.conditions.conditions()) + len(QUANTITY_CONDITIONS) * (len(config.prompt_ratios) - 1)
        n_calls += n_jobs * math.ceil(len(scenes) / config.batch_size)
    progress = _Progress(n_calls, f"eval {spec.name}", config.progress)
    ev = PolicyEvaluation(spec.name, spec.source, data_label, len(scenes), _config_dict(config))
    try:
        if config.realism:
            ev.realism, ev.realism_scenes = _realism(spec, scenes, config, counter, t_real, progress, notes)
        if config.controllability:
            if pools is None:
                pools = build_prompt_pools(scenes, config.seed)
            ev.controllability = _controllability(spec, scenes, config, counter, t_ctrl, progress, notes, pools)
    finally:
        progress.close()
    total = Throughput(t_real.seconds + t_ctrl.seconds, t_real.calls + t_ctrl.calls, t_real.scenes + t_ctrl.scenes,
                       t_real.scene_rollouts + t_ctrl.scene_rollouts, t_real.agent_steps + t_ctrl.agent_steps)
    ev.runtime = {"device": config.device, "batch_size": config.batch_size, "total": total.to_dict()}
    if config.realism:
        ev.runtime["realism"] = t_real.to_dict()
    if config.controllability:
        ev.runtime["controllability"] = t_ctrl.to_dict()
    ev.notes = notes
    return ev


def evaluate_rollout_file(path: str | os.PathLike[str], scenes: Sequence[Scene], config: EvalConfig,
                          data_label: str = "") -> PolicyEvaluation:
    """Realism of precomputed rollouts (a :meth:`prosim.sim.Rollout.save` file) of scenes from the dataset.

    The rollout's scenes are found in ``scenes`` by scenario id (or taken in order when the rollout has no
    ids). Corrupt files and rollouts that do not match the scenes raise a one-line :class:`FormatError` /
    :class:`RolloutMismatchError` naming the file.
    """
    from prosim.sim import Rollout

    p = Path(path)
    ro = Rollout.load(p)
    ids = [str(s) for s in ro.scenario_ids]
    if all(ids):
        wanted = set(ids)
        by_id: dict[str, Scene] = {}
        for s in scenes:  # keeps only the rollout's scenes
            if s.scenario_id in wanted and s.scenario_id not in by_id:
                by_id[s.scenario_id] = s
        lost = [s for s in ids if s not in by_id]
        if lost:
            raise FormatError(f"the rollout is for scenario {lost[0]!r}, which is not in the dataset "
                              f"({len(scenes)} scenes)", path=p, field="scenario_ids")
        matched = [by_id[s] for s in ids]
    else:
        if ro.num_scenes > len(scenes):
            raise FormatError(f"the rollout has {ro.num_scenes} scenes but the dataset only {len(scenes)}",
                              path=p, field="scenario_ids")
        matched = list(scenes[: ro.num_scenes])
    check_rollout_for_scenes(ro, matched, where=str(p))
    notes: list[str] = ["realism of precomputed rollouts; controllability needs a policy and is not run"]
    rconf = RealismConfig.for_challenge(config.challenge)
    results, per_scene = [], []
    for b, scene in enumerate(matched):
        res = score_scene(scene, rollout_to_wosac(ro, b, scene, str(p)), rconf, where=str(p))
        results.append(res)
        d = res.to_dict()
        d.pop("per_object_log_likelihood", None)
        d["scene"] = scene_name(scene, b)
        per_scene.append(d)
    summary = aggregate_results(results, rconf)
    summary["num_rollouts"] = ro.num_rollouts
    summary["skipped_scenes"] = []
    ev = PolicyEvaluation(f"rollout-{p.stem}", str(p), data_label, len(matched), _config_dict(config),
                          realism=summary, realism_scenes=per_scene, notes=notes)
    ev.runtime = {"device": None, "batch_size": None, "total": None}
    return ev


def _config_dict(config: EvalConfig) -> dict[str, Any]:
    d = dataclasses.asdict(config)
    d["conditions"] = config.conditions.value
    d["challenge"] = config.challenge.value
    d["prompt_ratios"] = list(config.prompt_ratios)
    d["main_ratio"] = config.main_ratio
    d.pop("progress", None)
    return d


def parse_ratios(text: str | Sequence[str]) -> tuple[float, ...]:
    """``"25,50,75,100"`` (percent) or fractions ``"0.5"`` -> ratios in (0, 1]. Raises :class:`ConfigError`."""
    parts = [text] if isinstance(text, str) else list(text)
    out = []
    for part in parts:
        for tok in str(part).replace("%", "").split(","):
            tok = tok.strip()
            if not tok:
                continue
            try:
                v = float(tok)
            except ValueError:
                raise ConfigError(f"prompt ratio {tok!r} is not a number; expected percentages like 25,50,75,100",
                                  field="--prompts") from None
            r = v / 100.0 if v > 1.0 else v
            if not 0.0 < r <= 1.0:
                raise ConfigError(f"prompt ratio {tok!r} is outside (0, 100] %", field="--prompts")
            out.append(r)
    if not out:
        raise ConfigError("no prompt ratio given", field="--prompts")
    return tuple(out)


__all__ = [
    "PROMPT_RATIOS",
    "QUANTITY_CONDITIONS",
    "Baseline",
    "ConditionSet",
    "EvalConfig",
    "PolicyEvaluation",
    "PolicySpec",
    "PromptPool",
    "Throughput",
    "build_prompt_pools",
    "check_rollout_for_scenes",
    "default_checkpoint",
    "evaluate",
    "evaluate_rollout_file",
    "expand_sources",
    "load_scenes",
    "parse_ratios",
    "resolve_policy",
    "rollout_to_wosac",
    "scene_name",
]
