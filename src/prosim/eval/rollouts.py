"""Machinery shared by the evaluation passes: the Simulator they roll out with, scene chunks, rollout
throughput, the progress bar and the per-policy result (:class:`PolicyEvaluation`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from prosim.eval.config import EvalConfig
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
        rate = lambda n: n / s if s > 0 else float("nan")
        return {
            "seconds": s,
            "calls": self.calls,
            "scenes": self.scenes,
            "scene_rollouts": self.scene_rollouts,
            "agent_steps": self.agent_steps,
            "scenes_per_s": rate(self.scenes),
            "scene_rollouts_per_s": rate(self.scene_rollouts),
            "agent_steps_per_s": rate(self.agent_steps),
        }


def make_simulator(
    policy: Any,
    scenes: Sequence[Scene],
    config: EvalConfig,
    temperature: float | None = None,
    max_actions: int | None = None,
) -> Any:
    """A Simulator whose batches keep every simulated agent (see :func:`prosim.eval.screen.eval_simulator`);
    ``temperature`` is handed to the policy (None = its default); ``max_actions``: the most action tags one
    agent of these scenes' prompts has (None = the batch default)."""
    from prosim.eval.screen import eval_simulator

    return eval_simulator(
        policy,
        config.device,
        config.max_agents,
        config.max_sim_agents,
        temperature,
        max_actions,
        config.collision_guard,
        config.road_guard,
        config.forward_only,
    )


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
