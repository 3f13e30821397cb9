"""Prompt changes mid-rollout for :class:`prosim.model.ProSimModel` (``ProSimModel.reprompt``).

At a re-plan the Generator re-runs for the changed agents in their *then-current* frame: the agent
queries ``q_a`` are recomputed from the agents' current poses against the scene tokens of the start,
the agents' new prompt set (scene frame, times seconds after now) is encoded relative to their current
pose, and ``pi = q_a + phi'(prompts) + q_L`` (the scene text term ``q_L`` of the start is kept; the
interaction prompts an agent takes part in, scene-level like the text, stay in its prompt set, encoded
from the then-current poses). Only
the changed rows of ``ctx.pi`` are replaced; every other agent keeps its policy token bit for bit.

``ctx.prompts`` (what the Policy re-encodes at every re-plan, times seconds since the start) is
updated the same way, keeping every tensor's shape, so the Policy's computation for the other agents
is unchanged (their prompt sets are masked the same way). Nothing here draws random numbers, so the
sampling noise of every agent at every later re-plan is the same as without the change (common
random numbers). Every operation is differentiable.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import torch

from prosim.errors import PromptValidationError
from prosim.model.prompt_encoders import PromptTensors
from prosim.prompts.schema import ScheduleMode

if TYPE_CHECKING:  # pragma: no cover
    from prosim.model.prosim import ProSimModel, RolloutContext


def _full(pt: PromptTensors | None, batch: Any, rows: int, device: torch.device) -> dict[str, torch.Tensor]:
    """Every modality of ``pt`` as a tensor of the batch's prompt shapes (zeros where absent)."""
    a = batch.agent_pos.shape[1]
    ns, na = batch.sketch.shape[-2], batch.action.shape[-1]
    shapes = {
        "goal": ((rows, a, 3), batch.goal.dtype),
        "goal_mask": ((rows, a), torch.bool),
        "sketch": ((rows, a, ns, 2), batch.sketch.dtype),
        "sketch_mask": ((rows, a, ns), torch.bool),
        "action": ((rows, a, na), torch.long),
        "action_time": ((rows, a, na, 2), batch.action_time.dtype),
        "action_mask": ((rows, a, na), torch.bool),
    }
    out = {}
    for k, (shape, dtype) in shapes.items():
        v = None if pt is None else getattr(pt, k)
        out[k] = torch.zeros(shape, dtype=dtype, device=device) if v is None else v
    return out


def merge_prompts(
    old: dict[str, torch.Tensor], new: dict[str, torch.Tensor], mask: torch.Tensor, mode: ScheduleMode
) -> dict[str, torch.Tensor]:
    """The prompt tensors after the change (same shapes as ``old``): at ``mask [R, A]`` the new set
    (``replace``) or the old set with the new goal / sketch where given and the new action tags in
    free tag slots (``add``); elsewhere ``old`` unchanged."""
    m2 = mask
    out = dict(old)
    if mode is ScheduleMode.REPLACE:
        for k, v in new.items():
            sel = m2.view(*m2.shape, *([1] * (v.dim() - 2)))
            out[k] = torch.where(sel, v, old[k])
        return out
    has_goal = m2 & new["goal_mask"]
    out["goal"] = torch.where(has_goal[..., None], new["goal"], old["goal"])
    out["goal_mask"] = old["goal_mask"] | has_goal
    has_sketch = m2 & new["sketch_mask"].any(-1)
    out["sketch"] = torch.where(has_sketch[..., None, None], new["sketch"], old["sketch"])
    out["sketch_mask"] = torch.where(has_sketch[..., None], new["sketch_mask"], old["sketch_mask"])
    # new tags fill the free slots in order
    add = new["action_mask"] & m2[..., None]
    n_old = old["action_mask"].sum(-1)
    n_new = add.sum(-1)
    na = old["action_mask"].shape[-1]
    if bool((n_old + n_new > na).any()):
        r, a = (int(v) for v in (n_old + n_new > na).nonzero()[0])
        raise PromptValidationError(
            f"agent slot {a} (row {r}) would hold {int(n_old[r, a] + n_new[r, a])} action tags after "
            f"the change; max_actions is {na}",
            field="actions",
        )
    free_rank = torch.cumsum((~old["action_mask"]).long(), -1) - 1  # rank of each free slot
    new_rank = torch.cumsum(add.long(), -1) - 1
    action, action_time, action_mask = old["action"].clone(), old["action_time"].clone(), old["action_mask"]
    for j in range(na):  # new tag j goes to the free slot of rank j
        take = add[..., j]
        if not bool(take.any()):
            continue
        target = (~old["action_mask"]) & (free_rank == new_rank[..., j : j + 1]) & take[..., None]
        action = torch.where(target, new["action"][..., j : j + 1], action)
        action_time = torch.where(target[..., None], new["action_time"][..., j : j + 1, :], action_time)
        action_mask = action_mask | target
    out["action"], out["action_time"], out["action_mask"] = action, action_time, action_mask
    return out


def _shift(p: dict[str, torch.Tensor], seconds: float) -> dict[str, torch.Tensor]:
    out = dict(p)
    out["goal"] = torch.cat([p["goal"][..., :2], p["goal"][..., 2:] + seconds], -1)
    out["action_time"] = p["action_time"] + seconds
    return out


def reprompt(
    model: ProSimModel,
    ctx: RolloutContext,
    state: Any,
    mask: torch.Tensor,
    prompts: PromptTensors,
    mode: ScheduleMode | str,
) -> None:
    """Re-run the Generator for the ``mask [R, A]`` agents with their changed prompts.

    Args:
        model: the model whose Generator runs. ctx: its rollout context (rows ``R = B*M``), updated
            in place (``pi``, ``prompts``). state: the :class:`prosim.sim.SimState` at the re-plan (its
            ``current_pose()`` gives the then-current frames, ``step * dt`` the elapsed seconds).
        mask: ``[R, A]`` bool, the changed (row, agent) pairs; must be driven agents.
        prompts: ``[R, A, ...]`` scene-frame prompts of the changed agents, times seconds after now.
        mode: :class:`ScheduleMode`.
    """
    mode = ScheduleMode(mode)
    if bool((mask & ~ctx.controlled).any()):
        r, a = (int(v) for v in (mask & ~ctx.controlled).nonzero()[0])
        raise PromptValidationError(
            f"row {r} agent slot {a} is not driven by the model; only simulated agents can be re-prompted",
            field="agents",
        )
    batch = state.batch
    r = ctx.pi.shape[0]
    device = ctx.pi.device
    elapsed = float(state.step) * float(model.config.dt)
    old = _full(ctx.prompts, batch, r, device)  # times since the start
    new = _shift(_full(prompts, batch, r, device), elapsed)
    merged = merge_prompts(old, new, mask, mode)
    pose = state.current_pose()
    pos, head = pose[..., :2].to(ctx.pi.dtype), pose[..., 2].to(ctx.pi.dtype)
    gen = model.generator
    driven = ctx.controlled
    q_a = gen.queries(ctx.agent_static, ctx.tokens, pos, head, driven)
    rel = _shift(merged, -elapsed)  # the Generator reads times after "now"
    # the interaction prompts stay (scene-level, like the text), from the then-current poses
    extra = model.interaction_entries(batch, pos, head, driven, elapsed)
    prompt, _ = gen.prompts(
        pos,
        head,
        goal=rel["goal"],
        goal_mask=rel["goal_mask"],
        sketch=rel["sketch"],
        sketch_mask=rel["sketch_mask"],
        action=rel["action"],
        action_time=rel["action_time"],
        action_mask=rel["action_mask"],
        extra=extra,
    )
    pi = q_a + prompt * driven.unsqueeze(-1)
    if ctx.text_term is not None:
        pi = pi + ctx.text_term
    pi = pi * driven.unsqueeze(-1)
    ctx.pi = torch.where(mask.unsqueeze(-1), pi, ctx.pi)
    ctx.prompts = PromptTensors(**merged)
