"""The controllability pass of ``prosim eval`` (paper Section 5.2, Tables 1 / A1, the prompt-quantity ablation)."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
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


def _pool_scores(reports: Sequence[Sequence[Any]], into: dict[str, list[float]]) -> None:
    for per_scene in reports:
        for rep in per_scene:
            for s in rep.scores:
                acc = into.setdefault(s.kind.value, [0.0, 0.0, 0.0])
                acc[0] += 1
                acc[1] += float(s.passed)
                acc[2] += float(s.score)


def _finish_scores(acc: Mapping[str, list[float]]) -> dict[str, dict[str, float]]:
    out = {
        k: {"n": int(v[0]), "pass_rate": v[1] / v[0], "mean_score": v[2] / v[0]}
        for k, v in acc.items()
        if v[0]
    }
    n = sum(v[0] for v in acc.values())
    if n:
        out["all"] = {
            "n": int(n),
            "pass_rate": sum(v[1] for v in acc.values()) / n,
            "mean_score": sum(v[2] for v in acc.values()) / n,
        }
    return out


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
    from prosim.labels import score_rollouts

    main = config.main_ratio
    conds = config.conditions.conditions()
    if spec.uses_prompts and not spec.supports_text:  # baselines ignore every prompt type alike
        dropped = [c for c in conds if PromptType.TEXT.value in c.split("+")]
        conds = [c for c in conds if c not in dropped]
        notes.append(f"the model has no text module: text conditions not evaluated ({', '.join(dropped)})")
    inter_key = PromptType.INTERACTION.value
    if config.interactions:
        conds = [*conds, inter_key]
    # work list: (ratio or None for the unconditional rollout, condition key)
    jobs: list[tuple[float | None, str]] = [(None, UNCONDITIONAL)] + [(main, c) for c in conds]
    for r in config.prompt_ratios:
        if r != main:
            jobs += [(r, c) for c in QUANTITY_CONDITIONS if c in conds]
    acc_main = ADEAccumulator()
    acc_ratio: dict[float, ADEAccumulator] = {r: ADEAccumulator() for r in config.prompt_ratios}
    follow: dict[str, dict[str, list[float]]] = {}
    all_key = condition_key(TYPE_ORDER)
    follow_keys = {UNCONDITIONAL, all_key} | {t.value for t in TYPE_ORDER} | {inter_key}
    # the unconditional rollout is scored on every prompt type that is evaluated
    uncond_target = condition_key([*TYPE_ORDER, PromptType.INTERACTION]) if config.interactions else all_key
    chunk_seed = config.seed + seed_counter[0]
    for ci, chunk in enumerate(chunks(len(scenes), config.batch_size)):
        batch = [scenes[i] for i in chunk]
        sim = make_simulator(spec.policy, batch, config, temperature=config.control_temperature)
        for r, c in jobs:
            prompts = [pools[i].sample((), main) if r is None else pools[i].sample(c, r) for i in chunk]
            t0 = time.perf_counter()
            # common random numbers: every condition of a chunk uses the same seed
            ro = sim.rollout(batch, prompts, num_rollouts=config.control_rollouts, seed=chunk_seed + ci)
            tput.add(time.perf_counter() - t0, ro)
            for b, i in enumerate(chunk):
                scene = scenes[i]
                gt, gv = _gt_future(scene, np.asarray(ro.agent_index[b]), ro.num_steps)
                pred, pv = ro.position[b], ro.valid[b]  # [M, A, T, 2], [M, A, T]
                if r is None:
                    for a in (acc_main, *acc_ratio.values()):
                        a.add(UNCONDITIONAL, pred, gt[None], gv[None], pv)
                else:
                    if r == main:
                        acc_main.add(c, pred, gt[None], gv[None], pv)
                    acc_ratio[r].add(c, pred, gt[None], gv[None], pv)
                if (r is None or r == main) and c in follow_keys:
                    target = pools[i].sample(uncond_target if r is None else c, main)
                    _pool_scores(
                        score_rollouts(_slice_rollout(ro, b), [scene], [target]), follow.setdefault(c, {})
                    )
            progress.update()
    seed_counter[0] += math.ceil(len(scenes) / config.batch_size)
    ades = acc_main.result()
    base = ades.get(UNCONDITIONAL, float("nan"))
    report: dict[str, Any] = {
        "data_ratio": main,
        "ratios": list(config.prompt_ratios),
        "ade": ades,
        "control_rollouts": config.control_rollouts,
        "prompts_per_scene": _mean_counts(pools, main),
    }
    if np.isfinite(base) and base > 0:
        report["table1"] = [dataclasses.asdict(x) for x in build_table(ades, TABLE1)]
        report["table_a1"] = [dataclasses.asdict(x) for x in build_table(ades, TABLE_A1)]
        report["all_combinations"] = [dataclasses.asdict(x) for x in all_combinations_table(ades)]
        by_ratio = {r: a.result() for r, a in acc_ratio.items()}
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
    report["prompt_following"] = {k: _finish_scores(v) for k, v in follow.items()}
    return report


def _mean_counts(pools: Sequence[PromptPool], ratio: float) -> dict[str, float]:
    if not pools:
        return {}
    keys = [t.value for t in TYPE_ORDER]
    return {k: float(np.mean([p.counts(ratio)[k] for p in pools])) for k in keys}


def _slice_rollout(ro: Any, b: int) -> Any:
    """A view of scene ``b`` of a rollout with the attributes :func:`prosim.labels.score_rollouts` reads."""
    return SimpleNamespace(
        position=ro.position[b : b + 1],
        heading=ro.heading[b : b + 1],
        valid=ro.valid[b : b + 1],
        agent_ids=ro.agent_ids[b : b + 1],
    )
