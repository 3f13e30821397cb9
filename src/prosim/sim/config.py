"""Configuration and enums of the closed-loop rollout engine."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from enum import Enum, IntEnum

from prosim.batch import BatchConfig, TimeWindow
from prosim.config import check_ints
from prosim.errors import ConfigError


class Controller(IntEnum):
    """Who drives an agent during a rollout (stored per agent slot in :class:`~prosim.sim.Rollout`).

    POLICY: the rollout policy (the ProSim model or a baseline), re-planned every ``replan_every`` steps.
    LOG: log replay (the scene's ground-truth future; see :class:`LogGap` for gaps in the log).
    EXTERNAL: an external callback / the caller of :meth:`Simulator.step` (e.g. the AV under test),
    every step.
    """

    POLICY = 0
    LOG = 1
    EXTERNAL = 2

    @classmethod
    def parse(cls, value: Controller | str | int) -> Controller:
        if isinstance(value, Controller):
            return value
        if isinstance(value, str):
            try:
                return cls[value.strip().upper()]
            except KeyError:
                raise ConfigError(
                    f"unknown controller {value!r}; expected one of {[c.name.lower() for c in cls]}",
                    field="controllers",
                ) from None
        try:
            return cls(int(value))
        except ValueError:
            raise ConfigError(f"unknown controller {value!r}", field="controllers") from None


class LogGap(str, Enum):
    """What log replay does at future steps where the log has no observation.

    INVALID (default): the step is invalid in the rollout (``valid`` False, arrays hold zeros), so the
        agent is absent at that step exactly as in the log; internally the last logged pose is held
        so the other agents' observations do not jump. This is the rule that makes log replay score
        exactly like the log in realism metrics (no ghost obstacles).
    HOLD: the agent holds its last logged pose and stays valid (a stationary obstacle). Waymo's own
        converter instead copies the invalid states (x = y = 0) as valid; prosim does not do that.
    """

    INVALID = "invalid"
    HOLD = "hold"


#: the policy rules a :class:`SimConfig` can turn on or off (None = the policy's own setting), each handed to
#: the policy's ``prepare`` under its own name
POLICY_RULES: tuple[str, ...] = ("collision_guard", "road_guard", "forward_only")


@dataclass(frozen=True)
class SimConfig:
    """Settings of :class:`prosim.sim.Simulator`.

    Attributes:
        future_steps: ``T``, steps simulated after the current step (80 = 8 s at 10 Hz).
        replan_every: ``k``, steps between policy re-plans (paper: 10). Log-replayed and external agents
            are updated every step.
        dt: seconds per step; every scene must have this ``dt``.
        history_steps: observed steps up to and including the current step given to the policy
            (11 = 1.1 s).
        device: torch device of the rollout (``"cpu"``, ``"cuda"``, ``"cuda:1"``). The policy must
            already live there.
        log_gap: :class:`LogGap` rule for log-replayed agents at unobserved log steps.
        batch: how scenes are collated (:class:`prosim.batch.BatchConfig`: agent and map limits); its
            ``history_steps``, ``future_steps`` and ``replan_every`` are replaced by the fields above.
        temperature: sampling temperature handed to the policy's ``prepare`` (None = the policy's own
            default; 0 = its most likely rollout, deterministic). Policies without a temperature ignore it.
        collision_guard: turn the policy's collision guard on or off (``ModelConfig.collision_guard``,
            :mod:`prosim.model.guard`; None = the policy's own setting, which for the shipped model is on).
            Handed to the policy's ``prepare``; policies without a guard ignore it.
        road_guard: turn the policy's road guard on or off (``ModelConfig.road_guard``,
            :mod:`prosim.model.road_guard`; None = the policy's own setting). Handed to ``prepare`` like
            ``collision_guard``.
        forward_only: keep the policy's vehicles from starting to reverse, or let them
            (``ModelConfig.forward_only``; None = the policy's own setting, which for the shipped model is
            on). Handed to ``prepare`` like ``collision_guard``.
    """

    future_steps: int = 80
    replan_every: int = 10
    dt: float = 0.1
    history_steps: int = 11
    device: str = "cpu"
    log_gap: LogGap = LogGap.INVALID
    batch: BatchConfig = field(default_factory=BatchConfig)
    temperature: float | None = None
    collision_guard: bool | None = None
    road_guard: bool | None = None
    forward_only: bool | None = None

    def __post_init__(self) -> None:
        for name in POLICY_RULES:
            value = getattr(self, name)
            if value is not None and not isinstance(value, bool):
                raise ConfigError(f"expected None, true or false, got {value!r}", field=f"SimConfig.{name}")
        check_ints(self, ("future_steps", "replan_every", "history_steps"))
        if self.temperature is not None and not (
            isinstance(self.temperature, (int, float)) and 0 <= float(self.temperature) < float("inf")
        ):
            raise ConfigError(
                f"expected None or a temperature >= 0, got {self.temperature!r}",
                field="SimConfig.temperature",
            )
        if not (isinstance(self.dt, (int, float)) and 0 < float(self.dt) < float("inf")):
            raise ConfigError(f"expected a positive number of seconds, got {self.dt!r}", field="SimConfig.dt")
        try:
            object.__setattr__(self, "log_gap", LogGap(self.log_gap))
        except ValueError:
            raise ConfigError(
                f"unknown log gap rule {self.log_gap!r}; expected one of {[g.value for g in LogGap]}",
                field="SimConfig.log_gap",
            ) from None

    @property
    def window(self) -> TimeWindow:
        """This config's :class:`prosim.batch.TimeWindow` (checked against the policy's by the Simulator)."""
        return TimeWindow(self.history_steps, self.future_steps, self.dt, self.replan_every)

    def batch_config(self) -> BatchConfig:
        """The collate config with this config's history and future lengths and re-plan interval."""
        return dataclasses.replace(
            self.batch,
            history_steps=self.history_steps,
            future_steps=self.future_steps,
            replan_every=self.replan_every,
        )
