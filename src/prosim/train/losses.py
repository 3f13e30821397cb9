"""Training losses of ProSim (paper Section 4.4, Appendix A.3): imitation, collision and offroad.

All losses are batched over scenes, rollouts, agents and steps, masked by validity, and differentiable
in the simulated poses. Shapes use ``B`` scenes (or scene x rollout rows), ``A`` agent slots and ``T``
future steps; positions are metres in the scene frame, headings radians.

* :func:`imitation_loss`: Huber (smooth-L1) between simulated and logged positions, averaged over every
  valid (row, agent, step) (paper ``L_IL``).
* :func:`collision_loss`: for each pair of agents at each step the signed distance of their oriented
  boxes (:func:`prosim.geometry.box_signed_distance`, the distance from the origin to the Minkowski
  difference ``A + (-B)``; > 0 apart, < 0 overlapping), penalising only the negative part. Pairs farther
  apart than a spatial cut-off are skipped before any box work
  (:func:`prosim.geometry.pairwise_box_signed_distance`), so the cost is ``O(#near pairs)`` in practice.
* :func:`offroad_loss`: the signed distance of each box corner to densely sampled road edges, inside the
  road positive (:func:`prosim.geometry.signed_distance_to_polylines` with ``inside_positive=True``),
  penalising the negative part.
* :func:`total_loss`: ``L = L_IL + lambda_collision * L_col + lambda_offroad * L_off`` (paper weights
  ``lambda1 = 50``, ``lambda2 = 5``, both configurable through :class:`LossWeights`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from prosim.geometry import (
    FAR_DISTANCE,
    RoadEdgeSegments,
    box_corners,
    box_signed_distance,
    pairwise_box_signed_distance,
    signed_distance_to_polylines,
)
from prosim.model.policy import select_mode
from prosim.scene.scene import Scene
from prosim.scene.types import MapFeatureKind

__all__ = [
    "LossWeights",
    "LossTerms",
    "box_signed_distance",
    "imitation_loss",
    "collision_loss",
    "offroad_loss",
    "total_loss",
    "road_edges_of_scene",
    "WindowLoss",
    "window_loss",
]


@dataclass(frozen=True)
class LossWeights:
    """Loss weights and options.

    Attributes:
        collision: lambda1, weight of the collision loss (paper: 50).
        offroad: lambda2, weight of the offroad loss (paper: 5).
        huber_delta: metres, the Huber loss's transition point.
        collision_cutoff: metres; box pairs whose distance is certainly above this are skipped.
        collision_margin: metres; pairs closer than this are penalised too (0 = only overlaps).
    """

    collision: float = 50.0
    offroad: float = 5.0
    huber_delta: float = 1.0
    collision_cutoff: float = 1.0
    collision_margin: float = 0.0


@dataclass
class LossTerms:
    """The loss terms of one batch (scalars). ``total`` is the weighted sum that is optimised."""

    total: torch.Tensor
    imitation: torch.Tensor
    collision: torch.Tensor
    offroad: torch.Tensor


def imitation_loss(
    pred: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor, delta: float = 1.0
) -> torch.Tensor:
    """Huber loss between rollout and ground truth over every valid agent and step.

    Args:
        pred: ``[..., T, 2]`` simulated positions (metres, scene frame), e.g. ``[B, A, T, 2]``.
        gt: ``[..., T, 2]`` logged positions, same shape.
        valid: ``[..., T]`` bool, True where both the log and the rollout have the agent.
        delta: the Huber transition point (metres).

    Returns:
        Scalar: the per-coordinate Huber loss summed over x, y and averaged over valid entries
        (0 with a gradient path when nothing is valid).
    """
    h = F.huber_loss(pred, gt, reduction="none", delta=delta).sum(-1)
    m = valid.to(h.dtype)
    return (h * m).sum() / m.sum().clamp_min(1.0)


@dataclass
class WindowLoss:
    """Teacher-forced losses of a batch of re-plan windows (scalars). ``total`` is optimised.
    ``collision`` / ``offroad``: the window plans' safety losses (detached, 0 when not computed).
    ``stop_bce``: the stop gate's binary cross-entropy (detached, 0 when not computed)."""

    total: torch.Tensor
    position_nll: torch.Tensor
    heading: torch.Tensor
    mode_ce: torch.Tensor
    ade: torch.Tensor
    collision: torch.Tensor | None = None
    offroad: torch.Tensor | None = None
    stop_bce: torch.Tensor | None = None

    def __post_init__(self) -> None:
        zero = self.total.new_zeros(())
        self.collision = zero if self.collision is None else self.collision
        self.offroad = zero if self.offroad is None else self.offroad
        self.stop_bce = zero if self.stop_bce is None else self.stop_bce


def window_loss(
    mean: torch.Tensor,
    log_std: torch.Tensor,
    mode_logits: torch.Tensor | None,
    target_xy: torch.Tensor,
    target_heading: torch.Tensor,
    valid: torch.Tensor,
    heading_weight: float = 1.0,
    mode_weight: float = 1.0,
    min_scale: float = 0.05,
    huber_delta: float = 1.0,
    lateral_weight: float = 1.0,
    executed_steps: int = 0,
    executed_weight: float = 1.0,
    agent_weight: torch.Tensor | None = None,
) -> WindowLoss:
    """Winner-takes-all likelihood of k-step plans against logged windows, in the re-plan frame.

    Args:
        mean, log_std: ``[N, A, M, k, 3]`` per-step (dx, dy, dheading) deltas in the agent's frame at the
            window start (M modes; the Gaussian head has M = 1 and may be given as ``[N, A, k, 3]``).
        mode_logits: ``[N, A, M]`` or None (one mode).
        target_xy: ``[N, A, k, 2]`` logged positions in that frame (metres); target_heading ``[N, A, k]``
            logged heading minus the start heading (radians, wrapped).
        valid: ``[N, A, k]`` bool, the log valid at the step and the agent driven from a valid start.
        min_scale: metres, floor of the Laplace scale ``exp(log_std)`` (a parked agent's error is ~0).
        lateral_weight: weight of the plan fit's lateral (y, across the re-plan heading) component; the
            longitudinal one has weight 1.
        executed_steps, executed_weight: the first ``executed_steps`` steps of each window (those the
            closed loop executes before it re-plans) weigh ``executed_weight`` in the plan fit, the rest 1.
        agent_weight: ``[N, A]`` weights > 0 of each (window, agent) in the position, heading and mode
            terms (their means become weighted means; :func:`action_tag_window_weights`); None = all 1.
            The ADE metric stays unweighted.
    Returns:
        :class:`WindowLoss`: a Huber loss on the best mode's cumulative positions (best = smallest mean
        displacement over the valid steps) plus the Laplace negative log-likelihood of its (detached) error
        under the predicted scales, a Huber loss on its heading, the
        cross-entropy of the mode logits against the best mode, and the best mode's ADE (metres, a metric).
    """
    if mean.dim() == 4:
        mean, log_std = mean.unsqueeze(2), log_std.unsqueeze(2)
    plan = torch.cumsum(mean, dim=-2)  # [N, A, M, k, 3]
    m = valid.to(mean.dtype)
    steps = m.sum(-1).clamp_min(1.0)  # [N, A]
    dist = torch.linalg.vector_norm(plan[..., :2] - target_xy.unsqueeze(2), dim=-1)  # [N, A, M, k]
    mode_ade = (dist * m.unsqueeze(2)).sum(-1) / steps.unsqueeze(-1)  # [N, A, M]
    best = mode_ade.detach().argmin(-1)  # [N, A]
    best_plan = select_mode(plan, best)  # [N, A, k, 3]
    best_ls = select_mode(log_std, best)
    err = best_plan[..., :2] - target_xy
    # the plan is fitted scale-free (Huber); the Laplace scale is fitted to the detached error, so that
    # near-exact agents (parked: error ~0, scale at its floor) do not swamp the gradient of the plan
    fit_xy = F.huber_loss(err, torch.zeros_like(err), reduction="none", delta=huber_delta)
    fit = fit_xy[..., 0] + lateral_weight * fit_xy[..., 1]
    if executed_steps > 0 and executed_weight != 1.0:
        step_weight = torch.ones(err.shape[-2], dtype=err.dtype, device=err.device)
        step_weight[:executed_steps] = executed_weight
        fit = fit * step_weight
    scale = torch.exp(best_ls[..., :2]).clamp_min(min_scale)
    nll = fit + (err.detach().abs() / scale + torch.log(scale)).sum(-1)  # [N, A, k]
    dh = torch.atan2(
        torch.sin(best_plan[..., 2] - target_heading), torch.cos(best_plan[..., 2] - target_heading)
    )
    head = F.huber_loss(dh, torch.zeros_like(dh), reduction="none", delta=huber_delta)
    agent_ok = (m.sum(-1) > 0).to(mean.dtype)
    if agent_weight is None:
        mw, ow = m, agent_ok
    else:
        if agent_weight.shape != agent_ok.shape:
            raise ValueError(
                f"agent_weight has shape {tuple(agent_weight.shape)}, expected {tuple(agent_ok.shape)}"
            )
        mw, ow = m * agent_weight.to(m.dtype).unsqueeze(-1), agent_ok * agent_weight.to(m.dtype)
    # the valid mask counts whole entries, so without weights this is the plain mean (0 where none is valid)
    denom = mw.sum().clamp_min(1e-6)
    position_nll = (nll * mw).sum() / denom
    heading = (head * mw).sum() / denom
    if mode_logits is not None and mode_logits.shape[-1] > 1:
        ce = F.cross_entropy(mode_logits.flatten(0, 1), best.flatten(), reduction="none").view(best.shape)
        mode_ce = (ce * ow).sum() / ow.sum().clamp_min(1e-6)
    else:
        mode_ce = mean.new_zeros(())
    ade = (
        torch.take_along_dim(mode_ade, best.unsqueeze(-1), -1)[..., 0] * agent_ok
    ).sum() / agent_ok.sum().clamp_min(1.0)
    total = position_nll + heading_weight * heading + mode_weight * mode_ce
    return WindowLoss(total, position_nll, heading, mode_ce, ade.detach())


def action_tag_window_weights(
    action: torch.Tensor,
    action_time: torch.Tensor,
    action_mask: torch.Tensor,
    tag_weights: dict[str, float],
    window_start_s: torch.Tensor,
    window_end_s: torch.Tensor,
) -> torch.Tensor:
    """Per (window, agent) weight of the window fit from the agents' action prompts.

    Args:
        action, action_time, action_mask: the batch's action prompts ``[B, A, Na]`` (index into
            :data:`prosim.batch.ACTION_TAGS`), ``[B, A, Na, 2]`` (t_start, t_end; seconds after the current
            step) and ``[B, A, Na]`` (the prompts kept after the masking).
        tag_weights: tag name -> weight (``LossConfig.action_tag_weights``).
        window_start_s, window_end_s: ``[J]`` seconds after the current step that each re-plan window's
            target covers (rows of the result are ``b * J + j``, :func:`prosim.train.module.teacher_forced_windows`).
    Returns:
        ``[B * J, A]``: the largest weight among an agent's kept tags listed in ``tag_weights`` whose interval
        overlaps the window, 1 where it has none.
    """
    from prosim.batch import ACTION_TAGS

    table = torch.ones(len(ACTION_TAGS), dtype=torch.float32, device=action.device)
    listed = torch.zeros(len(ACTION_TAGS), dtype=torch.bool, device=action.device)
    for tag, w in tag_weights.items():
        i = ACTION_TAGS.index(tag)
        table[i], listed[i] = float(w), True
    idx = action.clamp(0, len(ACTION_TAGS) - 1)
    w_tag = table[idx]  # [B, A, Na]
    t0, t1 = action_time[..., 0], action_time[..., 1]
    overlap = (t0[:, None] < window_end_s.view(1, -1, 1, 1)) & (
        t1[:, None] > window_start_s.view(1, -1, 1, 1)
    )
    use = (action_mask.bool() & listed[idx])[:, None] & overlap  # [B, J, A, Na]
    if use.shape[-1] == 0:  # no action slots in the batch
        return torch.ones(use.shape[0] * use.shape[1], use.shape[2], device=action.device)
    w_use = torch.where(
        use, w_tag[:, None].expand(use.shape), torch.full(use.shape, -math.inf, device=action.device)
    )
    best = w_use.amax(-1)
    out = torch.where(torch.isfinite(best), best, torch.ones_like(best))  # [B, J, A]
    return out.reshape(-1, out.shape[-1])


def stop_gate_loss(stop_logit: torch.Tensor, stationary: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy of the stop gate (``ModelConfig.stop_gate``).

    Args:
        stop_logit: ``[N, A]`` logits that each agent stays where it is over the window.
        stationary: ``[N, A]`` bool, the log stays within ``loss.stop_radius`` of its window-start position.
        mask: ``[N, A]`` bool, the agents scored (slow enough for the gate, target known).
    Returns:
        The mean over ``mask`` (0 when it is empty).
    """
    m = mask.to(stop_logit.dtype)
    bce = F.binary_cross_entropy_with_logits(stop_logit, stationary.to(stop_logit.dtype), reduction="none")
    return (bce * m).sum() / m.sum().clamp_min(1.0)


def collision_loss(
    position: torch.Tensor,
    heading: torch.Tensor,
    size: torch.Tensor,
    valid: torch.Tensor,
    cutoff: float = 1.0,
    margin: float = 0.0,
) -> torch.Tensor:
    """Penalty on overlapping agent boxes, per pair per step.

    Args:
        position: ``[B, A, T, 2]`` box centres (metres, scene frame).
        heading: ``[B, A, T]`` radians.
        size: ``[B, A, 2+]`` (length, width, ...) metres.
        valid: ``[B, A, T]`` bool; invalid boxes take part in no pair.
        cutoff: metres; pairs certainly farther apart than ``max(cutoff, margin)`` are skipped (no box work).
        margin: metres; ``relu(margin - d)`` is penalised (0 = only overlaps, ``relu(-d)``).

    Returns:
        Scalar: ``sum over unordered pairs and steps of relu(margin - d)`` divided by the number of valid
        agent-steps (metres). Exactly 0 when no two valid boxes overlap (with ``margin = 0``).
    """
    b, a, t = heading.shape
    center = position.permute(0, 2, 1, 3)  # [B, T, A, 2]
    head = heading.permute(0, 2, 1)
    ok = valid.permute(0, 2, 1).bool()
    length = size[..., 0].unsqueeze(1).expand(b, t, a)
    width = size[..., 1].unsqueeze(1).expand(b, t, a)
    sd = pairwise_box_signed_distance(center, head, length, width, ok, cutoff=max(cutoff, margin))
    pen = torch.where(sd < FAR_DISTANCE * 0.5, F.relu(margin - sd), torch.zeros_like(sd))
    # each unordered pair appears twice (i, j) and (j, i)
    return 0.5 * pen.sum() / ok.sum().clamp_min(1).to(pen.dtype)


def road_edges_of_scene(scene: Scene, dtype: torch.dtype = torch.float32) -> RoadEdgeSegments:
    """The road edges of ``scene`` (scene frame, metres, road on the left) as segments for
    :func:`offroad_loss`. The polylines are used at their source resolution (WOMD road edges are
    sampled every ~0.5 m); no resampling is needed for the exact point-to-segment distance."""
    m = scene.map
    kinds = np.asarray(m.kinds)
    off = np.asarray(m.point_offsets)
    pts = np.asarray(m.points)
    lines = [pts[off[i] : off[i + 1], :2] for i in np.flatnonzero(kinds == int(MapFeatureKind.ROAD_EDGE))]
    return RoadEdgeSegments.from_polylines(lines, wosac_padding_quirk=False, dtype=dtype)


def corner_road_distance(
    position: torch.Tensor, heading: torch.Tensor, size: torch.Tensor, edges: RoadEdgeSegments
) -> torch.Tensor:
    """Signed distance (inside the road positive, metres) of the 4 box corners of one scene's agents.

    Args:
        position: ``[A, T, 2]``; heading ``[A, T]``; size ``[A, 2+]``; edges: the scene's road edges.

    Returns:
        ``[A, T, 4]`` metres; ``+FAR_DISTANCE`` (inside) when the scene has no road edges.
    """
    a, t = heading.shape
    corners = box_corners(position, heading, size[:, None, 0].expand(a, t), size[:, None, 1].expand(a, t))
    return signed_distance_to_polylines(
        corners, edges.to(position.device, position.dtype), inside_positive=True
    )


def offroad_loss(
    position: torch.Tensor,
    heading: torch.Tensor,
    size: torch.Tensor,
    valid: torch.Tensor,
    edges: Sequence[RoadEdgeSegments | None],
) -> torch.Tensor:
    """Penalty on box corners outside the road.

    Args:
        position: ``[B, A, T, 2]`` (metres, scene frame); heading ``[B, A, T]``; size ``[B, A, 2+]``.
        valid: ``[B, A, T]`` bool, the agent-steps that are penalised (e.g. driven vehicles).
        edges: ``B`` road-edge sets (one per row; None or empty = no offroad term for that row).

    Returns:
        Scalar: ``sum relu(-d)`` over the 4 corners of every valid agent-step, divided by the number of
        valid agent-steps (metres). 0 when every valid corner is on the road.
    """
    total = position.new_zeros(())
    count = valid.sum().clamp_min(1).to(position.dtype)
    for i, seg in enumerate(edges):  # one scene at a time: each has its own road edges
        if seg is None or seg.num_segments == 0:
            continue
        rows = valid[i].any(-1).nonzero().squeeze(-1)
        if rows.numel() == 0:
            continue
        d = corner_road_distance(position[i, rows], heading[i, rows], size[i, rows], seg)  # [a, T, 4]
        pen = F.relu(-d).sum(-1) * valid[i, rows].to(d.dtype)
        total = total + pen.sum()
    return total / count


def total_loss(
    imitation: torch.Tensor,
    collision: torch.Tensor,
    offroad: torch.Tensor,
    weights: LossWeights = LossWeights(),
) -> LossTerms:
    """``L_IL + lambda1 * L_col + lambda2 * L_off`` and its terms."""
    return LossTerms(
        imitation + weights.collision * collision + weights.offroad * offroad, imitation, collision, offroad
    )
