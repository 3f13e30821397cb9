"""The controllability pass of ``prosim eval`` (paper Section 5.2, Tables 1 / A1, the prompt-quantity ablation)."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np

from prosim.eval.config import QUANTITY_CONDITIONS, TYPE_ORDER, EvalConfig
from prosim.eval.controllability import (
    TABLE1,
    TABLE_A1,
    UNCONDITIONAL,
    ADEAccumulator,
    PromptType,
    TableRow,
    all_combinations_table,
    build_table,
    condition_key,
    percent_gain,
    prompt_quantity_table,
)
from prosim.eval.policies import PolicySpec
from prosim.eval.rollouts import Progress, Throughput, chunks, make_simulator
from prosim.eval.sampling import PromptPool
from prosim.scene import Scene
from prosim.utils.exact_sum import ExactSum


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


@dataclass
class FollowTally:
    """Prompt-following scores of one prompt kind: prompts scored, passed, and the exact sum of their scores."""

    n: int = 0
    passed: int = 0
    score: ExactSum = field(default_factory=ExactSum)

    def merge(self, other: FollowTally) -> None:
        self.n += other.n
        self.passed += other.passed
        self.score.merge(other.score)


def _pool_scores(
    reports: Sequence[Sequence[Any]],
    into: dict[str, FollowTally],
    by_tag: dict[str, FollowTally] | None = None,
) -> None:
    """Adds each score to its kind's tally in ``into`` and, where it has a tag (action and interaction
    prompts), to the tally ``"kind:Tag"`` of ``by_tag``."""
    for per_scene in reports:
        for rep in per_scene:
            for s in rep.scores:
                keys = [(into, s.kind.value)]
                if by_tag is not None and s.tag is not None:
                    keys.append((by_tag, f"{s.kind.value}:{s.tag}"))
                for pool, key in keys:
                    acc = pool.setdefault(key, FollowTally())
                    acc.n += 1
                    acc.passed += int(bool(s.passed))
                    acc.score.add(float(s.score))


def _merge_tallies(
    into: dict[str, dict[str, FollowTally]], other: Mapping[str, Mapping[str, FollowTally]]
) -> None:
    """In place: ``other``'s tallies (condition -> key -> tally) added to ``into``'s, keys in first-seen order."""
    for c, tallies in other.items():
        mine = into.setdefault(c, {})
        for k, tally in tallies.items():
            mine.setdefault(k, FollowTally()).merge(tally)


def _rates(acc: Mapping[str, FollowTally]) -> dict[str, dict[str, float]]:
    """Per key with prompts: ``n``, ``pass_rate`` and ``mean_score``."""
    return {
        k: {"n": v.n, "pass_rate": v.passed / v.n, "mean_score": v.score.value() / v.n}
        for k, v in acc.items()
        if v.n
    }


def _finish_tags(acc: Mapping[str, FollowTally]) -> dict[str, dict[str, float]]:
    """:func:`_rates` per tag key, the keys sorted (kind, then tag)."""
    return _rates(dict(sorted(acc.items())))


def _finish_scores(acc: Mapping[str, FollowTally]) -> dict[str, dict[str, float]]:
    out = _rates(acc)
    n = sum(v.n for v in acc.values())
    if n:
        total = ExactSum()
        for v in acc.values():
            total.merge(v.score)
        out["all"] = {
            "n": n,
            "pass_rate": sum(v.passed for v in acc.values()) / n,
            "mean_score": total.value() / n,
        }
    return out


#: metres: an agent is *parked* when its logged positions over the whole future stay within this of its
#: position at the current step (and it is valid at every step)
PARKED_LOG_RADIUS_M = 0.1
#: metres: a parked agent *drifts* when a rollout moves it farther than this from that position
PARKED_DRIFT_LIMIT_M = 0.2


@dataclass
class ParkedTally:
    """Parked agents of some rollouts: how many, how many drifted past :data:`PARKED_DRIFT_LIMIT_M` (in any
    rollout), and the largest drift (metres; exact to merge, being a max)."""

    n: int = 0
    drifted: int = 0
    max_drift: float = 0.0

    def merge(self, other: ParkedTally) -> None:
        self.n += other.n
        self.drifted += other.drifted
        self.max_drift = max(self.max_drift, other.max_drift)

    def add(
        self,
        scene: Scene,
        index: np.ndarray,
        gt: np.ndarray,
        gt_valid: np.ndarray,
        pred: np.ndarray,
        valid: np.ndarray,
    ) -> None:
        """Score the parked agents among slots ``index`` (-1 = padding) of one scene's rollouts ``pred``
        ``[M, A, T, 2]`` (scene frame, metres) / ``valid [M, A, T]``, against their logged future ``gt``
        ``[A, T, 2]`` / ``gt_valid [A, T]`` (:func:`_gt_future`)."""
        ok = index >= 0
        rows = np.where(ok, index, 0)
        now = scene.agents.position[rows, scene.current_index, :2].astype(np.float64)[:, None]  # [A, 1, 2]
        logged_still = np.linalg.norm(gt - now, axis=-1).max(-1) <= PARKED_LOG_RADIUS_M
        now_ok = scene.agents.valid[rows, scene.current_index]
        parked = ok & now_ok & gt_valid.all(-1) & logged_still & valid.any((0, 2))
        if not parked.any():
            return
        d = np.linalg.norm(pred[:, parked] - now[parked][None], axis=-1)  # [M, P, T]
        drift = np.where(valid[:, parked], d, 0.0).max(axis=(0, 2))  # [P]
        self.n += int(parked.sum())
        self.drifted += int((drift > PARKED_DRIFT_LIMIT_M).sum())
        self.max_drift = max(self.max_drift, float(drift.max()))

    def result(self) -> dict[str, float]:
        return {
            "n": self.n,
            "max_drift_m": self.max_drift,
            "share_drifted": self.drifted / self.n if self.n else float("nan"),
            "drift_limit_m": PARKED_DRIFT_LIMIT_M,
        }


#: the parts of :class:`PromptedSplit`: a condition's rollout over the agents it prompts and over the others,
#: and the unconditional rollout over the same two groups
SPLIT_PARTS = ("prompted", "unprompted", "uncond_prompted", "uncond_unprompted")


def prompted_slots(prompts: Any, agent_ids: Sequence[str], condition: str) -> np.ndarray | None:
    """``[A]`` bool: the slots (ids ``agent_ids``, ``""`` = padding) that ``prompts`` (a ScenePrompts) gives a
    prompt of ``condition``'s types; None for a condition with text, whose sentences cannot be attributed
    to agents exactly."""
    types = {PromptType(t) for t in condition.split("+")}
    if PromptType.TEXT in types:
        return None
    named: set[str] = set()
    for ap in prompts.agents:
        if (
            (PromptType.GOAL in types and ap.goal is not None)
            or (PromptType.SKETCH in types and ap.sketch is not None)
            or (PromptType.ACTION in types and ap.actions)
        ):
            named.add(str(ap.agent))
    if PromptType.INTERACTION in types:
        named.update(str(a) for tag in prompts.interactions for a in tag.agents)
    return np.asarray([str(a) in named for a in agent_ids], bool)


@dataclass
class PromptedSplit:
    """The ADE of each condition split into the agents it prompts and the others (beyond the paper).

    % Gain pools every valid agent, so at a prompt ratio below 1 the unprompted agents' error stays in
    both ADEs: if the unprompted agents drove as in the unconditional rollout, the gain could not exceed
    the prompted agents' share of the unconditional error (``gain_ceiling_percent``, reached when every
    prompted agent follows its log exactly). Agents named only by text are not attributed (no split
    for conditions with text).

    Attributes:
        parts: :data:`SPLIT_PARTS` -> pooled ADE sums per condition key (main ratio).
    """

    parts: dict[str, ADEAccumulator] = field(
        default_factory=lambda: {p: ADEAccumulator() for p in SPLIT_PARTS}
    )

    def add(
        self,
        condition: str,
        prompted: np.ndarray,
        pred: np.ndarray,
        pred_valid: np.ndarray,
        uncond: np.ndarray,
        uncond_valid: np.ndarray,
        gt: np.ndarray,
        gt_valid: np.ndarray,
    ) -> None:
        """One scene: ``prompted [A]`` bool; ``pred`` / ``uncond`` ``[M, A, T, 2]`` (scene frame, metres) with
        validity ``[M, A, T]``; the log ``gt [A, T, 2]`` / ``gt_valid [A, T]``."""
        for mask, tag in ((prompted, "prompted"), (~prompted, "unprompted")):
            self.parts[tag].add(
                condition, pred[:, mask], gt[None, mask], gt_valid[None, mask], pred_valid[:, mask]
            )
            self.parts[f"uncond_{tag}"].add(
                condition, uncond[:, mask], gt[None, mask], gt_valid[None, mask], uncond_valid[:, mask]
            )

    def merge(self, other: PromptedSplit) -> None:
        for p in SPLIT_PARTS:
            self.parts[p].merge(other.parts[p])

    def result(self) -> dict[str, dict[str, float]]:
        """Condition key -> share of the agent-steps that are prompted, the four ADEs (metres) and the gain
        ceiling (percent; NaN where nothing is valid)."""
        out = {}
        for key in self.parts["prompted"].result():
            n_p, n_u = self.parts["uncond_prompted"].count(key), self.parts["uncond_unprompted"].count(key)
            e_p = self.parts["uncond_prompted"].ade(key) * n_p if n_p else 0.0
            e_u = self.parts["uncond_unprompted"].ade(key) * n_u if n_u else 0.0
            total = e_p + e_u
            out[key] = {
                "prompted_share": n_p / (n_p + n_u) if n_p + n_u else float("nan"),
                "ade_prompted": self.parts["prompted"].ade(key),
                "ade_unprompted": self.parts["unprompted"].ade(key),
                "uncond_ade_prompted": self.parts["uncond_prompted"].ade(key),
                "uncond_ade_unprompted": self.parts["uncond_unprompted"].ade(key),
                "gain_ceiling_percent": 100.0 * e_p / total if total > 0 else float("nan"),
            }
        return out

    def state(self) -> dict[str, Any]:
        return {p: a.state() for p, a in self.parts.items()}

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> PromptedSplit:
        return cls({p: ADEAccumulator.from_state(state.get(p, {})) for p in SPLIT_PARTS})


#: speed classes of :class:`AgentClassADE`: (name, upper bound in m/s of the speed at the current step)
SPEED_CLASSES: tuple[tuple[str, float], ...] = (("still", 0.5), ("slow", 5.0), ("fast", math.inf))


def agent_classes(scene: Scene, index: np.ndarray) -> list[str]:
    """``"<type>/<speed class>"`` of each slot (``index`` ``[A]``, -1 = padding -> ``""``): the agent's
    :class:`prosim.scene.AgentType` name in lower case and its :data:`SPEED_CLASSES` name at the current step."""
    from prosim.scene import AgentType

    ag, ci = scene.agents, scene.current_index
    out = []
    for i in np.asarray(index, np.int64):
        if i < 0:
            out.append("")
            continue
        speed = float(np.linalg.norm(ag.velocity[i, ci, :2]))
        speed_class = next(name for name, top in SPEED_CLASSES if speed < top)
        out.append(f"{AgentType(int(ag.types[i])).name.lower()}/{speed_class}")
    return out


@dataclass
class AgentClassADE:
    """The ADE of the unconditional and the all-types rollout split by agent class (:func:`agent_classes`:
    type and speed at the current step; beyond the paper). The pooled ADE hides which agents carry the
    error: on WOMD most agents are parked, and nearly all the error is in the moving vehicles.

    Attributes:
        by_class: class -> pooled ADE sums per condition key (:class:`ADEAccumulator`, exact).
    """

    by_class: dict[str, ADEAccumulator] = field(default_factory=dict)

    def add(
        self,
        condition: str,
        classes: Sequence[str],
        pred: np.ndarray,
        pred_valid: np.ndarray,
        gt: np.ndarray,
        gt_valid: np.ndarray,
    ) -> None:
        """One scene: ``classes`` per slot; ``pred`` ``[M, A, T, 2]`` (scene frame, metres), ``pred_valid``
        ``[M, A, T]``; the log ``gt`` ``[A, T, 2]``, ``gt_valid`` ``[A, T]``."""
        names = np.asarray(classes, dtype=object)
        for cls in sorted({c for c in classes if c}):
            m = names == cls
            acc = self.by_class.setdefault(cls, ADEAccumulator())
            acc.add(condition, pred[:, m], gt[None, m], gt_valid[None, m], pred_valid[:, m])

    def merge(self, other: AgentClassADE) -> None:
        for cls, acc in other.by_class.items():
            self.by_class.setdefault(cls, ADEAccumulator()).merge(acc)

    def result(self) -> dict[str, dict[str, dict[str, float]]]:
        """Condition key -> class -> ``ade`` (metres), ``share`` (of the condition's valid agent-steps) and
        ``contribution_m`` (ade x share: the class's part of the pooled ADE, metres)."""
        conds = {c for acc in self.by_class.values() for c in acc.result()}
        out: dict[str, dict[str, dict[str, float]]] = {}
        for cond in sorted(conds, key=lambda c: (c != UNCONDITIONAL, c)):  # the unconditional row first
            total = sum(acc.count(cond) for acc in self.by_class.values())
            for cls in sorted(self.by_class):
                acc = self.by_class[cls]
                n = acc.count(cond)
                if not n:
                    continue
                share = n / total
                ade_m = acc.ade(cond)
                out.setdefault(cond, {})[cls] = {
                    "ade": ade_m,
                    "share": share,
                    "contribution_m": ade_m * share,
                }
        return out

    def state(self) -> dict[str, Any]:
        return {cls: acc.state() for cls, acc in self.by_class.items()}

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> AgentClassADE:
        return cls({k: ADEAccumulator.from_state(v) for k, v in state.items()})


@dataclass
class ControlStats:
    """The raw, mergeable statistics of the controllability rollouts of some chunks of scenes.

    Every sum is exact (:class:`prosim.utils.exact_sum.ExactSum`), so merging the chunks' stats in chunk order
    (:mod:`prosim.eval.distributed`) gives the numbers of one pass over all of them, bit for bit.

    Attributes:
        ade: pooled ADE sums per condition at the main ratio (the unconditional rollout included).
        ade_by_ratio: prompt ratio -> pooled ADE sums of the prompt-quantity conditions there.
        follow: rollout condition -> prompt kind -> prompt-following tally.
        follow_by_tag: rollout condition -> ``"action:Tag"`` / ``"interaction:Tag"`` -> the same tally per tag.
        prompt_counts: prompt type -> candidate prompts kept at the main ratio, summed over the scenes.
        parked: rollout condition (unconditional, all types) -> the drift of the agents the log keeps parked.
        split: the main-ratio ADEs split into prompted and unprompted agents (:class:`PromptedSplit`).
        by_class: the unconditional and all-types ADEs split by agent class (:class:`AgentClassADE`).
        scenes: scenes rolled out.
    """

    ade: ADEAccumulator = field(default_factory=ADEAccumulator)
    ade_by_ratio: dict[float, ADEAccumulator] = field(default_factory=dict)
    follow: dict[str, dict[str, FollowTally]] = field(default_factory=dict)
    follow_by_tag: dict[str, dict[str, FollowTally]] = field(default_factory=dict)
    prompt_counts: dict[str, int] = field(default_factory=dict)
    parked: dict[str, ParkedTally] = field(default_factory=dict)
    split: PromptedSplit = field(default_factory=PromptedSplit)
    by_class: AgentClassADE = field(default_factory=AgentClassADE)
    scenes: int = 0

    def merge(self, other: ControlStats) -> None:
        """Add ``other``'s statistics (merge chunks in chunk order to keep the keys' order of one pass)."""
        self.ade.merge(other.ade)
        for r, acc in other.ade_by_ratio.items():
            self.ade_by_ratio.setdefault(r, ADEAccumulator()).merge(acc)
        _merge_tallies(self.follow, other.follow)
        _merge_tallies(self.follow_by_tag, other.follow_by_tag)
        for k, n in other.prompt_counts.items():
            self.prompt_counts[k] = self.prompt_counts.get(k, 0) + n
        for c, tally in other.parked.items():
            self.parked.setdefault(c, ParkedTally()).merge(tally)
        self.split.merge(other.split)
        self.by_class.merge(other.by_class)
        self.scenes += other.scenes


def _rows_without_gain(ades: Mapping[str, float], columns: Sequence[Any]) -> list[dict[str, Any]]:
    from prosim.eval.controllability import PAPER_RESULTS

    rows = []
    for col in columns:
        key = condition_key(col.condition)
        paper = PAPER_RESULTS.get(key)
        rows.append(
            dataclasses.asdict(
                TableRow(
                    col.label,
                    key,
                    ades.get(key),
                    None,
                    None if paper is None else paper[0],
                    None if paper is None else paper[1],
                )
            )
        )
    return rows


def control_jobs(spec: PolicySpec, config: EvalConfig, notes: list[str]) -> list[tuple[float | None, str]]:
    """The rollouts of every chunk: (ratio, or None for the unconditional rollout; condition key), in order."""
    main = config.main_ratio
    conds = config.conditions.conditions()
    if spec.uses_prompts and not spec.supports_text:  # baselines ignore every prompt type alike
        dropped = [c for c in conds if PromptType.TEXT.value in c.split("+")]
        conds = [c for c in conds if c not in dropped]
        notes.append(f"the model has no text module: text conditions not evaluated ({', '.join(dropped)})")
    if config.interactions:
        conds = [*conds, PromptType.INTERACTION.value]
    jobs: list[tuple[float | None, str]] = [(None, UNCONDITIONAL)] + [(main, c) for c in conds]
    for r in config.prompt_ratios:
        if r != main:
            jobs += [(r, c) for c in QUANTITY_CONDITIONS if c in conds]
    return jobs


def run_controllability(
    spec: PolicySpec,
    scenes: Sequence[Scene],
    config: EvalConfig,
    seed_counter: list[int],
    tput: Throughput,
    progress: Progress,
    notes: list[str],
    pools: Sequence[PromptPool],
) -> dict[str, Any]:
    jobs = control_jobs(spec, config, notes)
    stats = collect_controllability(
        spec, scenes, config, config.seed + seed_counter[0], tput, progress, pools, jobs
    )
    seed_counter[0] += math.ceil(len(scenes) / config.batch_size)
    return controllability_report(stats, spec, config, notes)


def collect_controllability(
    spec: PolicySpec,
    scenes: Sequence[Scene],
    config: EvalConfig,
    first_seed: int,
    tput: Throughput,
    progress: Progress,
    pools: Mapping[int, PromptPool] | Sequence[PromptPool],
    jobs: Sequence[tuple[float | None, str]],
    chunk_ids: Collection[int] | None = None,
) -> ControlStats:
    """Roll out the chunks ``chunk_ids`` (global indices; None = all) of ``scenes`` under every job.

    Chunk ``j`` uses the torch seed ``first_seed + j`` for every job (common random numbers); ``pools[i]`` is
    the prompt pool of scene ``i`` (only those of the chunks rolled out are read).
    """
    from prosim.labels import score_rollouts

    main = config.main_ratio
    stats = ControlStats(ade_by_ratio={r: ADEAccumulator() for r in config.prompt_ratios})
    acc_main, acc_ratio, follow = stats.ade, stats.ade_by_ratio, stats.follow
    all_key = condition_key(TYPE_ORDER)
    inter_key = PromptType.INTERACTION.value
    follow_keys = {UNCONDITIONAL, all_key} | {t.value for t in TYPE_ORDER} | {inter_key}
    # the unconditional rollout is scored on every prompt type that is evaluated
    uncond_target = condition_key([*TYPE_ORDER, PromptType.INTERACTION]) if config.interactions else all_key
    for ci, chunk in enumerate(chunks(len(scenes), config.batch_size)):
        if chunk_ids is not None and ci not in chunk_ids:
            continue
        batch = [scenes[i] for i in chunk]
        # every labelled tag of an agent fits (at 100 % of the prompts it gets all of them)
        most_tags = max((len(a.actions) for i in chunk for a in pools[i].full.agents), default=0)
        sim = make_simulator(
            spec.policy, batch, config, temperature=config.control_temperature, max_actions=most_tags
        )
        # scene b of the chunk -> its unconditional prediction, validity and slot ids (for the split)
        uncond: dict[int, tuple[np.ndarray, np.ndarray, list[str]]] = {}
        for r, c in jobs:
            prompts = [pools[i].sample((), main) if r is None else pools[i].sample(c, r) for i in chunk]
            t0 = time.perf_counter()
            # common random numbers: every condition of a chunk uses the same seed
            ro = sim.rollout(batch, prompts, num_rollouts=config.control_rollouts, seed=first_seed + ci)
            tput.add(time.perf_counter() - t0, ro)
            for b, i in enumerate(chunk):
                scene = scenes[i]
                gt, gv = _gt_future(scene, np.asarray(ro.agent_index[b]), ro.num_steps)
                pred, pv = ro.position[b], ro.valid[b]  # [M, A, T, 2], [M, A, T]
                if r is None:
                    for a in (acc_main, *acc_ratio.values()):
                        a.add(UNCONDITIONAL, pred, gt[None], gv[None], pv)
                    uncond[b] = (pred, pv, [str(x) for x in ro.agent_ids[b]])
                else:
                    if r == main:
                        acc_main.add(c, pred, gt[None], gv[None], pv)
                        slot_ids = [str(x) for x in ro.agent_ids[b]]
                        mask = prompted_slots(prompts[b], slot_ids, c)
                        if mask is not None and b in uncond and uncond[b][2] == slot_ids:
                            stats.split.add(c, mask, pred, pv, uncond[b][0], uncond[b][1], gt, gv)
                    acc_ratio[r].add(c, pred, gt[None], gv[None], pv)
                if r is None or (r == main and c == all_key):
                    stats.parked.setdefault(c, ParkedTally()).add(
                        scene, np.asarray(ro.agent_index[b]), gt, gv, pred, pv
                    )
                    classes = agent_classes(scene, np.asarray(ro.agent_index[b]))
                    stats.by_class.add(c, classes, pred, pv, gt, gv)
                if (r is None or r == main) and c in follow_keys:
                    target = pools[i].sample(uncond_target if r is None else c, main)
                    _pool_scores(
                        score_rollouts(_slice_rollout(ro, b), [scene], [target]),
                        follow.setdefault(c, {}),
                        stats.follow_by_tag.setdefault(c, {}),
                    )
            progress.update()
        for i in chunk:
            for k, n in pools[i].counts(main).items():
                stats.prompt_counts[k] = stats.prompt_counts.get(k, 0) + n
        stats.scenes += len(chunk)
    return stats


def controllability_report(
    stats: ControlStats, spec: PolicySpec, config: EvalConfig, notes: list[str]
) -> dict[str, Any]:
    """The controllability section of the summary (tables, prompt quantity, prompt following) from ``stats``."""
    main = config.main_ratio
    ades = stats.ade.result()
    base = ades.get(UNCONDITIONAL, float("nan"))
    report: dict[str, Any] = {
        "data_ratio": main,
        "ratios": list(config.prompt_ratios),
        "ade": ades,
        "control_rollouts": config.control_rollouts,
        "prompts_per_scene": (
            {k: n / stats.scenes for k, n in stats.prompt_counts.items()} if stats.scenes else {}
        ),
    }
    if np.isfinite(base) and base > 0:
        report["table1"] = [dataclasses.asdict(x) for x in build_table(ades, TABLE1)]
        report["table_a1"] = [dataclasses.asdict(x) for x in build_table(ades, TABLE_A1)]
        report["all_combinations"] = [dataclasses.asdict(x) for x in all_combinations_table(ades)]
        by_ratio = {r: a.result() for r, a in stats.ade_by_ratio.items()}
        report["prompt_quantity"] = prompt_quantity_table(by_ratio) if len(by_ratio) > 1 else None
        if not spec.uses_prompts:
            notes.append(
                "ignores prompts: its prompted rollouts equal the unconditional one (same seed), so "
                "% Gain is 0 and the pass rates measure how often the log's prompts hold without "
                "being asked"
            )
    else:
        notes.append(
            f"the unconditional ADE is {base!r} m (0 = the policy reproduces the log), so % Gain is undefined"
        )
        report["table1"] = _rows_without_gain(ades, TABLE1)
        report["table_a1"] = _rows_without_gain(ades, TABLE_A1)
        report["all_combinations"] = []
        report["prompt_quantity"] = None
    if config.interactions:
        inter_key = PromptType.INTERACTION.value
        gain = (
            percent_gain(base, ades[inter_key])
            if np.isfinite(base) and base > 0 and inter_key in ades
            else None
        )
        report["interaction"] = {"ade": ades.get(inter_key, float("nan")), "percent_gain": gain}
        if spec.uses_prompts and not getattr(
            getattr(spec.policy, "config", None), "interaction_prompts", False
        ):
            notes.append("the model reads no interaction prompts (ModelConfig.interaction_prompts is off)")
    report["prompt_following"] = {k: _finish_scores(v) for k, v in stats.follow.items()}
    report["prompt_following_by_tag"] = {k: _finish_tags(v) for k, v in stats.follow_by_tag.items()}
    report["parked"] = {k: v.result() for k, v in stats.parked.items()}
    report["prompted_split"] = stats.split.result()
    report["by_agent_class"] = stats.by_class.result()
    return report


def _slice_rollout(ro: Any, b: int) -> Any:
    """A view of scene ``b`` of a rollout with the attributes :func:`prosim.labels.score_rollouts` reads."""
    return SimpleNamespace(
        position=ro.position[b : b + 1],
        heading=ro.heading[b : b + 1],
        valid=ro.valid[b : b + 1],
        agent_ids=ro.agent_ids[b : b + 1],
    )
