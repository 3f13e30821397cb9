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
device reproduce the same numbers, on any number of ranks: :mod:`prosim.eval.distributed` (``prosim eval
--devices N``) gives each rank whole chunks and merges their exact statistics into the same summary.

The pieces, each importing only those listed before it: :mod:`prosim.eval.config` (settings),
:mod:`prosim.eval.scenes` (scene loading), :mod:`prosim.eval.policies` (policy lookup),
:mod:`prosim.eval.sampling` (prompt sampling), :mod:`prosim.eval.rollouts` (shared rollout machinery),
:mod:`prosim.eval.realism_pass` and :mod:`prosim.eval.control_pass`; this module runs them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from prosim.errors import ConfigError
from prosim.eval.config import (
    QUANTITY_CONDITIONS,
    ConditionSet,
    EvalConfig,
    config_dict,
    parse_ratios,
)
from prosim.eval.control_pass import run_controllability
from prosim.eval.controllability import PROMPT_RATIOS
from prosim.eval.policies import Baseline, PolicySpec, default_checkpoint, resolve_policy
from prosim.eval.realism_pass import (
    check_rollout_for_scenes,
    evaluate_rollout_file,
    run_realism,
)
from prosim.eval.rollouts import PolicyEvaluation, Progress, Throughput, make_simulator
from prosim.eval.sampling import PromptPool, build_prompt_pools, listed_prompts
from prosim.eval.scenes import SceneList, load_scenes, scene_name
from prosim.io.registry import expand_sources
from prosim.scene import Scene

# private names of the single-module runner, kept for callers that used them
_config_dict = config_dict
_simulator = make_simulator


def evaluate(
    spec: PolicySpec,
    scenes: Sequence[Scene],
    config: EvalConfig,
    data_label: str = "",
    pools: Sequence[PromptPool] | None = None,
) -> PolicyEvaluation:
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
        n_jobs = (
            1
            + len(config.conditions.conditions())
            + len(QUANTITY_CONDITIONS) * (len(config.prompt_ratios) - 1)
        )
        n_calls += n_jobs * math.ceil(len(scenes) / config.batch_size)
    progress = Progress(n_calls, f"eval {spec.name}", config.progress)
    ev = PolicyEvaluation(spec.name, spec.source, data_label, len(scenes), config_dict(config))
    try:
        if config.realism:
            ev.realism, ev.realism_scenes = run_realism(
                spec, scenes, config, counter, t_real, progress, notes
            )
        if config.controllability:
            if pools is None:
                pools = build_prompt_pools(scenes, config.seed)
            # the controllability chunks' seeds follow the realism chunks' whether or not realism ran, so a
            # stochastic policy's controllability numbers do not depend on --no-realism
            counter[0] = math.ceil(len(scenes) / config.batch_size)
            ev.controllability = run_controllability(
                spec, scenes, config, counter, t_ctrl, progress, notes, pools
            )
    finally:
        progress.close()
    ev.runtime = runtime_dict(config, t_real, t_ctrl)
    ev.notes = notes
    return ev


def runtime_dict(
    config: EvalConfig, t_real: Throughput, t_ctrl: Throughput, ranks: int = 1
) -> dict[str, Any]:
    """The ``runtime`` section of a policy's evaluation. ``ranks`` > 1 (:mod:`prosim.eval.distributed`): the
    throughputs are summed over the ranks, so ``seconds`` is rollout time summed over the devices and the rates
    are per device."""
    total = Throughput(
        t_real.seconds + t_ctrl.seconds,
        t_real.calls + t_ctrl.calls,
        t_real.scenes + t_ctrl.scenes,
        t_real.scene_rollouts + t_ctrl.scene_rollouts,
        t_real.agent_steps + t_ctrl.agent_steps,
    )
    runtime: dict[str, Any] = {
        "device": config.device,
        "batch_size": config.batch_size,
        "ranks": ranks,
        "total": total.to_dict(),
    }
    if config.realism:
        runtime["realism"] = t_real.to_dict()
    if config.controllability:
        runtime["controllability"] = t_ctrl.to_dict()
    return runtime


__all__ = [
    "PROMPT_RATIOS",
    "QUANTITY_CONDITIONS",
    "Baseline",
    "ConditionSet",
    "EvalConfig",
    "PolicyEvaluation",
    "PolicySpec",
    "PromptPool",
    "SceneList",
    "Throughput",
    "build_prompt_pools",
    "check_rollout_for_scenes",
    "default_checkpoint",
    "evaluate",
    "evaluate_rollout_file",
    "expand_sources",
    "listed_prompts",
    "load_scenes",
    "parse_ratios",
    "resolve_policy",
    "scene_name",
]
