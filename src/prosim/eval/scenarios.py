"""Triggered-scenario benchmark: how often a policy follows the prompts that a scenario's triggers set.

A *scenario* is a prompt file that names its scene and has triggers (``examples/scenarios/*.json``,
:func:`prosim.api.load_scenario`). One episode of it: :class:`prosim.env.ProsimAVEnv` with the ego (the SDC)
replaying its logged motion through POSE actions (:func:`log_replay_action`: the scripted ego of
``tests/env/test_trigger_scenarios.py``), ``reset(seed=s)`` and ``episode_steps`` steps; the policy drives
everyone else, the triggers fire at re-plans, and the rollout is scored with
:func:`prosim.labels.score_rollout` against the prompts in effect (each fired trigger's prompts applied
from its firing step, :func:`prosim.sim.prompt_changes.applied_prompts`). Only the scores of the agents a
trigger names are kept: the scenario's point is what those agents do.

A single episode is one sample of a sampled policy (the shipped model samples at its temperature), so
:func:`evaluate_scenarios` runs ``seeds`` episodes per scenario (seeds ``0 .. seeds - 1``) and reports, per
scenario: the share of episodes in which every trigger fired, the share in which every triggered prompt
passed, and each triggered prompt's pass rate and mean scored value (goal: metres from it at its time;
tags: the share of the tag's steps on which the rollout shows it).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from prosim.config import check_ints
from prosim.errors import ConfigError
from prosim.scene import frames

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ScenarioBenchConfig:
    """Settings of :func:`evaluate_scenarios`.

    Attributes:
        seeds: episodes per scenario (``ProsimAVEnv.reset(seed=0 .. seeds - 1)``).
        episode_steps: steps per episode (at most 80: the model's horizon).
        max_pose_delta: the POSE action limits (forward m, sideways m, heading rad per step): large enough
            for a logged ego at highway speed (5 m per step = 50 m/s).
        device: torch device of the rollouts.
    """

    seeds: int = 8
    episode_steps: int = 80
    max_pose_delta: tuple[float, float, float] = (5.0, 3.0, 0.6)
    device: str = "cpu"

    def __post_init__(self) -> None:
        check_ints(self, ("seeds", "episode_steps"), prefix="scenarios")
        if self.episode_steps > 80:
            raise ConfigError(
                f"expected at most 80 steps (the model's horizon), got {self.episode_steps}",
                field="scenarios.episode_steps",
            )


def log_replay_action(env: Any) -> np.ndarray:
    """The POSE action ``[dx, dy, dheading]`` (ego frame) that moves the ego of ``env`` (a
    :class:`prosim.env.ProsimAVEnv` with ``action=pose``) from its current pose to its logged pose at the
    next step; ``[0, 0, 0]`` (stay) where the log has no valid pose there."""
    scene = env.scene
    e, step = scene.sdc_index, scene.current_index + int(env.state.step) + 1
    if step >= scene.num_steps or not bool(scene.agents.valid[e, step]):
        return np.zeros(3, np.float32)
    p0 = env.state.current_pose()[0, int(env.state.batch.sdc_slot[0])].cpu().numpy().astype(np.float64)
    p1 = scene.agents.position[e, step, :2].astype(np.float64)
    h1 = float(scene.agents.heading[e, step])
    return frames.relative_pose(p0[:2], p0[2], p1, h1).astype(np.float32)


def run_episode(env: Any, seed: int, steps: int = 80) -> dict[str, Any]:
    """One episode of ``env`` with the log-replay ego: ``reset(seed=seed)``, then ``steps`` steps; returns
    the last step's ``info`` (``info["prompt_events"]``: the triggers that fired)."""
    _, info = env.reset(seed=seed)
    for _ in range(steps):
        _, _, _, _, info = env.step(log_replay_action(env))
    return info


def triggered_scores(env: Any) -> list[Any]:
    """The :class:`prosim.labels.scoring.PromptScore` of every prompt of the episode so far that names an
    agent some trigger of the scenario sets prompts for."""
    from prosim.labels.scoring import score_rollout
    from prosim.sim.prompt_changes import applied_prompts

    r = env.rollout()
    prompts = applied_prompts(env.prompts[0], env.state.prompt_events, 0, env.scene.dt)
    ids = [str(a) for a in r.agent_ids[0]]
    keep = [j for j, a in enumerate(ids) if a]
    report = score_rollout(
        env.scene,
        prompts,
        r.position[0, 0][keep],
        r.heading[0, 0][keep],
        r.valid[0, 0][keep],
        agent_ids=[ids[j] for j in keep],
    )
    triggered = {a.agent for t in env.prompts[0].triggers for a in t.agents}
    return [s for s in report.scores if set(s.agents) & triggered]


def evaluate_scenarios(
    paths: Sequence[str | Path],
    policy: Any,
    config: ScenarioBenchConfig = ScenarioBenchConfig(),
    name: str = "",
) -> dict[str, Any]:
    """Run ``config.seeds`` episodes of each scenario file with ``policy`` (a rollout policy object).

    Returns:
        ``{"model", "seeds", "scenarios": [{"name", "path", "scene", "fired", "all_passed", "prompts":
        [{"kind", "tag", "agents", "n", "pass_rate", "mean_value"}], "episodes": [{"seed", "fired":
        [[trigger, step]], "scores": [{"kind", "tag", "agents", "passed", "value"}]}]}]}``; ``fired`` and
        ``all_passed`` are shares of the episodes.
    Raises :class:`prosim.errors.PromptValidationError` naming the file for a scenario that is not valid
    (no scene, an unknown agent, a bad trigger).
    """
    from prosim.env import EnvConfig, ProsimAVEnv
    from prosim.env.av_env import ActionMode

    if not paths:
        raise ConfigError("no scenario files given", field="--scenarios")
    env_cfg = EnvConfig(
        action=ActionMode.POSE,
        max_pose_delta=config.max_pose_delta,
        episode_steps=config.episode_steps,
        device=config.device,
    )
    out = []
    for path in paths:
        path = Path(path)
        env = ProsimAVEnv.from_scenario(path, env_cfg, policy=policy)
        triggers = [t.name for t in env.prompts[0].triggers]
        if not triggers:
            raise ConfigError("the scenario has no triggers", path=path, field="triggers")
        episodes = []
        for seed in range(config.seeds):
            info = run_episode(env, seed, config.episode_steps)
            fired = [[str(e["name"]), int(e["step"])] for e in info["prompt_events"]]
            scores = [
                {
                    "kind": s.kind.value,
                    "tag": s.tag,
                    "agents": list(s.agents),
                    "passed": bool(s.passed),
                    "value": float(s.value),
                }
                for s in triggered_scores(env)
            ]
            episodes.append({"seed": seed, "fired": fired, "scores": scores})
        out.append(_summary(path, env.prompts[0].scene, triggers, episodes))
        log.info(
            "scenario %s: all triggers fired in %.0f %% of %d episodes, every triggered prompt passed "
            "in %.0f %%",
            path.stem,
            100 * out[-1]["fired"],
            config.seeds,
            100 * out[-1]["all_passed"],
        )
    return {"model": name, "seeds": config.seeds, "scenarios": out}


def _summary(
    path: Path, scene: str | None, triggers: list[str], episodes: list[dict[str, Any]]
) -> dict[str, Any]:
    n = len(episodes)
    fired = sum(sorted(t for t, _ in e["fired"]) == sorted(triggers) for e in episodes) / n
    all_passed = sum(bool(e["scores"]) and all(s["passed"] for s in e["scores"]) for e in episodes) / n
    groups: dict[tuple[str, str | None, tuple[str, ...]], list[dict[str, Any]]] = {}
    for e in episodes:
        for s in e["scores"]:
            groups.setdefault((s["kind"], s["tag"], tuple(s["agents"])), []).append(s)
    prompts = [
        {
            "kind": kind,
            "tag": tag,
            "agents": list(agents),
            "n": len(ss),
            "pass_rate": sum(s["passed"] for s in ss) / len(ss),
            "mean_value": float(np.mean([s["value"] for s in ss])),
        }
        for (kind, tag, agents), ss in groups.items()
    ]
    return {
        "name": path.stem,
        "path": str(path),
        "scene": scene,
        "fired": fired,
        "all_passed": all_passed,
        "prompts": prompts,
        "episodes": episodes,
    }


def scenarios_markdown(report: dict[str, Any]) -> str:
    """Markdown tables of :func:`evaluate_scenarios`' result."""
    lines = [
        f"### Triggered scenarios ({report['model'] or 'policy'}, {report['seeds']} episodes each, log-replay ego)",
        "",
        "| scenario | triggers fired | every triggered prompt passed | prompt: pass rate (mean value) |",
        "|---|---:|---:|---|",
    ]
    for sc in report["scenarios"]:
        cells = "; ".join(
            f"{p['kind']}{' ' + p['tag'] if p['tag'] else ''} {'/'.join(p['agents'])}: "
            f"{100 * p['pass_rate']:.0f} % ({p['mean_value']:.2f}{' m' if p['kind'] == 'goal' else ''})"
            for p in sc["prompts"]
        )
        lines.append(
            f"| {sc['name']} | {100 * sc['fired']:.0f} % | {100 * sc['all_passed']:.0f} % | {cells} |"
        )
    return "\n".join(lines) + "\n"
