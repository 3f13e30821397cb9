"""Synthetic tensor scenes with realistic sizes, in the ``prosim.batch.SceneBatch`` layout.

For tests and ``prosim bench`` (no data needed). Roads are a grid of straight lanes; agents drive
along them at plausible speeds; prompts (goals, sketches, action tags) are drawn for a chosen
fraction of the agents. Deterministic for a seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import torch

from prosim.scene.types import AgentType


@dataclass
class TensorBatch:
    """The tensor fields of ``prosim.batch.SceneBatch`` (see docs/CONTRACTS.md, "batch/")."""

    agent_pos: torch.Tensor
    agent_heading: torch.Tensor
    agent_vel: torch.Tensor
    agent_valid: torch.Tensor
    agent_size: torch.Tensor
    agent_type: torch.Tensor
    agent_mask: torch.Tensor
    map_points: torch.Tensor
    map_point_mask: torch.Tensor
    map_type: torch.Tensor
    map_mask: torch.Tensor
    goal: torch.Tensor | None = None
    goal_mask: torch.Tensor | None = None
    sketch: torch.Tensor | None = None
    sketch_mask: torch.Tensor | None = None
    action: torch.Tensor | None = None
    action_time: torch.Tensor | None = None
    action_mask: torch.Tensor | None = None
    text: list[str | None] | None = None
    text_agent_slots: object = None
    history_steps: int = 11
    extra: dict = field(default_factory=dict)

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "TensorBatch":
        """Copy with tensors moved to ``device``; floating tensors cast to ``dtype`` if given."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, torch.Tensor):
                v = v.to(device=device, dtype=dtype if (dtype is not None and v.is_floating_point()) else None)
            out[f.name] = v
        return TensorBatch(**out)


def synthetic_batch(batch_size: int = 1, num_agents: int = 32, num_segments: int = 256,
                    segment_points: int = 20, history_steps: int = 11, future_steps: int = 80,
                    prompt_fraction: float = 0.0, text: bool = False, sketch_points: int = 16,
                    max_actions: int = 2, seed: int = 0, dtype: torch.dtype = torch.float32) -> TensorBatch:
    """A random scene batch.

    Args:
        batch_size: B scenes; num_agents: A (all valid); num_segments: S map polylines of
            ``segment_points`` vertices at 1 m spacing; prompt_fraction: fraction of agents given all
            three prompt kinds (goal, sketch, action tags); text: add a scene text referencing agents.
    """
    g = torch.Generator().manual_seed(seed)
    b, a, s, p = batch_size, num_agents, num_segments, segment_points
    t_all = history_steps + future_steps
    extent = 20.0 * math.sqrt(max(s, 1))  # metres: ~constant map density
    # map: straight segments with random centres and orientations
    centre = (torch.rand(b, s, 2, generator=g) - 0.5) * extent
    ang = torch.rand(b, s, generator=g) * 2 * math.pi
    u = torch.arange(p, dtype=torch.float64) - (p - 1) / 2
    direction = torch.stack([torch.cos(ang), torch.sin(ang)], -1)
    bend = 0.01 * torch.randn(b, s, 1, generator=g) * u ** 2
    normal = torch.stack([-direction[..., 1], direction[..., 0]], -1)
    pts = centre[:, :, None] + direction[:, :, None] * u[None, None, :, None] + normal[:, :, None] * bend[..., None]
    npts = torch.randint(2, p + 1, (b, s), generator=g)
    point_mask = torch.arange(p)[None, None] < npts[..., None]
    map_type = torch.randint(0, 8, (b, s), generator=g)
    # agents on random segments, moving along them
    seg = torch.randint(0, s, (b, a), generator=g)
    pos0 = torch.gather(centre, 1, seg[..., None].expand(b, a, 2)) + torch.randn(b, a, 2, generator=g)
    head = torch.gather(ang, 1, seg) + 0.05 * torch.randn(b, a, generator=g)
    speed = torch.rand(b, a, generator=g) * 15.0
    agent_type = torch.full((b, a), int(AgentType.VEHICLE), dtype=torch.long)
    agent_type[:, 1::5] = int(AgentType.PEDESTRIAN)
    agent_type[:, 2::7] = int(AgentType.CYCLIST)
    speed = torch.where(agent_type == int(AgentType.PEDESTRIAN), speed / 10, speed)
    tt = (torch.arange(t_all, dtype=torch.float64) - (history_steps - 1)) * 0.1
    vel = torch.stack([torch.cos(head), torch.sin(head)], -1) * speed[..., None]
    agent_pos = pos0[:, :, None] + vel[:, :, None] * tt[None, None, :, None]
    agent_heading = head[:, :, None].expand(b, a, t_all).clone()
    agent_vel = vel[:, :, None].expand(b, a, t_all, 2).clone()
    agent_valid = torch.ones(b, a, t_all, dtype=torch.bool)
    agent_valid[:, :, : history_steps // 3] = torch.rand(b, a, 1, generator=g) > 0.3
    size = torch.tensor([4.5, 2.0, 1.6]).expand(b, a, 3).clone()
    size[agent_type == int(AgentType.PEDESTRIAN)] = torch.tensor([0.6, 0.6, 1.8])
    size[agent_type == int(AgentType.CYCLIST)] = torch.tensor([1.8, 0.7, 1.6])
    batch = TensorBatch(
        agent_pos=agent_pos.to(dtype), agent_heading=agent_heading.to(dtype), agent_vel=agent_vel.to(dtype),
        agent_valid=agent_valid, agent_size=size.to(dtype), agent_type=agent_type,
        agent_mask=torch.ones(b, a, dtype=torch.bool), map_points=pts.to(dtype), map_point_mask=point_mask,
        map_type=map_type, map_mask=torch.ones(b, s, dtype=torch.bool), history_steps=history_steps)
    if prompt_fraction > 0:
        prompted = torch.rand(b, a, generator=g) < prompt_fraction
        cur = agent_pos[:, :, history_steps - 1]
        goal_t = 1.0 + torch.rand(b, a, generator=g) * 7.0
        goal_xy = cur + vel * goal_t[..., None]
        batch.goal = torch.cat([goal_xy, goal_t[..., None]], -1).to(dtype)
        batch.goal_mask = prompted.clone()
        ts = torch.linspace(0.5, 8.0, sketch_points, dtype=torch.float64)
        batch.sketch = (cur[:, :, None] + vel[:, :, None] * ts[None, None, :, None]).to(dtype)
        batch.sketch_mask = prompted[..., None] & (torch.arange(sketch_points) < sketch_points // 2 + 1)
        batch.action = torch.randint(0, 11, (b, a, max_actions), generator=g)
        start = torch.rand(b, a, max_actions, generator=g) * 4.0
        batch.action_time = torch.stack([start, start + 4.0], -1).to(dtype)
        batch.action_mask = prompted[..., None].expand(b, a, max_actions).clone()
    if text:
        batch.text = [f"<A{1 % a}> slows down while <A0> keeps its lane." for _ in range(b)]
        batch.text_agent_slots = [[(1 % a), 0] for _ in range(b)]
    return batch
