"""Non-learned rollout policies: log replay (the oracle) and constant velocity.

The rule-based reactive agent (IDM along lanes, with yielding) is :class:`prosim.sim.idm.IDM`.
All of them implement :class:`prosim.sim.RolloutPolicy` and run through the same
:class:`~prosim.sim.Simulator` as the ProSim model.
"""

from __future__ import annotations

import torch
from torch import Tensor

from prosim.batch import SceneBatch
from prosim.sim.config import Controller, LogGap
from prosim.sim.state import SimState


class LogReplay:
    """The oracle: every agent replays its logged future exactly.

    By default every agent gets the LOG controller, so the Simulator copies the logged pose at every
    step. At a log gap (no observation at that future step) it applies ``SimConfig.log_gap``
    (:class:`~prosim.sim.LogGap`; default INVALID: the step is invalid in the rollout, i.e. the agent is
    absent exactly as in the log; HOLD keeps it valid at its last logged pose). Future steps past the
    end of the log are gaps. Agents invalid at the current step are not simulated.

    Other controllers may be assigned to some agents (e.g. EXTERNAL for the ego); the log-replayed
    agents do not react to them (log replay is open loop). Assigning POLICY to an agent makes it
    replay the log through :meth:`plan` (same poses, re-planned every k steps).
    """

    default_controller = Controller.LOG
    requires_scenes = False

    def __init__(self, log_gap: LogGap | str | None = None) -> None:
        #: gap rule for agents planned through :meth:`plan` (None: the Simulator's ``log_gap``)
        self.log_gap = None if log_gap is None else LogGap(log_gap)

    def prepare(self, batch: SceneBatch, num_rollouts: int, generator: torch.Generator) -> None:
        return None

    def plan(self, ctx: None, state: SimState) -> tuple[Tensor, Tensor]:
        """The next ``k`` logged poses ``[B*M, A, k, 3]`` with their validity ``[B*M, A, k]``."""
        hold = state.log_gap_hold if self.log_gap is None else self.log_gap is LogGap.HOLD
        return state.log_chunk(state.step, state.replan_every, hold=hold)


class ConstantVelocity:
    """Every agent keeps the velocity vector and heading it has at the current step (open loop).

    ``p(t) = p_now + v_now * t``, heading held (the WOSAC "constant velocity" baseline). ``v_now`` is
    the logged velocity at the current step (``SceneBatch.agent_vel``). Agents not valid at the
    current step are not simulated.
    """

    default_controller = Controller.POLICY
    requires_scenes = False

    def prepare(self, batch: SceneBatch, num_rollouts: int, generator: torch.Generator) -> None:
        return None

    def plan(self, ctx: None, state: SimState) -> Tensor:
        """``[B*M, A, k, 3]``: the current pose extrapolated with the current-step velocity."""
        k = state.replan_every
        h = state.history_steps
        now = state.current_pose()
        vel = state.velocity[:, :, h - 1]  # [R, A, 2]
        steps = torch.arange(1, k + 1, device=now.device, dtype=now.dtype) * state.dt  # [k]
        xy = now[:, :, None, :2] + vel[:, :, None, :] * steps[None, None, :, None]
        head = now[:, :, None, 2].expand(-1, -1, k)
        return torch.cat([xy, head[..., None]], -1)
