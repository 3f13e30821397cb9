"""Configuration of :func:`prosim.batch.collate`."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from prosim.batch.window import TimeWindow
from prosim.config import check_ints
from prosim.errors import ConfigError


class AgentCap(str, Enum):
    """Which agents :attr:`BatchConfig.max_agents` may leave out of a batch.

    CONTEXT (default, simulation): never an agent to simulate. The SDC, ``tracks_to_predict``, every
        prompted agent and every agent valid at ``current_index`` are always kept, however many there
        are; ``max_agents`` caps only the log context (agents valid only at other steps of the window),
        which fills the slots left up to ``max_agents``. ``A`` grows with the scene.
    ALL (training subsampling): ``max_agents`` caps every slot; the agents are kept in the tier order
        of :func:`prosim.batch.build.select_agents` (SDC, tracks_to_predict and prompted, valid at the
        current step, others), nearest first, so agents valid at the current step can be left out. A
        scene whose SDC, tracks_to_predict and prompted agents alone exceed the cap raises.
    """

    CONTEXT = "context"
    ALL = "all"


@dataclass(frozen=True)
class BatchConfig:
    """How scenes are cut into padded model tensors.

    Attributes:
        max_agents: agent slots per scene; what it may leave out is :attr:`agent_cap`. With the default
            (:attr:`AgentCap.CONTEXT`) every agent to simulate is kept and only the log-context agents
            are capped; with :attr:`AgentCap.ALL` the nearest ``max_agents`` are kept.
        agent_cap: :class:`AgentCap`, which agents ``max_agents`` may drop.
        max_sim_agents: the most agents to simulate (SDC, tracks_to_predict, prompted and valid at
            ``current_index``) one scene may have; None (default) = no limit, the batch grows with the
            scene. A memory guard: a scene with more raises :class:`~prosim.errors.ConfigError` naming the
            scene and both numbers when it is collated, before the model runs. Never drops agents.
        history_steps: steps up to and including ``current_index`` (11 = 1.1 s at 10 Hz).
        future_steps: steps after ``current_index`` (80 = 8 s at 10 Hz). ``T = history + future``.
        replan_every: re-plan interval recorded in the batch's :class:`prosim.batch.TimeWindow` (the
            simulator sets it to its own; collation does not use it).
        segment_points: ``P``, points per map segment.
        segment_spacing: metres between consecutive resampled map points (the last point of a
            feature is kept exactly, so the final gap of a feature may be shorter).
        max_segments: ``S``, map segments kept per scene (nearest to the SDC).
        max_sketch_points: ``Ns``, route-sketch points per agent (longer sketches are resampled).
        max_actions: ``Na``, action tags per agent (extra tags raise an error).
        fixed_size: pad ``A`` to ``max_agents`` and ``S`` to ``max_segments`` exactly (static shapes,
            e.g. for ``torch.compile``); by default they are the largest counts in the batch. With
            :attr:`AgentCap.CONTEXT` a scene with more agents to simulate than ``max_agents`` raises
            :class:`~prosim.errors.ConfigError` (a static shape cannot grow).
    """

    max_agents: int = 128
    agent_cap: AgentCap = AgentCap.CONTEXT
    max_sim_agents: int | None = None
    history_steps: int = 11
    future_steps: int = 80
    replan_every: int = 10
    segment_points: int = 20
    segment_spacing: float = 1.0
    max_segments: int = 1536
    max_sketch_points: int = 16
    max_actions: int = 8
    fixed_size: bool = False

    def __post_init__(self) -> None:
        check_ints(
            self,
            (
                "max_agents",
                "history_steps",
                "replan_every",
                "segment_points",
                "max_segments",
                "max_sketch_points",
                "max_actions",
            ),
        )
        check_ints(self, ("future_steps",), minimum=0)
        if self.max_sim_agents is not None:
            check_ints(self, ("max_sim_agents",))
        try:
            object.__setattr__(self, "agent_cap", AgentCap(self.agent_cap))
        except ValueError:
            raise ConfigError(
                f"unknown agent cap {self.agent_cap!r}; expected one of {[c.value for c in AgentCap]}",
                field="BatchConfig.agent_cap",
            ) from None
        if self.segment_points < 2:
            raise ConfigError("expected at least 2 points per segment", field="BatchConfig.segment_points")
        if not (self.segment_spacing > 0 and self.segment_spacing < float("inf")):
            raise ConfigError(
                f"expected a positive number of metres, got {self.segment_spacing!r}",
                field="BatchConfig.segment_spacing",
            )

    def window(self, dt: float) -> TimeWindow:
        """The :class:`TimeWindow` of batches cut with this config from scenes of step ``dt`` seconds."""
        return TimeWindow(self.history_steps, self.future_steps, dt, self.replan_every)

    @property
    def num_steps(self) -> int:
        """``T`` = ``history_steps + future_steps``."""
        return self.history_steps + self.future_steps
