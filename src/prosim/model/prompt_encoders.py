"""Agent-centric prompt encoders and aggregation (paper Section 4.2, "Multimodal Agent-centric Prompting").

Every prompt is expressed in its agent's frame (the agent's pose at the current step), so the
prompt embeddings are invariant to the scene's global frame. Each modality has its own encoder
``Enc_omega`` giving a D-dimensional vector; an agent's prompts are pooled by max, mean or a learned
attention pooling into ``q_rho'`` (zero for an agent without prompts).
"""

from __future__ import annotations

import math
from typing import Any, cast

import torch
from torch import nn

from prosim.model.config import ModelConfig, PromptAggregation
from prosim.model.encoder import POS_SCALE, PointNet, masked_max
from prosim.scene import frames


def fourier(x: torch.Tensor, frequencies: int, max_period: float) -> torch.Tensor:
    """``[..., C]`` -> ``[..., C * (2F + 1)]``: the value plus sin/cos at periods up to ``max_period``."""
    periods = max_period / (2.0 ** torch.arange(frequencies, device=x.device, dtype=x.dtype))
    arg = x.unsqueeze(-1) * (2 * math.pi / periods)
    return torch.cat([x.unsqueeze(-1), torch.sin(arg), torch.cos(arg)], -1).flatten(-2)


def _mlp(in_dim: int, dim: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(in_dim, dim), nn.ReLU(), nn.Linear(dim, dim), nn.ReLU(), nn.Linear(dim, dim)
    )


class GoalEncoder(nn.Module):
    """Goal point (x, y, t): local ``xy [B, A, 2]`` metres, ``t [B, A]`` s -> ``[B, A, D]``."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.mlp = _mlp(3 * 9, dim)

    def forward(self, xy_local: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        x = torch.cat([xy_local / POS_SCALE, (t / 8.0).unsqueeze(-1)], -1)
        return self.mlp(fourier(x, 4, 16.0))


class SketchEncoder(nn.Module):
    """Route sketch: variable-length point set ``[B, A, N, 2]`` (local, metres) + mask -> ``[B, A, D]``.

    PointNet over (x, y, direction to the next point, normalised index).
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.pointnet = PointNet(5, dim)

    def forward(self, pts_local: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        n = pts_local.shape[-2]
        nxt = torch.cat(
            [pts_local[..., 1:, :] - pts_local[..., :-1, :], torch.zeros_like(pts_local[..., :1, :])], -2
        )
        nxt = nxt * torch.cat(
            [mask[..., 1:] & mask[..., :-1], torch.zeros_like(mask[..., :1])], -1
        ).unsqueeze(-1)
        order = torch.arange(n, device=pts_local.device, dtype=pts_local.dtype) / max(1, n - 1)
        x = torch.cat([pts_local / POS_SCALE, nxt / POS_SCALE, order.expand(mask.shape).unsqueeze(-1)], -1)
        return self.pointnet(x, mask)


class ActionEncoder(nn.Module):
    """Action tag: type embedding + interval encoding. ``tag [B, A, Na]`` long, ``interval [B, A, Na, 2]`` s."""

    def __init__(self, dim: int, num_types: int) -> None:
        super().__init__()
        self.num_types = num_types
        self.emb = nn.Embedding(num_types, dim)
        self.interval = _mlp(2 * 9, dim)

    def forward(self, tag: torch.Tensor, interval: torch.Tensor) -> torch.Tensor:
        return self.emb(tag.clamp(0, self.num_types - 1)) + self.interval(fourier(interval / 8.0, 4, 2.0))


class PromptAggregator(nn.Module):
    """phi': pool a prompt set ``[B, A, P, D]`` with mask ``[B, A, P]`` -> ``[B, A, D]`` (0 if empty)."""

    def __init__(self, dim: int, kind: PromptAggregation) -> None:
        super().__init__()
        self.kind = kind
        if kind is PromptAggregation.ATTENTION:
            self.score = nn.Sequential(nn.Linear(dim, dim), nn.Tanh(), nn.Linear(dim, 1))
            self.value = nn.Linear(dim, dim)

    def forward(self, e: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        if self.kind is PromptAggregation.MAX:
            return masked_max(e, mask, dim=-2)
        m = mask.unsqueeze(-1).to(e.dtype)
        if self.kind is PromptAggregation.MEAN:
            return (e * m).sum(-2) / m.sum(-2).clamp_min(1.0)
        logits = self.score(e).squeeze(-1).masked_fill(~mask, torch.finfo(e.dtype).min)
        w = torch.softmax(logits, -1) * mask.to(e.dtype)
        return (w.unsqueeze(-1) * self.value(e)).sum(-2)


class PromptEncoder(nn.Module):
    """All agent-centric prompt encoders + aggregation.

    ``forward`` takes scene-frame prompts and each agent's current pose and returns
    ``(q_rho' [B, A, D], has_prompt [B, A])``.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.hidden_dim
        self.goal = GoalEncoder(d)
        self.sketch = SketchEncoder(d)
        self.action = ActionEncoder(d, cfg.num_action_types)
        self.aggregate = PromptAggregator(d, cfg.aggregation)

    def forward(
        self,
        agent_pos: torch.Tensor,
        agent_heading: torch.Tensor,
        *,
        goal: torch.Tensor | None = None,
        goal_mask: torch.Tensor | None = None,
        sketch: torch.Tensor | None = None,
        sketch_mask: torch.Tensor | None = None,
        action: torch.Tensor | None = None,
        action_time: torch.Tensor | None = None,
        action_mask: torch.Tensor | None = None,
        extra: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Args (all scene frame; any modality may be None):
        agent_pos ``[B, A, 2]``, agent_heading ``[B, A]``: the agents' current poses.
        goal ``[B, A, 3]`` (x m, y m, t s) + goal_mask ``[B, A]``.
        sketch ``[B, A, Ns, 2]`` m + sketch_mask ``[B, A, Ns]``.
        action ``[B, A, Na]`` ids, action_time ``[B, A, Na, 2]`` (start, end) s + action_mask.
        extra: already encoded prompt-set entries ``([B, A, P, D], mask [B, A, P])`` pooled with the others
            (the interaction prompts of :mod:`prosim.model.interaction_encoder`).
        """
        embs, masks = [], []
        if extra is not None and extra[0].shape[-2] > 0:
            embs.append(extra[0])
            masks.append(extra[1])
        p, h = agent_pos, agent_heading
        if goal is not None and goal_mask is not None:
            xy = frames.to_local(goal[..., :2], p, h)
            embs.append(self.goal(xy, goal[..., 2]).unsqueeze(-2))
            masks.append(goal_mask.unsqueeze(-1))
        if sketch is not None and sketch_mask is not None and sketch.shape[-2] > 0:
            pts = frames.to_local(sketch, p.unsqueeze(-2), h.unsqueeze(-1))
            embs.append(self.sketch(pts, sketch_mask).unsqueeze(-2))
            masks.append(sketch_mask.any(-1, keepdim=True))
        if action is not None and action_mask is not None and action.shape[-1] > 0:
            embs.append(self.action(action.long(), action_time))
            masks.append(action_mask)
        if not embs:
            zeros = agent_pos.new_zeros(
                *agent_pos.shape[:-1], cast(nn.Linear, self.goal.mlp[-1]).out_features
            )
            return zeros, torch.zeros(agent_pos.shape[:-1], dtype=torch.bool, device=agent_pos.device)
        e = torch.cat(embs, -2)
        mask = torch.cat(masks, -1).bool()
        return self.aggregate(e, mask), mask.any(-1)


class ReplanPromptEncoder(PromptEncoder):
    """Spatial and timed prompts re-encoded at a re-plan, relative to the agent's then-current pose.

    The policy token carries the prompts as seen from the pose at the current step; after a few re-plans
    the agent has moved and time has passed, so the Policy also gets, at every re-plan, the goal and the
    sketch in the agent's *current* frame and the goal / action times *left* (``t - elapsed``). The same
    encoders as :class:`PromptEncoder` with their own weights.
    """

    def replan(
        self, pos: torch.Tensor, heading: torch.Tensor, elapsed: torch.Tensor, prompts: PromptTensors
    ) -> torch.Tensor:
        """Args:
            pos ``[B', A, 2]`` m, heading ``[B', A]`` rad: current poses (scene frame).
            elapsed: ``[B']`` seconds since the current step.
            prompts: the scene-frame prompt tensors, rows aligned with ``pos``.
        Returns:
            ``[B', A, D]`` (0 for agents without prompts).
        """
        left = elapsed.view(-1, 1, 1)
        goal = (
            None
            if prompts.goal is None
            else torch.cat([prompts.goal[..., :2], prompts.goal[..., 2:] - left], -1)
        )
        action_time = None if prompts.action_time is None else prompts.action_time - left.unsqueeze(-1)
        return self(
            pos,
            heading,
            goal=goal,
            goal_mask=prompts.goal_mask,
            sketch=prompts.sketch,
            sketch_mask=prompts.sketch_mask,
            action=prompts.action,
            action_time=action_time,
            action_mask=prompts.action_mask,
        )[0]


class PromptTensors:
    """The scene-frame prompt tensors a rollout carries (rows ``b*M + m``); a missing modality is None.

    Attributes:
        goal ``[B', A, 3]`` (x m, y m, t s) with goal_mask ``[B', A]``; sketch ``[B', A, Ns, 2]`` m with
        sketch_mask ``[B', A, Ns]``; action ``[B', A, Na]`` ids with action_time ``[B', A, Na, 2]`` s and
        action_mask ``[B', A, Na]``.
    """

    __slots__ = ("goal", "goal_mask", "sketch", "sketch_mask", "action", "action_time", "action_mask")

    def __init__(
        self,
        goal: torch.Tensor | None = None,
        goal_mask: torch.Tensor | None = None,
        sketch: torch.Tensor | None = None,
        sketch_mask: torch.Tensor | None = None,
        action: torch.Tensor | None = None,
        action_time: torch.Tensor | None = None,
        action_mask: torch.Tensor | None = None,
    ) -> None:
        has_goal = goal is not None and goal_mask is not None and bool(goal_mask.any())
        has_sketch = (
            sketch is not None
            and sketch_mask is not None
            and sketch.shape[-2] > 0
            and bool(sketch_mask.any())
        )
        has_action = (
            action is not None
            and action_mask is not None
            and action_time is not None
            and action.shape[-1] > 0
            and bool(action_mask.any())
        )
        self.goal = goal if has_goal else None
        self.goal_mask = goal_mask.bool() if has_goal and goal_mask is not None else None
        self.sketch = sketch if has_sketch else None
        self.sketch_mask = sketch_mask.bool() if has_sketch and sketch_mask is not None else None
        self.action = action.long() if has_action and action is not None else None
        self.action_time = action_time if has_action else None
        self.action_mask = action_mask.bool() if has_action and action_mask is not None else None

    @property
    def empty(self) -> bool:
        return self.goal is None and self.sketch is None and self.action is None

    def map(self, fn: Any) -> PromptTensors:
        """A copy with ``fn`` applied to every present tensor (e.g. repeat per rollout)."""
        out = PromptTensors.__new__(PromptTensors)
        for name in self.__slots__:
            v = getattr(self, name)
            setattr(out, name, None if v is None else fn(v))
        return out
