"""Machinery shared by the evaluation passes: the Simulator they roll out with, scene chunks, rollout
throughput, the progress bar and the per-policy result (:class:`PolicyEvaluation`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from prosim.errors import ConfigError
from prosim.eval.config import EvalConfig
from prosim.eval.realism import sim_agent_indices
from prosim.eval.scenes import scene_name
from prosim.scene import Scene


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


def _agent_token_limit(policy: Any) -> int | None:
    """Agent slots a policy can take at most (a text module's agent tokens), None = unlimited."""
    text = getattr(getattr(policy, "generator", None), "text", None)
    limit = getattr(getattr(text, "config", None), "max_agents", None)
    return int(limit) if limit is not None else None


def _required_agents(scene: Scene) -> int:
    """Slots collation must keep: the SDC, ``tracks_to_predict`` and every agent valid at the current step."""
    need = {int(i) for i in sim_agent_indices(scene)} | {int(scene.sdc_index)}
    need |= {int(i) for i in scene.tracks_to_predict}
    return len(need)


def make_simulator(policy: Any, scenes: Sequence[Scene], config: EvalConfig, temperature: float | None = None) -> Any:
    """A Simulator whose agent cap keeps every simulated agent (with :func:`listed_prompts` naming them).

    The cap is ``config.max_agents`` (or the policy's agent-token limit, if lower), raised to the number of
    required agents of the largest scene; a scene needing more than the policy's limit is a ConfigError.
    """
    from prosim.batch import BatchConfig
    from prosim.sim import SimConfig, Simulator

    limit = _agent_token_limit(policy)
    base = config.max_agents if limit is None else min(config.max_agents, limit)
    need = 0
    for i, s in enumerate(scenes):
        n = _required_agents(s)
        if limit is not None and n > limit:
            raise ConfigError(f"scene {scene_name(s, i)} has {n} agents to simulate (valid at the current step, "
                              f"SDC, tracks_to_predict) but the model's text module has {limit} agent tokens",
                              field="max_agents")
        need = max(need, n)
    cap = max(base, need)
    return Simulator(policy, SimConfig(device=config.device, batch=BatchConfig(max_agents=cap), temperature=temperature))


def chunks(n: int, size: int) -> Iterator[range]:
    for start in range(0, n, size):
        yield range(start, min(n, start + size))


class Progress:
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

