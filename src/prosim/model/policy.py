"""The Policy (paper Section 4.3): dynamic observation update and prompt-conditioned action prediction.

At every re-plan each agent's recent simulated history is re-encoded in its own current frame (the
agent-token encoder of the Encoder, weights shared), the policy token ``pi_i`` (plus an encoding of
the elapsed time) cross-attends to the K nearest of {map tokens F_m (reused, their keys/values
cached), fresh agent tokens F_a,t} with position-aware attention, and an MLP head predicts a
distribution over the next k per-step deltas (dx, dy, dheading) in the agent's frame, which are
accumulated into scene-frame states.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import torch
from torch import nn

from prosim.model.attention import PositionAwareBlock, RelPoseEncoder, relative_pose
from prosim.model.config import HeadKind, ModelConfig, MotionPrior, PlanNoise
from prosim.model.interaction_encoder import InteractionTensors, ReplanInteractionEncoder
from prosim.model.knn import knn_map_agents
from prosim.model.prompt_encoders import PromptTensors, ReplanPromptEncoder, fourier
from prosim.scene import frames
from prosim.scene.types import AgentType, SignalState


@dataclass
class PolicyState:
    """What the Policy observes at a re-plan (rows ``b*M + m``), scene frame.

    Attributes:
        position: ``[B*M, A, W, 2]`` metres, the last W simulated/logged steps (last = now).
        heading: ``[B*M, A, W]`` radians.
        valid: ``[B*M, A, W]`` bool.
        velocity: ``[B*M, A, W, 2]`` m/s, or None for finite differences of ``position``.
        step: future steps already simulated (0 at the first plan): an int for every row, or ``[B*M]``
            long per row (teacher-forced training batches several re-plan windows as rows).
    """

    position: torch.Tensor
    heading: torch.Tensor
    valid: torch.Tensor
    velocity: torch.Tensor | None = None
    step: int | torch.Tensor = 0


@dataclass
class PolicyOutput:
    """One Policy call.

    Attributes:
        trajectory: ``[B', A, k, 3]`` next k (x, y, heading) in the scene frame (non-driven agents hold
            their current pose).
        delta: ``[B', A, k, 3]`` sampled per-step deltas in the agent's frame at the re-plan.
        mean, log_std: ``[B', A, H, 3]`` (Gaussian) or ``[B', A, modes, H, 3]`` (mixture): per-step deltas
            over the whole plan horizon H (``ModelConfig.horizon``) in the agent's frame, the motion prior
            included.
        mode_logits: ``[B', A, modes]`` (mixture) or None; mode: ``[B', A]`` chosen mode or None.
        stop_logit: ``[B', A]`` logit that the agent stays where it is over the next ``replan_every`` steps
            (``ModelConfig.stop_gate``), or None.
        stop_eligible: ``[B', A]`` bool, driven agents slower than ``stop_speed`` (those the gate can hold),
            or None.
        plan: ``[B', A, P, 3]`` the first P (``plan_steps``) steps of the sampled plan as scene-frame
            (x, y, heading), of which ``trajectory`` is the first k; None unless asked for.
    """

    trajectory: torch.Tensor
    delta: torch.Tensor
    mean: torch.Tensor
    log_std: torch.Tensor
    mode_logits: torch.Tensor | None = None
    mode: torch.Tensor | None = None
    stop_logit: torch.Tensor | None = None
    stop_eligible: torch.Tensor | None = None
    plan: torch.Tensor | None = None


def select_mode(values: torch.Tensor, mode: torch.Tensor) -> torch.Tensor:
    """``values [B, A, M, H, C]`` of every mode -> ``[B, A, H, C]`` of mode ``mode [B, A]`` (long)."""
    sel = mode[..., None, None, None].expand(*mode.shape, 1, *values.shape[-2:])
    return torch.take_along_dim(values, sel, dim=2)[:, :, 0]


def finite_difference_velocity(position: torch.Tensor, dt: float) -> torch.Tensor:
    """``[..., W, 2]`` -> ``[..., W, 2]`` m/s (backward differences; the first step copies the second)."""
    if position.shape[-2] < 2:
        return torch.zeros_like(position)
    d = (position[..., 1:, :] - position[..., :-1, :]) / dt
    return torch.cat([d[..., :1, :], d], -2)


def bicycle_projection(
    p0: torch.Tensor,
    h0: torch.Tensor,
    traj: torch.Tensor,
    length: torch.Tensor,
    apply: torch.Tensor,
    max_steer: float,
    wheelbase_ratio: float,
) -> torch.Tensor:
    """Project planned states onto a kinematic bicycle model.

    Per step, the progress ``s`` along the current heading is kept and the heading change is clipped
    to ``|s| * tan(max_steer) / wheelbase``; the position moves ``s`` along the mid-step heading.

    Args:
        p0 ``[B, A, 2]``, h0 ``[B, A]``: start pose; traj ``[B, A, k, 3]`` planned (x, y, heading);
        length ``[B, A]`` metres; apply ``[B, A]`` bool (vehicles).
    Returns:
        ``[B, A, k, 3]``, equal to ``traj`` where ``apply`` is False.
    """
    wheelbase = (length * wheelbase_ratio).clamp_min(0.5)
    limit_per_m = torch.tan(torch.as_tensor(max_steer, dtype=traj.dtype)) / wheelbase
    p, h = p0, h0
    out = []
    for t in range(traj.shape[-2]):
        d = traj[..., t, :2] - p
        s = d[..., 0] * torch.cos(h) + d[..., 1] * torch.sin(h)
        lim = s.abs() * limit_per_m
        dh = torch.maximum(torch.minimum(frames.wrap(traj[..., t, 2] - h), lim), -lim)
        mid = h + 0.5 * dh
        p = p + torch.stack([s * torch.cos(mid), s * torch.sin(mid)], -1)
        h = h + dh
        out.append(torch.cat([p, h.unsqueeze(-1)], -1))
    proj = torch.stack(out, -2)
    return torch.where(apply[..., None, None], proj, traj)


def motion_heading(
    p0: torch.Tensor, xy: torch.Tensor, heading: torch.Tensor, apply: torch.Tensor, min_step: float
) -> torch.Tensor:
    """Headings along the planned motion: a vehicle points where it moves.

    At every step where an ``apply`` agent moves at least ``min_step`` metres, the heading becomes the
    direction of that step's displacement (flipped by pi when the plan's own heading points backwards,
    i.e. reversing); elsewhere the plan's heading is kept.

    Args:
        p0: ``[B, A, 2]`` start positions; xy ``[B, A, k, 2]`` planned positions; heading ``[B, A, k]``
            the plan's headings (radians); apply ``[B, A]`` bool; min_step: metres per step.
    Returns:
        ``[B, A, k]`` radians, scene frame.
    """
    step = xy - torch.cat([p0.unsqueeze(-2), xy[..., :-1, :]], -2)
    moving = (torch.linalg.vector_norm(step, dim=-1) >= min_step) & apply.unsqueeze(-1)
    safe = torch.where(moving.unsqueeze(-1), step, torch.ones_like(step))  # no atan2(0, 0) gradient
    along = torch.atan2(safe[..., 1], safe[..., 0])
    backwards = frames.wrap(along - heading).abs() > 0.5 * torch.pi
    along = frames.wrap(along + backwards.to(along.dtype) * torch.pi)
    return torch.where(moving, along, heading)


def hold_instead_of_reversing(plan: torch.Tensor, pose: torch.Tensor, apply: torch.Tensor) -> torch.Tensor:
    """The plans of the ``apply`` agents with every backward step replaced by standing still.

    A step whose displacement points backwards (a negative component along the heading it starts from)
    becomes zero, and the heading holds; the later steps keep their own displacements, so the plan goes
    on from where the agent stood. A car that overshoots a goal stops past it instead of reversing to it.

    Args:
        plan: ``[R, A, k, 3]`` planned (x, y, heading) of steps 1..k, scene frame.
        pose: ``[R, A, 3]`` current (x, y, heading). apply: ``[R, A]`` bool.
    Returns:
        ``[R, A, k, 3]``; the other agents' plans unchanged.
    """
    xy, head = plan[..., :2], plan[..., 2]
    full_xy = torch.cat([pose[:, :, None, :2], xy], 2)  # [R, A, k+1, 2], step 0 = now
    full_head = torch.cat([pose[:, :, None, 2], head], 2)
    step = full_xy[:, :, 1:] - full_xy[:, :, :-1]
    start = full_head[:, :, :-1]
    forward = step[..., 0] * torch.cos(start) + step[..., 1] * torch.sin(start)
    back = (forward < 0) & apply[:, :, None]  # [R, A, k]; no early return: plan does not sync with the host
    kept = torch.where(back[..., None], torch.zeros_like(step), step)
    new_xy = pose[:, :, None, :2] + torch.cumsum(kept, 2)
    # the heading of the last step that moved (0 = the current one) holds through each backward step
    steps = torch.arange(1, plan.shape[2] + 1, device=plan.device).expand_as(back)
    last_moved = torch.cummax(torch.where(back, torch.zeros_like(steps), steps), 2).values
    new_head = torch.take_along_dim(full_head, last_moved, dim=2)
    # only the plans with a backward step are rebuilt (a rebuilt plan differs from its own in the last bit)
    changed = back.any(-1)[:, :, None, None]
    return torch.where(changed, torch.cat([new_xy, new_head.unsqueeze(-1)], -1), plan)


class Policy(nn.Module):
    """Cross-attention layers + stochastic head. The agent-token encoder is passed in (shared)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.hidden_dim
        self.cfg = cfg
        self.pe = RelPoseEncoder(cfg.pe_dim, cfg.pe_frequencies, cfg.pe_scale)
        self.time_mlp = nn.Sequential(nn.Linear(9, d), nn.ReLU(), nn.Linear(d, d))
        self.replan_prompts = ReplanPromptEncoder(cfg) if cfg.replan_prompts else None
        self.replan_interactions = ReplanInteractionEncoder(cfg) if cfg.replan_interactions else None
        self.layers = nn.ModuleList(
            PositionAwareBlock(d, cfg.heads, cfg.ffn_mult, cross=True, pe_dim=cfg.pe_dim)
            for _ in range(cfg.policy_layers)
        )
        k = cfg.horizon
        self.modes = cfg.mixture_modes if cfg.head is HeadKind.MIXTURE else 1
        out = self.modes * k * 6 + (self.modes if cfg.head is HeadKind.MIXTURE else 0)
        self.head = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, 2 * d), nn.ReLU(), nn.Linear(2 * d, out))
        with torch.no_grad():  # start near "stand still" with small spread
            last = cast(nn.Linear, self.head[-1])
            last.weight.mul_(0.1)
            last.bias.zero_()
        self.stop_head = (
            nn.Sequential(nn.LayerNorm(d), nn.Linear(d, d), nn.ReLU(), nn.Linear(d, 1))
            if cfg.stop_gate
            else None
        )
        # [layers, signal states, 2D]: added to a lane token's cached keys/values by its signal state now
        self.signal_kv = (
            nn.Parameter(torch.zeros(cfg.policy_layers, len(SignalState), 2 * d))
            if cfg.signal_input
            else None
        )

    def map_kv(self, map_feat: torch.Tensor) -> list[torch.Tensor]:
        """Per-layer keys/values of the (static) map tokens, computed once per rollout."""
        return [cast(PositionAwareBlock, layer).kv(map_feat) for layer in self.layers]

    def signal_map_kv(self, map_kv: list[torch.Tensor], signal: torch.Tensor) -> list[torch.Tensor]:
        """``map_kv`` (``[B', S, 2D]`` per layer) plus each lane token's embedding of its signal state now
        (``signal [B', S]`` int, :class:`prosim.scene.SignalState`); needs ``ModelConfig.signal_input``."""
        assert self.signal_kv is not None
        sig = signal.long().clamp(0, self.signal_kv.shape[1] - 1)
        return [kv + self.signal_kv[i][sig] for i, kv in enumerate(map_kv)]

    def forward(
        self,
        pi: torch.Tensor,
        step: int | torch.Tensor,
        pos: torch.Tensor,
        heading: torch.Tensor,
        velocity: torch.Tensor,
        driven: torch.Tensor,
        agent_feat: torch.Tensor,
        agent_pos: torch.Tensor,
        agent_heading: torch.Tensor,
        agent_ok: torch.Tensor,
        map_pos: torch.Tensor,
        map_heading: torch.Tensor,
        map_mask: torch.Tensor,
        map_kv: list[torch.Tensor],
        agent_type: torch.Tensor,
        agent_length: torch.Tensor,
        temperature: float,
        generator: torch.Generator | None,
        prompts: PromptTensors | None = None,
        plan_steps: int | None = None,
        interactions: InteractionTensors | None = None,
    ) -> PolicyOutput:
        """One re-plan for all agents of all rows at once.

        Args:
            pi: ``[B', A, D]`` policy tokens. step: future steps simulated so far (int, or ``[B']`` per row).
            pos ``[B', A, 2]``, heading ``[B', A]``: current poses (queries; non-driven agents hold them).
            velocity: ``[B', A, 2]`` m/s, current velocities (scene frame), for the motion prior.
            driven: ``[B', A]`` agents the model drives. agent_feat ``[B', A, D]``, agent_pos
                ``[B', A, 2]``, agent_heading ``[B', A]``, agent_ok ``[B', A]``: the re-encoded agent
                tokens F_a,t and their poses (last valid step; equal to ``pos`` for driven agents).
            map_pos/map_heading/map_mask: ``[B', S, ...]`` map token poses; map_kv from :meth:`map_kv`.
            agent_type ``[B', A]``, agent_length ``[B', A]`` m: for the kinematic projection.
            prompts: scene-frame prompt tensors (rows aligned with ``pi``) for the re-plan prompt encoding.
            plan_steps: also return the first ``plan_steps`` steps of the sampled plan as scene-frame poses
                (``PolicyOutput.plan``; at most ``ModelConfig.horizon``), e.g. for the collision guard.
            interactions: the rollout's interaction prompts (rows aligned with ``pi``), re-encoded from the
                poses ``pos`` / ``heading`` with ``ModelConfig.replan_interactions``.
        """
        cfg = self.cfg
        b, a, d = pi.shape
        k = cfg.horizon
        elapsed = torch.as_tensor(step, dtype=pi.dtype, device=pi.device).expand(b) * cfg.dt
        x = pi + self.time_mlp(fourier((elapsed / 8.0).view(b, 1, 1), 4, 2.0))
        if self.replan_prompts is not None and prompts is not None and not prompts.empty:
            x = x + self.replan_prompts.replan(pos, heading, elapsed, prompts) * driven.unsqueeze(-1)
        if self.replan_interactions is not None and interactions is not None:
            x = x + self.replan_interactions(pos, heading, elapsed, interactions) * driven.unsqueeze(-1)
        if self.layers:
            tpos = torch.cat([map_pos, agent_pos], 1)
            thead = torch.cat([map_heading, agent_heading], 1)
            tmask = torch.cat([map_mask, agent_ok], 1)
            idx, valid = knn_map_agents(pos, tpos, tmask, map_pos.shape[1], cfg.knn, cfg.knn_agents)
            pe = self.pe(relative_pose(pos, heading, tpos, thead, idx))
            for layer, mkv in zip(self.layers, map_kv):
                x = layer(
                    x, idx, valid, pe, kv=torch.cat([mkv, cast(PositionAwareBlock, layer).kv(agent_feat)], 1)
                )
        raw = self.head(x)
        mode_logits = mode = None
        if self.modes > 1:
            mode_logits = raw[..., : self.modes]
            params = raw[..., self.modes :].view(b, a, self.modes, k, 6)
        else:
            params = raw.view(b, a, k, 6)
        mean = params[..., :3]
        if cfg.motion_prior is MotionPrior.CONST_VELOCITY:
            v_local = frames.rotate(velocity, -heading) * cfg.dt  # [B', A, 2] metres per step
            prior = torch.cat([v_local, torch.zeros_like(v_local[..., :1])], -1)
            mean = mean + (prior.unsqueeze(-2).unsqueeze(-2) if self.modes > 1 else prior.unsqueeze(-2))
        log_std = params[..., 3:].clamp(cfg.min_log_std, 4.0)
        if self.modes > 1:
            assert mode_logits is not None
            if temperature > 0:
                u = torch.rand(mode_logits.shape, generator=generator, device=pi.device, dtype=pi.dtype)
                gumbel = -torch.log(-torch.log(u.clamp(1e-12, 1 - 1e-7)))
                mode = (mode_logits.detach() / temperature + gumbel).argmax(-1)
            else:
                mode = mode_logits.detach().argmax(-1)
            mu, ls = select_mode(mean, mode), select_mode(log_std, mode)
        else:
            mu, ls = mean, log_std
        if temperature > 0 and (self.modes == 1 or cfg.within_mode_noise):
            if cfg.plan_noise in (PlanNoise.PLAN, PlanNoise.SMOOTH):
                # one draw per agent and axis; exp(ls) is the std of the cumulative position at each step
                eps = torch.randn((b, a, 1, 2), generator=generator, device=pi.device, dtype=pi.dtype)
                offset = temperature * torch.exp(ls[..., :2]) * eps  # [B', A, H, 2] metres
                if cfg.plan_noise is PlanNoise.SMOOTH:  # zero deviation of pose and velocity at the re-plan
                    h = offset.shape[-2]
                    u = (torch.arange(1, h + 1, device=pi.device, dtype=pi.dtype) / cfg.replan_every).clamp(
                        max=1
                    )
                    offset = offset * (u * u * (3 - 2 * u)).unsqueeze(-1)
                step_offset = torch.diff(offset, dim=-2, prepend=torch.zeros_like(offset[..., :1, :]))
                delta = mu + torch.cat([step_offset, torch.zeros_like(mu[..., 2:])], -1)
            else:
                eps = torch.randn(mu.shape, generator=generator, device=pi.device, dtype=pi.dtype)
                delta = mu + temperature * torch.exp(ls) * eps
        else:
            delta = mu
        steps = cfg.replan_every if plan_steps is None else max(cfg.replan_every, min(int(plan_steps), k))
        delta = delta[..., :steps, :] * driven[..., None, None]
        stop_logit = eligible = None
        if self.stop_head is not None:
            stop_logit = self.stop_head(x)[..., 0]
            eligible = (torch.linalg.vector_norm(velocity, dim=-1) < cfg.stop_speed) & driven.bool()
            stopped = (stop_logit.detach() > cfg.stop_threshold) & eligible
            delta = delta * (~stopped)[..., None, None]
        # accumulate per-step deltas in the frame of the re-plan pose
        local = torch.cumsum(delta, dim=-2)
        xy = frames.to_global(local[..., :2], pos.unsqueeze(-2), heading.unsqueeze(-1))
        plan_heading = frames.wrap(heading.unsqueeze(-1) + local[..., 2])
        if cfg.heading_from_motion:
            plan_heading = motion_heading(
                pos,
                xy,
                plan_heading,
                driven & (agent_type != int(AgentType.PEDESTRIAN)),
                cfg.heading_motion_speed * cfg.dt,
            )
        traj = torch.cat([xy, plan_heading.unsqueeze(-1)], -1)
        if cfg.kinematic:
            traj = bicycle_projection(
                pos,
                heading,
                traj,
                agent_length,
                driven & (agent_type == int(AgentType.VEHICLE)),
                cfg.max_steer,
                cfg.wheelbase_ratio,
            )
        plan = None
        # slice to the executed part only when the plan is longer (training reads delta.grad, which a view
        # of it would not get)
        if steps > cfg.replan_every:
            plan, traj, delta = traj, traj[..., : cfg.replan_every, :], delta[..., : cfg.replan_every, :]
        elif plan_steps is not None:
            plan = traj
        return PolicyOutput(
            traj,
            delta,
            mean,
            log_std,
            mode_logits,
            mode,
            stop_logit,
            eligible,
            plan,
        )
