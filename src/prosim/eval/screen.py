"""Scenes of any size in an evaluation: screening before any rollout, and the Simulator that keeps every agent.

One bad or oversized scene never aborts a multi-scene evaluation. :func:`screened_dataset` opens every source of
``--data`` and loads every selected scene once, before any policy runs:

* a source that cannot be opened (e.g. a corrupt TFRecord) is skipped as a whole;
* a scene that cannot be read (truncated JSON, missing fields) is skipped;
* a scene with more agents to simulate than ``max_sim_agents`` (the optional memory guard of
  :class:`prosim.batch.BatchConfig`) is skipped.

Each skip is one logged warning naming the scene (or source) and why, and a :class:`SkippedScene` that the
summary counts in its notes (:func:`skip_notes`). The remaining scenes keep their order; nothing about them
changes (seeds and prompts derive from the scenario id and the seed). A held-out split (``--held-out``) needs
the size of every source, so a source that cannot be opened is an error there rather than a skip.

:func:`eval_simulator` builds the evaluation's :class:`~prosim.sim.Simulator`: its collate config keeps every
agent valid at the current step, however many a scene has (``BatchConfig.agent_cap`` = ``CONTEXT``), so the
batch, the text module's ``<A_i>`` references and the Generator / Policy scale with the scene.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from prosim.errors import ConfigError, ProsimError
from prosim.scene import Scene

log = logging.getLogger(__name__)

#: errors that make one scene (or source) unusable; anything else is a bug and propagates
_SKIPPABLE = (ProsimError, OSError)


@dataclass(frozen=True)
class SkippedScene:
    """A scene (or a whole source) left out of an evaluation.

    Attributes:
        name: the scenario id, or ``<source>#<index>`` when the scene could not be read, or the source path.
        reason: the one-line error.
    """

    name: str
    reason: str

    def to_dict(self) -> dict[str, str]:
        return {"scene": self.name, "reason": self.reason}


class ScreenedScenes(Sequence[Scene]):
    """The scenes of ``base`` at positions ``keep``, in order (lazy: loads go through ``base``)."""

    def __init__(self, base: Sequence[Scene], keep: Sequence[int]) -> None:
        self._base = base
        self._keep = list(keep)

    def __len__(self) -> int:
        return len(self._keep)

    def __getitem__(self, index: Any) -> Any:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        return self._base[self._keep[index]]


def _skip(skipped: list[SkippedScene], name: str, reason: str, kind: str = "scene") -> None:
    log.warning("skipping %s %s: %s", kind, name, reason)
    skipped.append(SkippedScene(name, reason))


def _entry_name(scenes: Sequence[Scene], index: int) -> str:
    location = getattr(scenes, "location", None)  # SceneList: "<source>#<index in the source>"
    return str(location(index)) if callable(location) else f"scene{index}"


def screen_scenes(
    scenes: Sequence[Scene], max_sim_agents: int | None = None
) -> tuple[ScreenedScenes, list[SkippedScene]]:
    """Load every scene of ``scenes`` once; keep those that read and fit ``max_sim_agents``.

    Args:
        scenes: e.g. the :class:`~prosim.eval.scenes.SceneList` of :func:`~prosim.eval.scenes.load_scenes`.
        max_sim_agents: the memory guard (agents to simulate per scene: SDC, tracks_to_predict and every agent
            valid at the current step); None = no limit.

    Returns:
        the kept scenes and one :class:`SkippedScene` per skipped one (each also logged as one warning).
    """
    from prosim.batch import BatchConfig, select_agents

    guard = None if max_sim_agents is None else BatchConfig(max_sim_agents=max_sim_agents)
    keep: list[int] = []
    skipped: list[SkippedScene] = []
    for i in range(len(scenes)):
        try:
            scene = scenes[i]
        except _SKIPPABLE as err:
            _skip(skipped, _entry_name(scenes, i), str(err))
            continue
        if guard is not None:
            try:
                select_agents(scene, guard)
            except ConfigError as err:
                _skip(skipped, scene.scenario_id or _entry_name(scenes, i), str(err))
                continue
        keep.append(i)
    return ScreenedScenes(scenes, keep), skipped


def open_sources(
    paths: Sequence[str | os.PathLike[str]], format: str | None = None, strict: bool = False
) -> tuple[list[Path], list[SkippedScene]]:
    """The sources of ``paths`` (see :func:`prosim.io.registry.expand_sources`) that open.

    A source whose reader cannot open it is skipped (logged, returned), or with ``strict`` raised.
    """
    from prosim.io.registry import expand_sources, open_source

    good: list[Path] = []
    skipped: list[SkippedScene] = []
    for p, fmt in expand_sources(paths, format):
        try:
            open_source(p, fmt)
        except _SKIPPABLE as err:
            if strict:
                raise
            _skip(skipped, str(p), str(err), kind="source")
            continue
        good.append(p)
    return good, skipped


def screened_dataset(
    paths: Sequence[str | os.PathLike[str]],
    max_scenes: int | None = None,
    format: str | None = None,
    held_out: int | None = None,
    cache_size: int = 16,
    max_sim_agents: int | None = None,
) -> tuple[ScreenedScenes, list[SkippedScene]]:
    """:func:`~prosim.eval.scenes.load_scenes` that skips unreadable sources and scenes (see the module doc).

    ``max_scenes`` and ``held_out`` select positions before screening (so the held-out split is the one
    ``prosim train`` uses); skipped scenes then leave the selection. Raises :class:`ProsimError` when no
    scene is left.
    """
    from prosim.eval.scenes import load_scenes

    if not paths:
        raise ConfigError("no dataset given", field="--data")
    good, skipped = open_sources(paths, format, strict=held_out is not None)
    if not good:
        raise ProsimError(
            "no source of the dataset could be opened: " + "; ".join(s.reason for s in skipped),
            field="--data",
        )
    scenes, bad = screen_scenes(
        load_scenes(good, max_scenes, format, held_out=held_out, cache_size=cache_size), max_sim_agents
    )
    skipped += bad
    if not len(scenes):
        raise ProsimError(
            f"every scene of the dataset was skipped ({len(skipped)}): "
            + "; ".join(f"{s.name}: {s.reason}" for s in skipped[:3]),
            field="--data",
        )
    return scenes, skipped


def skip_notes(skipped: Sequence[SkippedScene]) -> list[str]:
    """The summary's note about skipped scenes (empty when none was skipped)."""
    if not skipped:
        return []
    return [
        f"skipped {len(skipped)} scene(s) or source(s) that could not be evaluated: "
        + "; ".join(f"{s.name} ({s.reason})" for s in skipped)
    ]


def eval_simulator(
    policy: Any,
    device: str = "cpu",
    max_agents: int = 128,
    max_sim_agents: int | None = None,
    temperature: float | None = None,
    max_actions: int | None = None,
    collision_guard: bool | None = None,
    road_guard: bool | None = None,
    forward_only: bool | None = None,
) -> Any:
    """The evaluation's Simulator: every agent valid at the current step is simulated.

    Args:
        policy: a :class:`~prosim.sim.RolloutPolicy`.
        device: torch device of the rollouts.
        max_agents: slots for log-context agents (agents valid only at other steps); never caps the agents
            to simulate.
        max_sim_agents: the memory guard (None = no limit); a scene over it raises
            :class:`~prosim.errors.ConfigError` at collation (screening skips such scenes first).
        temperature: the policy's sampling temperature (None = its default), see ``SimConfig.temperature``.
        max_actions: action-tag slots per agent, at least the batch default (None = the default): the
            labeler can give an agent more tags than the default holds.
        collision_guard: the policy's collision guard on / off (None = its own setting), see
            ``SimConfig.collision_guard``. road_guard, forward_only: likewise (``SimConfig.road_guard``,
            ``SimConfig.forward_only``).
    """
    from prosim.batch import AgentCap, BatchConfig
    from prosim.sim import SimConfig, Simulator

    batch = BatchConfig(max_agents=max_agents, agent_cap=AgentCap.CONTEXT, max_sim_agents=max_sim_agents)
    if max_actions is not None and max_actions > batch.max_actions:
        batch = dataclasses.replace(batch, max_actions=int(max_actions))
    return Simulator(
        policy,
        SimConfig(
            device=device,
            batch=batch,
            temperature=temperature,
            collision_guard=collision_guard,
            road_guard=road_guard,
            forward_only=forward_only,
        ),
    )
