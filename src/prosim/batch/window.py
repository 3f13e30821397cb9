"""The time window: one frozen value for history length, future length, step and re-plan interval.

A :class:`TimeWindow` is carried by every :class:`prosim.batch.SceneBatch` (``batch.window``, set by
:func:`prosim.batch.collate`) and is the ``window`` of :class:`prosim.model.ModelConfig`,
:class:`prosim.sim.SimConfig` and :class:`prosim.batch.BatchConfig`. Where a batch or a simulator meets a
policy, :meth:`TimeWindow.check_against` compares them and raises a :class:`ConfigError` naming both values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from prosim.config import check_ints
from prosim.errors import ConfigError


@dataclass(frozen=True)
class TimeWindow:
    """Steps of a scene window at a fixed rate.

    Attributes:
        history_steps: ``H``, observed steps up to and including the current step (11 = 1.1 s at 10 Hz);
            window step ``H - 1`` is "now".
        future_steps: ``F``, steps after the current step (80 = 8 s). The window has ``H + F`` steps.
        dt: seconds per step.
        replan_every: ``k``, steps between policy re-plans (a policy's own ``k`` is the length of each plan).
    """

    history_steps: int = 11
    future_steps: int = 80
    dt: float = 0.1
    replan_every: int = 10

    def __post_init__(self) -> None:
        check_ints(self, ("history_steps", "replan_every"))
        check_ints(self, ("future_steps",), minimum=0)
        if (
            isinstance(self.dt, bool)
            or not isinstance(self.dt, (int, float))
            or not (0 < float(self.dt) < math.inf)
        ):
            raise ConfigError(
                f"expected a positive number of seconds, got {self.dt!r}", field="TimeWindow.dt"
            )

    @property
    def num_steps(self) -> int:
        """``H + F``."""
        return self.history_steps + self.future_steps

    @property
    def current(self) -> int:
        """Window index of the current step, ``H - 1``."""
        return self.history_steps - 1

    def check_against(
        self,
        policy: TimeWindow,
        what: str,
        policy_what: str = "the policy",
        *,
        future: bool = False,
        replan: bool = False,
    ) -> None:
        """Raise :class:`ConfigError` naming both values unless ``self`` (a batch's or a simulator's window,
        described by ``what``) fits ``policy`` (``policy_what``).

        Always: the same ``history_steps`` (else the policy would read a future step as "now", or miss
        history) and the same ``dt``. ``future``: also the same ``future_steps`` (training compares the
        rollout with the batch's future). ``replan``: re-planning at most every ``policy.replan_every``
        steps (each plan covers that many steps).
        """
        if self.history_steps != policy.history_steps:
            raise ConfigError(
                f"{what} has history_steps {self.history_steps} but {policy_what} has "
                f"{policy.history_steps}; they must be equal",
                field="history_steps",
            )
        if abs(float(self.dt) - float(policy.dt)) > 1e-9:
            raise ConfigError(
                f"{what} has dt {self.dt} s but {policy_what} has {policy.dt} s; they must be equal",
                field="dt",
            )
        if future and self.future_steps != policy.future_steps:
            raise ConfigError(
                f"{what} has future_steps {self.future_steps} but {policy_what} has "
                f"{policy.future_steps}; they must be equal",
                field="future_steps",
            )
        if replan and self.replan_every > policy.replan_every:
            raise ConfigError(
                f"{what} re-plans every {self.replan_every} steps but {policy_what} plans only "
                f"{policy.replan_every} steps at a time",
                field="replan_every",
            )


__all__ = ["TimeWindow"]
