"""Synthetic tensor scenes with realistic sizes, as real (validated) :class:`prosim.batch.SceneBatch` es, and
:func:`tiny_model_config`, the smallest sensible :class:`prosim.model.ModelConfig`.

For tests and ``prosim bench`` (no data needed). Roads are a grid of straight lanes; agents drive
along them at plausible speeds; prompts (goals, sketches, action tags) are drawn for a chosen
fraction of the agents. Deterministic for a seed.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from prosim.batch import SceneBatch, TimeWindow
from prosim.model.config import ModelConfig
from prosim.scene.types import AgentType


def tiny_model_config(**overrides: Any) -> ModelConfig:
    """A tiny :class:`ModelConfig` for tests: D = 32, 4 heads, one Encoder / Generator / Policy layer, K = 8
    neighbours, a 16-wide pose encoding of 4 frequencies; ``overrides`` replace any field (e.g.
    ``text={"lm_path": "builtin:tiny"}``)."""
    fields: dict[str, Any] = dict(
        hidden_dim=32,
        heads=4,
        encoder_layers=1,
        generator_layers=1,
        policy_layers=1,
        knn=8,
        pe_dim=16,
        pe_frequencies=4,
    )
    return ModelConfig(**{**fields, **overrides})


def synthetic_batch(
    batch_size: int = 1,
    num_agents: int = 32,
    num_segments: int = 256,
    segment_points: int = 20,
    history_steps: int = 11,
    future_steps: int = 80,
    prompt_fraction: float = 0.0,
    text: bool = False,
    sketch_points: int = 16,
    max_actions: int = 2,
    seed: int = 0,
    dtype: torch.dtype = torch.float32,
    dt: float = 0.1,
    replan_every: int = 10,
) -> SceneBatch:
    """A random scene batch, checked with :meth:`SceneBatch.validate` (``float_dtype=dtype``).

    Args:
        batch_size: B scenes; num_agents: A (all valid); num_segments: S map polylines of
            ``segment_points`` vertices at 1 m spacing; prompt_fraction: fraction of agents given all
            three prompt kinds (goal, sketch, action tags); text: add a scene text referencing agents.
        history_steps / future_steps / dt / replan_every: the batch's :class:`prosim.batch.TimeWindow`.
        dtype: of the float fields (``torch.float64`` for precision checks; ``origin`` is float64 always).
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
    bend = 0.01 * torch.randn(b, s, 1, generator=g) * u**2
    normal = torch.stack([-direction[..., 1], direction[..., 0]], -1)
    pts = (
        centre[:, :, None]
        + direction[:, :, None] * u[None, None, :, None]
        + normal[:, :, None] * bend[..., None]
    )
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
    tt = (torch.arange(t_all, dtype=torch.float64) - (history_steps - 1)) * dt
    vel = torch.stack([torch.cos(head), torch.sin(head)], -1) * speed[..., None]
    agent_pos = pos0[:, :, None] + vel[:, :, None] * tt[None, None, :, None]
    agent_heading = head[:, :, None].expand(b, a, t_all).clone()
    agent_vel = vel[:, :, None].expand(b, a, t_all, 2).clone()
    agent_valid = torch.ones(b, a, t_all, dtype=torch.bool)
    agent_valid[:, :, : history_steps // 3] = torch.rand(b, a, 1, generator=g) > 0.3
    size = torch.tensor([4.5, 2.0, 1.6]).expand(b, a, 3).clone()
    size[agent_type == int(AgentType.PEDESTRIAN)] = torch.tensor([0.6, 0.6, 1.8])
    size[agent_type == int(AgentType.CYCLIST)] = torch.tensor([1.8, 0.7, 1.6])
    ns, na = sketch_points, max_actions
    goal = torch.zeros(b, a, 3, dtype=dtype)
    goal_mask = torch.zeros(b, a, dtype=torch.bool)
    sketch = torch.zeros(b, a, ns, 2, dtype=dtype)
    sketch_mask = torch.zeros(b, a, ns, dtype=torch.bool)
    action = torch.zeros(b, a, na, dtype=torch.int64)
    action_time = torch.zeros(b, a, na, 2, dtype=dtype)
    action_mask = torch.zeros(b, a, na, dtype=torch.bool)
    if prompt_fraction > 0:
        prompted = torch.rand(b, a, generator=g) < prompt_fraction
        cur = agent_pos[:, :, history_steps - 1]
        goal_t = 1.0 + torch.rand(b, a, generator=g) * 7.0
        goal_xy = cur + vel * goal_t[..., None]
        goal = torch.cat([goal_xy, goal_t[..., None]], -1).to(dtype)
        goal_mask = prompted.clone()
        ts = torch.linspace(0.5, 8.0, ns, dtype=torch.float64)
        sketch = (cur[:, :, None] + vel[:, :, None] * ts[None, None, :, None]).to(dtype)
        sketch_mask = prompted[..., None] & (torch.arange(ns) < ns // 2 + 1)
        action = torch.randint(0, 11, (b, a, na), generator=g)
        start = torch.rand(b, a, na, generator=g) * 4.0
        action_time = torch.stack([start, start + 4.0], -1).to(dtype)
        action_mask = prompted[..., None].expand(b, a, na).clone()
    texts: list[str | None] = [None] * b
    slots: list[list[int]] = [[] for _ in range(b)]
    if text:
        texts = [f"<A{1 % a}> slows down while <A0> keeps its lane." for _ in range(b)]
        slots = [[1 % a, 0] for _ in range(b)]
    batch = SceneBatch(
        agent_pos=agent_pos.to(dtype),
        agent_heading=agent_heading.to(dtype),
        agent_vel=agent_vel.to(dtype),
        agent_valid=agent_valid,
        agent_size=size.to(dtype),
        agent_type=agent_type,
        agent_mask=torch.ones(b, a, dtype=torch.bool),
        agent_index=torch.arange(a).expand(b, a).clone(),
        agent_predict=torch.zeros(b, a, dtype=torch.bool),
        sdc_slot=torch.zeros(b, dtype=torch.int64),
        map_points=pts.to(dtype),
        map_point_mask=point_mask,
        map_type=map_type,
        map_mask=torch.ones(b, s, dtype=torch.bool),
        map_feature_index=torch.arange(s).expand(b, s).clone(),
        map_signal=torch.zeros(b, s, t_all, dtype=torch.int8),
        goal=goal,
        goal_mask=goal_mask,
        sketch=sketch,
        sketch_mask=sketch_mask,
        action=action,
        action_time=action_time,
        action_mask=action_mask,
        origin=torch.zeros(b, 3, dtype=torch.float64),
        dt=torch.full((b,), dt, dtype=dtype),
        source_step=torch.arange(t_all).expand(b, t_all).clone(),
        window=TimeWindow(history_steps, future_steps, dt, replan_every),
        scenario_ids=[f"synthetic-{seed}-{i}" for i in range(b)],
        text=texts,
        text_agent_slots=slots,
    )
    batch.validate(float_dtype=dtype)
    return batch
