"""The simulation state shared by the :class:`~prosim.sim.Simulator` and the rollout policies."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from prosim.batch import SceneBatch
from prosim.scene import Scene
from prosim.sim.config import Controller


@dataclass(eq=False)
class SimState:
    """A closed-loop rollout in progress: rows ``r = b * M + m`` (scene ``b``, rollout ``m``), scene frame.

        ``H`` = ``history_steps``; window step ``H - 1`` is the scene's current step; ``step`` future steps
        have been simulated so far. The trajectories (:attr:`position`, :attr:`heading`, :attr:`valid`,
    :attr:`velocity`) cover the history and the steps simulated so far; the Simulator appends one step per
    :meth:`Simulator.step` (or a whole plan chunk at a time in :meth:`Simulator.run`).

        Attributes:
            batch: the collated :class:`~prosim.batch.SceneBatch` (on the simulation device).
            scenes: the ``B`` source scenes (None when the rollout started from a batch alone).
            num_rollouts: ``M``.
            history_steps: ``H``.
            future_steps: ``T`` to simulate.
            replan_every: ``k``; a plan must cover at least the next ``k`` steps.
            dt: seconds per step.
            step: future steps simulated so far (0 ... T).
            controller: ``[B*M, A]`` int64 :class:`~prosim.sim.Controller` values.
            alive: ``[B*M, A]`` bool: agents that are simulated = real slots valid at the current step.
                Other slots are invalid at every future step, whatever their controller.
            log_pose: ``[B*M, A, H + T, 3]`` logged (x, y, heading), forward-filled over log gaps from the
                current step on (so a held pose is available at every step for alive agents).
            log_valid: ``[B*M, A, H + T]`` bool, the log's own validity.
            ctx: the policy context returned by ``policy.prepare``.
            generator: the torch generator of this rollout (seeded with ``seed``).
            any_log / any_external: whether any slot has the LOG / EXTERNAL controller.
            log_gap_hold: ``SimConfig.log_gap`` is HOLD (log gaps stay valid at the held pose).
            differentiable: keep the autograd graph through every step (steps are kept as a list and
                concatenated on access instead of written into preallocated buffers).
            plan / plan_valid / plan_step: the current plan ``[B*M, A, k, 3]``, its validity ``[B*M, A, k]``
                and the step it was made at.
            prompt_changes: the prompts' schedule and triggers resolved to slots
                (:class:`prosim.sim.prompt_changes.PromptChanges`), or None.
            prompt_events: the prompt changes applied so far
                (:class:`prosim.sim.prompt_changes.PromptEvent`: step, row, source field, trigger name).
    """

    batch: SceneBatch
    scenes: list[Scene] | None
    num_rollouts: int
    history_steps: int
    future_steps: int
    replan_every: int
    dt: float
    controller: Tensor
    alive: Tensor
    log_pose: Tensor
    log_valid: Tensor
    ctx: Any
    generator: torch.Generator
    step: int = 0
    seed: int = 0
    differentiable: bool = False
    any_log: bool = False
    any_external: bool = False
    log_gap_hold: bool = False
    plan: Tensor | None = None
    plan_valid: Tensor | None = None
    plan_step: int = 0
    prompt_changes: Any = None
    prompt_events: list[Any] = field(default_factory=list)
    _buf: dict[str, Tensor] = field(default_factory=dict, repr=False)  # preallocated [R, A, H+T, ...]
    _lists: dict[str, list[Tensor]] | None = field(default=None, repr=False)  # autograd mode: chunks
    _cache: dict[str, Tensor] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        h, m, t = self.history_steps, self.num_rollouts, self.future_steps
        rep = (lambda x: x.repeat_interleave(m, 0)) if m > 1 else (lambda x: x)
        b = self.batch
        r, a = b.agent_pos.shape[0] * m, b.agent_pos.shape[1]
        pose = torch.zeros(r, a, h + t, 3, device=self.device, dtype=b.agent_pos.dtype)
        pose[:, :, :h, :2] = rep(b.agent_pos[:, :, :h])
        pose[:, :, :h, 2] = rep(b.agent_heading[:, :, :h])
        valid = torch.zeros(r, a, h + t, dtype=torch.bool, device=self.device)
        valid[:, :, :h] = rep(b.agent_valid[:, :, :h])
        vel = torch.zeros(r, a, h + t, 2, device=self.device, dtype=b.agent_vel.dtype)
        vel[:, :, :h] = rep(b.agent_vel[:, :, :h])
        self._buf = {"pose": pose, "valid": valid, "vel": vel}
        if self.differentiable:
            self._lists = {"pose": [], "valid": [], "vel": []}

    def append(self, pose: Tensor, valid: Tensor) -> None:
        """Record the next ``n`` steps: ``pose [B*M, A, n, 3]``, ``valid [B*M, A, n]`` (by the Simulator).

        Velocities are backward finite differences, 0 where either step is invalid."""
        n = pose.shape[2]
        prev_pose, prev_valid = self.current_pose(), self.current_valid()
        seq = torch.cat([prev_pose[:, :, None, :2], pose[..., :2]], 2)
        ok = torch.cat([prev_valid[:, :, None], valid], 2)
        ok = (ok[:, :, 1:] & ok[:, :, :-1]).unsqueeze(-1)
        vel = (seq[:, :, 1:] - seq[:, :, :-1]) * (ok.to(seq.dtype) / self.dt)
        if self._lists is None and pose.requires_grad:
            self._lists = {"pose": [], "valid": [], "vel": []}
        i = self.history_steps + self.step
        if self._lists is None:
            self._buf["pose"][:, :, i : i + n] = pose
            self._buf["valid"][:, :, i : i + n] = valid
            self._buf["vel"][:, :, i : i + n] = vel
        else:  # keep autograd history: no in-place writes into tensors the policy has read
            self._lists["pose"].append(pose)
            self._lists["valid"].append(valid)
            self._lists["vel"].append(vel)
            self._cache.clear()
        self.step += n

    # ------------------------------------------------------------------ sizes
    @property
    def num_scenes(self) -> int:
        return int(self.batch.agent_pos.shape[0])

    @property
    def num_rows(self) -> int:
        """``B * M``."""
        return self.num_scenes * self.num_rollouts

    @property
    def num_agents(self) -> int:
        return int(self.batch.agent_pos.shape[1])

    @property
    def device(self) -> torch.device:
        return self.batch.agent_pos.device

    @property
    def done(self) -> bool:
        return self.step >= self.future_steps

    # ------------------------------------------------------------------ trajectories
    def _series(self, key: str) -> Tensor:
        n = self.history_steps + self.step
        if self._lists is None:
            return self._buf[key][:, :, :n]
        if key not in self._cache:
            lists = self._lists[key]
            first = n - sum(x.shape[2] for x in lists)
            parts = [self._buf[key][:, :, :first]] + list(lists)
            self._cache[key] = torch.cat(parts, 2)
        return self._cache[key]

    @property
    def pose(self) -> Tensor:
        """``[B*M, A, H + step, 3]`` (x, y, heading): logged history, then simulated steps (last = now)."""
        return self._series("pose")

    @property
    def position(self) -> Tensor:
        """``[B*M, A, H + step, 2]`` metres, scene frame."""
        return self.pose[..., :2]

    @property
    def heading(self) -> Tensor:
        """``[B*M, A, H + step]`` radians."""
        return self.pose[..., 2]

    @property
    def valid(self) -> Tensor:
        """``[B*M, A, H + step]`` bool."""
        return self._series("valid")

    @property
    def velocity(self) -> Tensor:
        """``[B*M, A, H + step, 2]`` m/s: logged velocity over the history, backward finite differences
        ``(p[t] - p[t-1]) / dt`` over the simulated steps (0 where either step is invalid)."""
        return self._series("vel")

    @property
    def policy_controlled(self) -> Tensor:
        """``[B*M, A]`` bool: simulated agents the rollout policy drives (controller POLICY)."""
        return self.alive & (self.controller == int(Controller.POLICY))

    def current_pose(self) -> Tensor:
        """``[B*M, A, 3]`` the latest (x, y, heading)."""
        if self._lists is not None and self._lists["pose"]:
            return self._lists["pose"][-1][:, :, -1]
        return self._buf["pose"][:, :, self.history_steps + self.step - 1]

    def current_valid(self) -> Tensor:
        """``[B*M, A]`` bool, validity at the latest step."""
        if self._lists is not None and self._lists["valid"]:
            return self._lists["valid"][-1][:, :, -1]
        return self._buf["valid"][:, :, self.history_steps + self.step - 1]

    def current_velocity(self) -> Tensor:
        """``[B*M, A, 2]`` m/s at the latest step (logged at step 0, finite differences after)."""
        if self._lists is not None and self._lists["vel"]:
            return self._lists["vel"][-1][:, :, -1]
        return self._buf["vel"][:, :, self.history_steps + self.step - 1]

    def log_chunk(self, start: int, k: int, hold: bool) -> tuple[Tensor, Tensor]:
        """Logged poses ``[B*M, A, k, 3]`` and validity ``[B*M, A, k]`` for future steps
        ``start ... start + k - 1`` (gaps hold the last logged pose; ``hold`` marks them valid).
        Steps past the log window are gaps."""
        total = self.log_pose.shape[2]
        lo = min(self.history_steps + start, total - 1)
        hi = min(lo + k, total)
        pose, valid = self.log_pose[:, :, lo:hi], self.log_valid[:, :, lo:hi]
        if hi - lo < k:  # past the log window: hold the last pose, invalid
            pad = k - (hi - lo)
            pose = torch.cat([pose, pose[:, :, -1:].expand(-1, -1, pad, -1)], 2)
            valid = torch.cat([valid, torch.zeros_like(valid[:, :, :1]).expand(-1, -1, pad)], 2)
        if hold:
            valid = self.alive[..., None].expand_as(valid)
        return pose, valid & self.alive[..., None]
