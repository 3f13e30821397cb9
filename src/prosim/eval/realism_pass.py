"""The realism pass of ``prosim eval`` (paper Table 2, WOSAC): rollouts -> WOSAC arrays -> scores.

Also scores precomputed rollout files (:func:`evaluate_rollout_file`).
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from prosim.errors import FormatError, ProsimError
from prosim.eval.config import EvalConfig, config_dict
from prosim.eval.policies import PolicySpec
from prosim.eval.realism import (
    RealismConfig,
    RealismResult,
    RolloutMismatchError,
    aggregate_results,
    prepare_tracks,
    score_scene,
    sim_agent_indices,
)
from prosim.eval.rollouts import PolicyEvaluation, Progress, Throughput, chunks, make_simulator
from prosim.eval.sampling import listed_prompts
from prosim.eval.scenes import scene_name
from prosim.scene import Scene

log = logging.getLogger(__name__)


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



def _score_worker_init() -> None:
    import torch

    torch.set_num_threads(1)  # one process per core: no oversubscription


def run_realism(spec: PolicySpec, scenes: Sequence[Scene], config: EvalConfig, seed_counter: list[int],
             tput: Throughput, progress: Progress, notes: list[str]) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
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
        for chunk in chunks(len(scenes), config.batch_size):
            batch = [scenes[i] for i in chunk]
            sim = make_simulator(spec.policy, batch, config)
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
    for (name, _), res in zip(pending, results, strict=True):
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
    ev = PolicyEvaluation(f"rollout-{p.stem}", str(p), data_label, len(matched), config_dict(config),
                          realism=summary, realism_scenes=per_scene, notes=notes)
    ev.runtime = {"device": None, "batch_size": None, "total": None}
    return ev
