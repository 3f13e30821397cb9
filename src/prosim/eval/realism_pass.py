"""The realism pass of ``prosim eval`` (paper Table 2, WOSAC): rollouts -> WOSAC arrays -> scores.

Also scores precomputed rollout files (:func:`evaluate_rollout_file`).
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from prosim.errors import FormatError, ProsimError
from prosim.eval.config import EvalConfig, config_dict
from prosim.eval.policies import PolicySpec
from prosim.eval.realism import (
    RealismConfig,
    RealismResult,
    aggregate_results,
    prepare_tracks,
    score_scene,
    simulated_from_rollout,
)
from prosim.eval.rollouts import PolicyEvaluation, Progress, Throughput, chunks, make_simulator
from prosim.eval.sampling import listed_prompts
from prosim.eval.scenes import scene_name
from prosim.scene import Scene

log = logging.getLogger(__name__)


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
        simulated_from_rollout(scene, rollout, b, where)


def _score_worker_init() -> None:
    import torch

    torch.set_num_threads(1)  # one process per core: no oversubscription


@dataclass(frozen=True)
class SceneRealism:
    """The realism of one scene: its index in the scene list, its name, its scores (None: skipped, no
    evaluated agent)."""

    index: int
    name: str
    result: RealismResult | None


def run_realism(
    spec: PolicySpec,
    scenes: Sequence[Scene],
    config: EvalConfig,
    seed_counter: list[int],
    tput: Throughput,
    progress: Progress,
    notes: list[str],
) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    records = collect_realism(spec, scenes, config, config.seed + seed_counter[0], tput, progress)
    seed_counter[0] += math.ceil(len(scenes) / config.batch_size)
    return realism_summary(records, config, notes)


def collect_realism(
    spec: PolicySpec,
    scenes: Sequence[Scene],
    config: EvalConfig,
    first_seed: int,
    tput: Throughput,
    progress: Progress,
    chunk_ids: Collection[int] | None = None,
) -> list[SceneRealism]:
    """Roll out and score the chunks ``chunk_ids`` (global indices; None = all): chunk ``j`` uses the torch
    seed ``first_seed + j``. Returns the scenes' records in scene order."""
    rconf = RealismConfig.for_challenge(config.challenge)
    pending: list[tuple[int, str, Any]] = []  # (index, name, RealismResult / Future / None), in scene order
    pool = None
    if config.workers > 0:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(
            config.workers, mp_context=multiprocessing.get_context("spawn"), initializer=_score_worker_init
        )
    try:
        for ci, chunk in enumerate(chunks(len(scenes), config.batch_size)):
            if chunk_ids is not None and ci not in chunk_ids:
                continue
            batch = [scenes[i] for i in chunk]
            sim = make_simulator(spec.policy, batch, config)
            t0 = time.perf_counter()
            ro = sim.rollout(
                batch,
                [listed_prompts(x) for x in batch],
                num_rollouts=config.rollouts,
                seed=first_seed + ci,
            )
            tput.add(time.perf_counter() - t0, ro)
            for b, i in enumerate(chunk):
                scene = scenes[i]
                name = scene_name(scene, i)
                try:
                    prepare_tracks(scene)
                except ProsimError as err:
                    pending.append((i, name, None))
                    log.warning("realism: skipping %s (%s)", name, err)
                    continue
                arr = simulated_from_rollout(scene, ro, b)
                if pool is None:
                    pending.append((i, name, score_scene(scene, arr, rconf)))
                else:  # scoring overlaps the next chunk's rollout
                    pending.append((i, name, pool.submit(score_scene, scene, arr, rconf)))
            progress.update()
        return [
            SceneRealism(i, name, r if pool is None or r is None else r.result()) for i, name, r in pending
        ]
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)


def realism_summary(
    records: Sequence[SceneRealism], config: EvalConfig, notes: list[str]
) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    """The realism section of the summary and the per-scene results from the scenes' records (in scene order)."""
    rconf = RealismConfig.for_challenge(config.challenge)
    skipped = [x.name for x in records if x.result is None]
    results = [x.result for x in records if x.result is not None]
    per_scene: list[dict[str, Any]] = []
    for x in records:
        if x.result is None:
            continue
        d = x.result.to_dict()
        d.pop("per_object_log_likelihood", None)
        d["scene"] = x.name
        per_scene.append(d)
    if skipped:
        notes.append(
            f"realism skipped {len(skipped)} scene(s) without an evaluated agent (SDC or "
            f"tracks_to_predict valid at the current step): {skipped[:5]}"
        )
    if not results:
        notes.append("realism: no scene could be scored")
        return None, per_scene
    summary = aggregate_results(results, rconf)
    summary["num_rollouts"] = config.rollouts
    summary["skipped_scenes"] = skipped
    return summary, per_scene


def evaluate_rollout_file(
    path: str | os.PathLike[str], scenes: Sequence[Scene], config: EvalConfig, data_label: str = ""
) -> PolicyEvaluation:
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
            raise FormatError(
                f"the rollout is for scenario {lost[0]!r}, which is not in the dataset "
                f"({len(scenes)} scenes)",
                path=p,
                field="scenario_ids",
            )
        matched = [by_id[s] for s in ids]
    else:
        if ro.num_scenes > len(scenes):
            raise FormatError(
                f"the rollout has {ro.num_scenes} scenes but the dataset only {len(scenes)}",
                path=p,
                field="scenario_ids",
            )
        matched = list(scenes[: ro.num_scenes])
    check_rollout_for_scenes(ro, matched, where=str(p))
    notes: list[str] = ["realism of precomputed rollouts; controllability needs a policy and is not run"]
    rconf = RealismConfig.for_challenge(config.challenge)
    results, per_scene = [], []
    for b, scene in enumerate(matched):
        res = score_scene(scene, simulated_from_rollout(scene, ro, b, str(p)), rconf, where=str(p))
        results.append(res)
        d = res.to_dict()
        d.pop("per_object_log_likelihood", None)
        d["scene"] = scene_name(scene, b)
        per_scene.append(d)
    summary = aggregate_results(results, rconf)
    summary["num_rollouts"] = ro.num_rollouts
    summary["skipped_scenes"] = []
    ev = PolicyEvaluation(
        f"rollout-{p.stem}",
        str(p),
        data_label,
        len(matched),
        config_dict(config),
        realism=summary,
        realism_scenes=per_scene,
        notes=notes,
    )
    ev.runtime = {"device": None, "batch_size": None, "total": None}
    return ev
