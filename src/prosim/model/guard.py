"""The collision guard: slow a plan down along its own path so that it does not run into an agent ahead.

At every re-plan (:meth:`prosim.model.ProSimModel.plan`, rollouts only; training is unchanged) each driven
agent's plan over the next ``horizon`` steps is checked against the predicted boxes of its ``neighbours``
nearest agents: the other driven agents' own plans, and the constant-velocity extrapolation of every agent
the model does not drive (log replay, the AV under test). Where the agent's box would overlap the box of an
agent it **yields to**, the agent keeps its path but brakes: its progress along the plan is re-timed with
the smallest constant deceleration of ``levels`` evenly spaced ones up to ``max_decel`` that keeps it clear,
or, where none does, it holds its current pose for the re-plan. The executed steps are the first
``replan_every`` of the re-timed plan, so the lateral motion and the heading are the model's; only the
speed profile changes. It also stays out of where those agents were ``headway`` steps earlier.

Who yields (decided once per re-plan, from the current poses): agent ``i`` yields to agent ``j`` when ``j`` is
further ahead of ``i`` along ``i``'s direction of travel than ``i`` is of ``j``, by more than ``tie`` metres;
within ``tie`` the lower slot goes first. So a follower yields to its leader, an agent that reverses to the
one behind it, and an agent approaching a crossing to the one nearer to it. Two agents meeting head-on
both brake. ``i`` yields to every agent the model does not drive unless that agent is behind it (it
cannot react). A stopped agent cannot give way: where a driven agent that would yield to ``i`` is predicted
to stay within ``still`` metres of its pose over the checked steps (its plan, or its re-timing by the pass
before: a held agent), ``i`` yields to it too. Pairs that already overlap now are left out (the log has some;
braking cannot undo them). Braking only gets harder from one pass to the next.

Agents with a goal, sketch, action or interaction prompt are not re-timed (unless
``GuardParams.prompted``): they do what their prompts say, and the others yield to them.

Why: the learned Policy reacts to the other agents only through attention over their current states, and a
small CPU-trained model rear-ends its leader in closed loop (docs/MODEL_CARD.md). The guard is a rule on
top of the learned plan and is off by default (``ModelConfig.collision_guard``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from prosim.config import check_ints, check_numbers
from prosim.errors import ConfigError
from prosim.geometry import boxes_overlap
from prosim.scene import AgentType, frames

_PAIR_CHUNK = 8192  # agent pairs per path-distance block (8192 x 31 x 31 floats = 31 MB)


@dataclass(frozen=True)
class GuardParams:
    """The guard's settings (``ModelConfig.guard``; used where ``ModelConfig.collision_guard`` is on).

    Attributes:
        horizon: planned steps checked (at most the plan's length).
        max_decel: m/s^2, the hardest braking tried.
        levels: decelerations tried besides "as planned" (``max_decel * (1..levels) / levels``); after them
            the agent holds its current pose.
        margin: metres added to the length and width of the yielding agent's box.
        neighbours: nearest agents (by current centre distance) checked per agent.
        tie: metres within which "who is further ahead" is a tie (then the lower slot goes first).
        passes: the check is repeated with the other driven agents' re-timed plans this many times.
        headway: steps; the agent must also stay clear of where the agents it yields to were this many steps
            earlier (a gap of about its speed times ``headway * dt``, so that a leader that brakes harder at
            its next re-plan than it planned now is not run into, and a crossing agent is not followed
            through the conflict point too closely).
        hold: where no deceleration keeps the agent clear, hold its current pose (else brake hardest).
        still: metres; a driven agent predicted to move less than this over the checked steps is stopped,
            and every agent yields to it (it cannot give way). 0: only the yield order above counts.
        prompted: also re-time agents that have a goal, sketch, action or interaction prompt. Off: a prompted
            agent does what its prompts say and the others yield to it.
        retimed_types: the agent types (:class:`prosim.scene.AgentType` names, lower case) whose plans may
            be re-timed; the others keep their plans and the re-timed agents still yield to them. Pedestrians
            walking side by side in a group count as "running into" each other within the margin, and the
            guard held them where the log has them walk on (docs/MODEL_CARD.md).
    """

    horizon: int = 30
    max_decel: float = 8.0
    levels: int = 6
    margin: float = 0.2
    neighbours: int = 16
    tie: float = 1.0
    passes: int = 2
    headway: int = 5
    hold: bool = True
    still: float = 0.5
    prompted: bool = False
    retimed_types: tuple[str, ...] = ("vehicle", "pedestrian", "cyclist", "other")

    def __post_init__(self) -> None:
        check_ints(self, ("horizon", "levels", "neighbours", "passes"), prefix="guard")
        check_ints(self, ("headway",), minimum=0, prefix="guard")
        check_numbers(self, positive=("max_decel", "tie"), non_negative=("margin", "still"), prefix="guard")
        object.__setattr__(self, "retimed_types", tuple(str(t).lower() for t in self.retimed_types))
        known = [t.name.lower() for t in AgentType]
        bad = [t for t in self.retimed_types if t not in known]
        if bad:
            raise ConfigError(
                f"unknown agent types {bad}; expected some of {known}", field="guard.retimed_types"
            )

    def retimed_type_ids(self) -> tuple[int, ...]:
        """The :class:`prosim.scene.AgentType` values of ``retimed_types``."""
        return tuple(int(AgentType[t.upper()]) for t in self.retimed_types)


def retime(full: Tensor, tau: Tensor) -> Tensor:
    """Poses of ``full [R, A, G+1, 3]`` (step 0 = now) at fractional steps ``tau [C, R, A, G]`` (0..G)
    -> ``[C, R, A, G, 3]``, positions and headings interpolated linearly."""
    g = full.shape[2] - 1
    lo = tau.floor().clamp(0, g - 1).long()
    frac = (tau - lo.to(tau.dtype)).clamp(0, 1).unsqueeze(-1)
    src = full.unsqueeze(0).expand(tau.shape[0], -1, -1, -1, -1)
    p0 = torch.take_along_dim(src, lo.unsqueeze(-1), dim=3)
    p1 = torch.take_along_dim(src, (lo + 1).unsqueeze(-1), dim=3)
    xy = p0[..., :2] + frac * (p1[..., :2] - p0[..., :2])
    head = frames.wrap(p0[..., 2:] + frac * frames.wrap(p1[..., 2:] - p0[..., 2:]))
    return torch.cat([xy, head], -1)


def braking_steps(plan: Tensor, xy: Tensor, dt: float, max_decel: float, levels: int) -> Tensor:
    """Fractional plan steps ``[levels + 1, R, A, G]`` reached at steps 1..G when braking along ``plan``
    ``[R, A, G, 3]`` (from positions ``xy [R, A, 2]``) with constant decelerations ``max_decel * c / levels``
    (c = 0: as planned), from the plan's initial speed; for :func:`retime`."""
    g = plan.shape[2]
    dev, dtype = plan.device, plan.dtype
    steps = torch.arange(1, g + 1, device=dev, dtype=dtype)
    v_ref = (torch.linalg.vector_norm(plan[:, :, 0, :2] - xy, dim=-1) / dt).clamp_min(0.5)  # [R, A]
    decel = torch.arange(levels + 1, device=dev, dtype=dtype) * (max_decel / levels)
    factor = (1 - decel[:, None, None, None] * (steps * dt) / v_ref[None, :, :, None]).clamp(0, 1)
    return torch.cumsum(factor, dim=-1)


def retimed_agents(candidates: Tensor, agent_type: Tensor, params: GuardParams) -> Tensor:
    """``[R, A]`` bool: the ``candidates`` (driven, present, and unprompted unless ``params.prompted``) whose
    type ``agent_type`` (``[R, A]`` :class:`prosim.scene.AgentType` values) is one of ``params.retimed_types``."""
    types = set(params.retimed_type_ids())
    if types == {int(t) for t in AgentType}:
        return candidates
    return candidates & torch.isin(agent_type, torch.tensor(sorted(types), device=agent_type.device))


def brake_to_avoid(
    plan: Tensor,
    pose: Tensor,
    velocity: Tensor,
    size: Tensor,
    present: Tensor,
    driven: Tensor,
    dt: float,
    params: GuardParams,
) -> Tensor:
    """Re-time the driven agents' plans so that they do not run into the agents they yield to.

    Args:
        plan: ``[R, A, G, 3]`` planned (x, y, heading) of steps 1..G, scene frame (rows ``b*M + m``).
        pose: ``[R, A, 3]`` current (x, y, heading). velocity: ``[R, A, 2]`` m/s now (the constant-velocity
            prediction of the agents that are not driven).
        size: ``[R, A, 2]`` (length, width) metres. present: ``[R, A]`` bool, agents that exist now.
        driven: ``[R, A]`` bool, agents whose plans may be re-timed (the others keep ``plan`` unread).
        dt: seconds per step.
    Returns:
        ``[R, A, G, 3]``: ``plan`` with the driven agents' progress re-timed (the others unchanged).
    """
    r, a, g_full, _ = plan.shape
    g = min(params.horizon, g_full)
    n = min(params.neighbours, a - 1)
    if n < 1 or g < 1 or not bool(driven.any()):
        return plan
    dev, dtype = plan.device, plan.dtype
    steps = torch.arange(1, g + 1, device=dev, dtype=dtype)
    with torch.no_grad():
        # predicted poses of everyone over the checked steps; non-driven agents: constant velocity
        cv_xy = pose[:, :, None, :2] + velocity[:, :, None, :] * (steps * dt)[None, None, :, None]
        cv = torch.cat([cv_xy, pose[:, :, None, 2:].expand(-1, -1, g, -1)], -1)
        plan_g = plan[:, :, :g].detach()
        predicted = torch.where(driven[:, :, None, None], plan_g, cv)

        # nearest present neighbours now
        xy = pose[..., :2]
        dist = torch.cdist(xy, xy)
        eye = torch.eye(a, dtype=torch.bool, device=dev)
        dist = dist.masked_fill(~(present[:, :, None] & present[:, None, :]) | eye, float("inf"))
        near_d, nbr = dist.topk(n, dim=-1, largest=False)  # [R, A, N]
        nbr_ok = torch.isfinite(near_d) & driven[:, :, None]

        def gather(x: Tensor) -> Tensor:  # [R, A, ...] -> [R, A, N, ...] (the neighbours' values)
            idx = nbr.view(r, a * n, *([1] * (x.dim() - 2)))
            out = torch.take_along_dim(x, idx.expand(-1, -1, *x.shape[2:]), dim=1)
            return out.view(r, a, n, *x.shape[2:])

        # who yields: i to j when j is further ahead of i than i is of j (ties: the lower slot goes first);
        # "ahead" is along the direction of travel, so an agent that reverses yields to those behind it
        k = min(10, g)
        along = (predicted[:, :, k - 1, :2] - xy) * torch.stack(
            [torch.cos(pose[..., 2]), torch.sin(pose[..., 2])], -1
        )
        reversing = along.sum(-1) < -0.2
        hi = frames.wrap(pose[..., 2] + torch.pi * reversing.to(dtype))
        pj, hj = gather(pose[..., :2]), gather(hi)
        rel = pj - xy[:, :, None]
        ahead_ij = rel[..., 0] * torch.cos(hi)[..., None] + rel[..., 1] * torch.sin(hi)[..., None]
        ahead_ji = -(rel[..., 0] * torch.cos(hj) + rel[..., 1] * torch.sin(hj))
        slot = torch.arange(a, device=dev)
        lower = nbr < slot.view(1, a, 1)
        # head-on (headings more than 150 degrees apart, each ahead of the other): both brake
        head_on = (torch.cos(hj - hi[..., None]) < -0.866) & (ahead_ij > 0) & (ahead_ji > 0)
        yield_driven = (
            (ahead_ij > ahead_ji + params.tie)
            | (((ahead_ij - ahead_ji).abs() <= params.tie) & lower)
            | head_on
        )
        yield_other = ahead_ij > -params.tie
        nbr_driven = gather(driven)
        yields = nbr_ok & torch.where(nbr_driven, yield_driven, yield_other)
        size_j = gather(size)
        heading_now = pose[..., 2]
        overlapping_now = boxes_overlap(
            xy[:, :, None], heading_now[..., None], size[:, :, None], pj, gather(heading_now), size_j
        )
        yields = yields & ~overlapping_now
        # the pairs where the neighbour would yield: checked only while the neighbour is stopped
        if_still = nbr_ok & nbr_driven & ~yields & ~overlapping_now & (params.still > 0)

        # the pairs (row, agent, neighbour) to check: yielding ones whose paths can come within reach
        pr, pi_, pn = torch.nonzero(yields | if_still, as_tuple=True)
        pj_slot = nbr[pr, pi_, pn]
        conditional = if_still[pr, pi_, pn]
        full = torch.cat([pose[:, :, None], plan_g], 2)  # [R, A, G+1, 3] step 0 = now
        others_full = torch.cat([pose[:, :, None], predicted], 2)
        size_mine = size[pr, pi_] + params.margin  # [P, 2]
        size_other = size[pr, pj_slot]
        reach = 0.5 * (
            torch.linalg.vector_norm(size_mine, dim=-1) + torch.linalg.vector_norm(size_other, dim=-1)
        )
        # every re-timed position lies on the planned path: a pair whose path and the other's predicted
        # positions never come within reach cannot collide under any candidate. First the paths' bounding
        # boxes (1 mm slack: a necessary condition), then the exact closest points for the pairs left
        # (in chunks of pairs: a scene of 200 agents x 32 rollouts has ~10^5 yielding pairs)
        lo_mine, hi_mine = full[..., :2].amin(2), full[..., :2].amax(2)  # [R, A, 2]
        lo_other, hi_other = others_full[..., :2].amin(2), others_full[..., :2].amax(2)
        gap = torch.maximum(
            lo_other[pr, pj_slot] - hi_mine[pr, pi_], lo_mine[pr, pi_] - hi_other[pr, pj_slot]
        )
        boxes_near = gap.clamp_min(0).square().sum(-1) <= (reach + 1e-3).square()
        pr, pi_, pj_slot, reach = pr[boxes_near], pi_[boxes_near], pj_slot[boxes_near], reach[boxes_near]
        size_mine, size_other, conditional = (
            size_mine[boxes_near],
            size_other[boxes_near],
            conditional[boxes_near],
        )
        near = torch.cat(
            [
                torch.cdist(full[r_, i_, :, :2], others_full[r_, j_, :, :2]).flatten(1).amin(1) <= d_
                for r_, i_, j_, d_ in zip(
                    pr.split(_PAIR_CHUNK),
                    pi_.split(_PAIR_CHUNK),
                    pj_slot.split(_PAIR_CHUNK),
                    reach.split(_PAIR_CHUNK),
                )
            ]
        )
        pr, pi_, pj_slot = pr[near], pi_[near], pj_slot[near]
        size_mine, size_other, conditional = size_mine[near], size_other[near], conditional[near]
        if pr.numel() == 0:
            return plan
        agent_of_pair = pr * a + pi_  # [P] flat index of the yielding agent

        tau = braking_steps(plan_g, xy, dt, params.max_decel, params.levels)  # [C, R, A, G]
        # the last resort: hold the current pose (a plan that starts faster than the agent drives now cannot
        # always be braked in time)
        if params.hold:
            tau = torch.cat([tau, torch.zeros_like(tau[:1])], 0)
        mine = retime(full[pr, pi_][None], tau[:, pr, pi_][:, None])[:, 0]  # [C, P, G, 3]
        # each checked step t is compared with the other's pose at t and, for the headway, at t - lag
        lag = min(params.headway, g)
        t_idx = torch.arange(1, g + 1, device=dev)
        idx = torch.cat([t_idx, (t_idx - lag).clamp_min(0)]) if lag > 0 else t_idx
        mine_rep = mine.repeat(1, 1, 2, 1) if lag > 0 else mine  # [C, P, G', 3] aligned with idx

        c_count = tau.shape[0]
        choice = torch.zeros(r * a, dtype=torch.long, device=dev)  # candidate per agent (0 = as planned)
        for pass_index in range(max(1, params.passes)):
            if pass_index:  # the other driven agents as the pass before re-timed them
                chosen = retime(full, torch.take_along_dim(tau, choice.view(1, r, a, 1), dim=0))[0]
                others_full = torch.cat(
                    [pose[:, :, None], torch.where(driven[:, :, None, None], chosen, cv)], 2
                )
            other_path = others_full[pr, pj_slot]  # [P, G+1, 3]
            other = other_path[:, idx]  # [P, G', 3]
            hit = boxes_overlap(
                mine_rep[..., :2],
                mine_rep[..., 2],
                size_mine[None, :, None],
                other[None, ..., :2],
                other[None, ..., 2],
                size_other[None, :, None],
            ).any(-1)  # [C, P]
            if bool(conditional.any()):
                moved = torch.linalg.vector_norm(other_path[:, 1:, :2] - other_path[:, :1, :2], dim=-1)
                hit = hit & (~conditional | (moved.amax(-1) < params.still))[None]
            collide = torch.zeros(c_count, r * a, device=dev, dtype=dtype)
            collide.index_add_(1, agent_of_pair, hit.to(dtype))
            # braking only gets harder from pass to pass (so two agents meeting head-on do not both let
            # go because each saw the other brake)
            allowed = torch.arange(c_count, device=dev)[:, None] >= choice[None]
            clear = (collide == 0) & allowed
            choice = torch.where(clear.any(0), clear.to(torch.int8).argmax(0), c_count - 1)
        choice = choice.view(r, a)
        retimed_steps = torch.take_along_dim(tau, choice[None, :, :, None], dim=0)[0]  # [R, A, G]
    # the re-timed plan, differentiable in ``plan`` (the timing itself is a discrete choice)
    full_grad = torch.cat([pose[:, :, None], plan[:, :, :g]], 2)
    retimed = retime(full_grad, retimed_steps.unsqueeze(0))[0]
    changed = (choice > 0)[:, :, None, None]
    head = torch.where(changed, retimed, plan[:, :, :g])
    if g == g_full:
        return head
    # past the checked horizon a re-timed plan holds its last re-timed pose (only the first k are executed)
    tail = torch.where(changed, head[:, :, -1:].expand(-1, -1, g_full - g, -1), plan[:, :, g:])
    return torch.cat([head, tail], 2)
