"""Configuration of :func:`prosim.batch.collate`."""

from __future__ import annotations

from dataclasses import dataclass

from prosim.batch.window import TimeWindow
from prosim.config import check_ints
from prosim.errors import ConfigError


@dataclass(frozen=True)
class BatchConfig:
    """How scenes are cut into padded model tensors.

    Attributes:
        max_agents: ``A``, agents kept per scene (SDC, tracks_to_predict and prompted agents always,
            then the nearest to the SDC at ``current_index``).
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
            e.g. for ``torch.compile``); by default they are the largest counts in the batch.
    """

    max_agents: int = 128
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
        check_ints(self, ("max_agents", "history_steps", "replan_every", "segment_points", "max_segments",
                          "max_sketch_points", "max_actions"))
        check_ints(self, ("future_steps",), minimum=0)
        if self.segment_points < 2:
            raise ConfigError("expected at least 2 points per segment", field="BatchConfig.segment_points")
        if not (self.segment_spacing > 0 and self.segment_spacing < float("inf")):
            raise ConfigError(f"expected a positive number of metres, got {self.segment_spacing!r}",
                              field="BatchConfig.segment_spacing")

    def window(self, dt: float) -> TimeWindow:
        """The :class:`TimeWindow` of batches cut with this config from scenes of step ``dt`` seconds."""
        return TimeWindow(self.history_steps, self.future_steps, dt, self.replan_every)

    @property
    def num_steps(self) -> int:
        """``T`` = ``history_steps + future_steps``."""
        return self.history_steps + self.future_steps
