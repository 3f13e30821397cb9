"""Interaction prompts ``Tag(a, b)`` as a fifth prompt type: the pair encoder ``Enc_I``.

An interaction (tag, agents ``(a, b)``, interval ``[t_start, t_end]`` s) is encoded twice, once for each
of its agents, from that agent's point of view:

* the other agent's current pose in this agent's frame (x, y in metres over ``POS_SCALE``, cos/sin of the
  heading difference), Fourier features;
* the tag embedding, plus a role embedding (0 = subject ``a``, 1 = object ``b``: ``a`` overtakes ``b``
  is not ``b`` overtakes ``a``);
* the interval, as the action tags encode theirs.

Both embeddings ``[D]`` join their agent's prompt set (with the goal, sketch and action embeddings) before
the aggregation ``phi'``, so an agent with an interaction prompt gets it in its policy token. Built only
when :attr:`prosim.model.ModelConfig.interaction_prompts` is set.

With :attr:`prosim.model.ModelConfig.replan_interactions` the Policy also re-encodes them at every re-plan
(:class:`ReplanInteractionEncoder`): the same encoding from both agents' poses *then* and the time left.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from prosim.model.config import ModelConfig, PromptAggregation
from prosim.model.encoder import POS_SCALE
from prosim.model.prompt_encoders import PromptAggregator, fourier
from prosim.scene import frames


@dataclass(frozen=True)
class InteractionTensors:
    """The interaction prompts of a rollout, rows ``b*M + m`` (see :class:`prosim.batch.SceneBatch`).

    Attributes:
        tag: ``[R, Ni]`` long, ``prosim.batch.INTERACTION_TAGS`` ids.
        slots: ``[R, Ni, 2]`` long agent slots ``(a, b)``.
        interval: ``[R, Ni, 2]`` seconds (t_start, t_end) after the current step of the rollout.
        mask: ``[R, Ni]`` bool, the interactions that exist.
    """

    tag: torch.Tensor
    slots: torch.Tensor
    interval: torch.Tensor
    mask: torch.Tensor

    def map(self, fn: Any) -> InteractionTensors:
        """A copy with ``fn`` applied to every tensor (e.g. repeat per rollout)."""
        return InteractionTensors(fn(self.tag), fn(self.slots), fn(self.interval), fn(self.mask))


def _mlp(in_dim: int, dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, dim), nn.ReLU(), nn.Linear(dim, dim))


class InteractionEncoder(nn.Module):
    """``Enc_I``: interactions of a batch -> per-agent prompt-set entries."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.hidden_dim
        self.num_types = cfg.num_interaction_types
        self.tag = nn.Embedding(cfg.num_interaction_types, d)
        self.role = nn.Embedding(2, d)
        self.pose = _mlp(4 * 9, d)
        self.interval = _mlp(2 * 9, d)
        self.out = _mlp(d, d)

    def forward(
        self,
        agent_pos: torch.Tensor,
        agent_heading: torch.Tensor,
        tag: torch.Tensor,
        slots: torch.Tensor,
        interval: torch.Tensor,
        mask: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Args:
            agent_pos ``[B, A, 2]`` m, agent_heading ``[B, A]`` rad: current poses (scene frame).
            tag ``[B, Ni]`` long (``INTERACTION_TAGS`` ids), slots ``[B, Ni, 2]`` long agent slots ``(a, b)``,
            interval ``[B, Ni, 2]`` s (t_start, t_end after now), mask ``[B, Ni]`` bool.
        Returns:
            ``(entries [B, A, 2 * Ni, D], entry_mask [B, A, 2 * Ni])``: agent ``i``'s entries are the
            encodings of the interactions it takes part in (entry ``2n + r`` = interaction ``n`` with
            ``i`` in role ``r``).
        """
        b, a = agent_pos.shape[:2]
        ni = tag.shape[1]
        d = self.tag.embedding_dim
        if ni == 0:
            return agent_pos.new_zeros(b, a, 0, d), torch.zeros(
                b, a, 0, dtype=torch.bool, device=agent_pos.device
            )
        sl = slots.clamp(0, a - 1)
        bi = torch.arange(b, device=agent_pos.device)[:, None, None].expand(b, ni, 2)
        pos, head = agent_pos[bi, sl], agent_heading[bi, sl]  # [B, Ni, 2 roles, 2] / [B, Ni, 2]
        other_pos, other_head = pos.flip(2), head.flip(2)
        rel = frames.to_local(other_pos, pos, head)  # the other agent in this agent's frame
        dh = other_head - head
        geo = torch.cat([rel / POS_SCALE, torch.cos(dh)[..., None], torch.sin(dh)[..., None]], -1)
        roles = torch.arange(2, device=agent_pos.device).expand(b, ni, 2)
        e = (
            self.pose(fourier(geo, 4, 2.0))
            + self.tag(tag.clamp(0, self.num_types - 1))[:, :, None]
            + self.role(roles)
            + self.interval(fourier(interval / 8.0, 4, 2.0))[:, :, None]
        )
        e = self.out(e)  # [B, Ni, 2, D]
        member = (sl[:, None] == torch.arange(a, device=agent_pos.device)[None, :, None, None]) & mask[
            :, None, :, None
        ]  # [B, A, Ni, 2]
        entries = e[:, None].expand(b, a, ni, 2, d).reshape(b, a, 2 * ni, d)
        return entries, member.reshape(b, a, 2 * ni)


class ReplanInteractionEncoder(nn.Module):
    """The interaction prompts at a re-plan: :class:`InteractionEncoder` (its own weights) applied to both
    agents' *current* poses and the time left of each interval, pooled per agent (mean over the
    interactions it takes part in) and projected by a linear layer that starts at zero."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.hidden_dim
        self.encode = InteractionEncoder(cfg)
        self.pool = PromptAggregator(d, PromptAggregation.MEAN)  # no weights of its own
        self.proj = nn.Linear(d, d)
        with torch.no_grad():  # starts as "no term": a fine-tuned checkpoint starts from its own rollouts
            self.proj.weight.zero_()
            self.proj.bias.zero_()

    def forward(
        self, pos: torch.Tensor, heading: torch.Tensor, elapsed: torch.Tensor, inter: InteractionTensors
    ) -> torch.Tensor:
        """Args: pos ``[R, A, 2]`` m and heading ``[R, A]`` rad, every agent's pose now (scene frame);
        elapsed ``[R]`` seconds since the current step. Returns ``[R, A, D]``, zero for agents in no
        interaction."""
        interval = inter.interval - elapsed.view(-1, 1, 1).to(inter.interval.dtype)
        entries, member = self.encode(pos, heading, inter.tag, inter.slots, interval, inter.mask)
        if entries.shape[-2] == 0:
            return pos.new_zeros(*pos.shape[:-1], self.proj.out_features)
        inside = member.any(-1, keepdim=True).to(entries.dtype)
        return self.proj(self.pool(entries, member)) * inside
