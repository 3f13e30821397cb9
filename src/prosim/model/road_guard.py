"""The road guard: steer a plan back onto the road where it would leave it, or brake where it cannot.

At every re-plan (:meth:`prosim.model.ProSimModel.plan`, rollouts only; training is unchanged) each eligible
agent's plan over the next ``horizon`` steps is checked against the road edges: the signed distance of its
box corners to the nearest road edge (WOSAC's sign, > 0 off the road) is read from a per-scene grid
(:class:`RoadField`, built once per rollout, grids cached by content). The allowance is the agent's own
distance now, but at least ``margin`` inside the edge: an agent on the road keeps its corners that far
inside, one already off the road may stay as far off as it is. Where a checked corner would go beyond the
allowance, the plan is shifted sideways in the agent's frame at the re-plan (:func:`shift_profiles`: shifts
growing linearly, a heading correction, or quadratically, a missed bend; the headings turn with the shifted
path) by the smallest candidate that keeps every checked corner within it, else by the one that leaves the
least. Where even that leaves more than ``brake_over`` metres (a dead end, the map's border), the agent
brakes along the shifted path with the smallest constant deceleration that stays within, else holds its
pose. Progress and speed are otherwise the model's.

Eligible: agents the model drives and the policy controls, vehicles and cyclists (pedestrians use
sidewalks), moving at least ``min_speed``, without a prompt (unless ``RoadGuardParams.prompted``).

Why: the small CPU-trained Policy drifts sideways on straight roads, misses turns and drives on past the
map's border in closed loop; with the collision guard alone 38.5 % of its agent rollouts on held-out SUMO
leave the road (IDM 21.6 %, docs/MODEL_CARD.md). The guard is a rule on top of the learned plan and is off by
default (``ModelConfig.road_guard``).

The grid is 2-D: on roads that cross at different heights (WOMD overpasses) the nearest edge may be one of
the other level. Beyond the grid (the road edges' bounding box, or ``reach`` around the agents) the border
values hold.
"""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from prosim.batch import SceneBatch, is_road_edge_token
from prosim.config import check_ints, check_numbers, is_finite_number
from prosim.errors import ConfigError
from prosim.geometry import RoadEdgeSegments, box_corners, signed_distance_field
from prosim.model.guard import braking_steps, retime
from prosim.scene import frames

_FAR = 1.0e3  # metres: the field's value where a scene has no road edges (always on the road)


@dataclass(frozen=True)
class RoadGuardParams:
    """The road guard's settings (``ModelConfig.road``; used where ``ModelConfig.road_guard`` is on).

    Attributes:
        horizon: planned steps checked (at most the plan's length).
        check_every: check every this many steps of the horizon (the last one always).
        offsets: metres; sideways shifts growing linearly to this at the end of the horizon (a heading
            correction), tried on each side.
        bends: metres; sideways shifts growing quadratically to this (a turn the plan missed), tried on each
            side. Of all candidates (:func:`shift_profiles`) the smallest that keeps the plan on the road
            wins.
        margin: metres; an agent on the road now keeps its box corners at least this far inside the edge.
        min_speed: m/s; slower agents are left alone (parked or waiting cars do not drift).
        cell: metres per grid cell of the road-edge distance field.
        reach: metres added around the agents' current positions when building the field; beyond it the
            field's border values are used.
        band: metres from the edges within which the field is exact (:func:`prosim.geometry.signed_distance_field`;
            farther cells keep the sign).
        brake_over: metres; where the best shift still leaves a corner this much beyond the allowance (a
            dead end, the map's border), the agent brakes along the shifted path with the smallest of
            ``levels`` constant decelerations up to ``max_decel`` m/s^2 that keeps it within, else holds.
            ``inf``: never brake.
        max_decel, levels: the braking candidates (as in :class:`prosim.model.guard.GuardParams`).
        prompted: also correct agents that have a goal, sketch, action or interaction prompt.
    """

    horizon: int = 30
    check_every: int = 1
    offsets: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0)
    bends: tuple[float, ...] = (2.0, 4.0, 8.0, 12.0, 16.0)
    margin: float = 0.2
    min_speed: float = 1.0
    cell: float = 1.0
    reach: float = 150.0
    band: float = 3.0
    brake_over: float = 0.25
    max_decel: float = 8.0
    levels: int = 6
    prompted: bool = False

    def __post_init__(self) -> None:
        check_ints(self, ("horizon", "check_every", "levels"), prefix="road")
        for name in ("offsets", "bends"):
            raw = getattr(self, name)
            values = tuple(raw) if isinstance(raw, (list, tuple)) else None
            if values is None or not all(is_finite_number(o) and o > 0 for o in values):
                raise ConfigError(f"expected a list of positive metres, got {raw!r}", field=f"road.{name}")
            object.__setattr__(self, name, tuple(float(o) for o in sorted(values)))
        if not self.offsets and not self.bends:
            raise ConfigError("expected at least one offset or bend", field="road.offsets")
        check_numbers(
            self,
            positive=("cell", "reach", "band", "max_decel"),
            non_negative=("margin", "min_speed"),
            prefix="road",
        )


_GRID_CACHE: OrderedDict[bytes, np.ndarray] = OrderedDict()
_GRID_CACHE_SIZE = 32  # grids (a 400 m x 400 m scene at 1 m: 0.6 MB each)


def clear_road_field_cache() -> None:
    """Forget every cached distance-field grid (the next rollout of each scene builds its field again)."""
    _GRID_CACHE.clear()


def _cached_grid(
    polylines: list[np.ndarray], lo: np.ndarray, shape: tuple[int, int], cell: float, band: float
) -> np.ndarray:
    """:func:`prosim.geometry.signed_distance_field` of ``polylines`` ``[n, 2]``, memoised by content (a
    scene rolled out again, by the evaluation's conditions or the editor, reuses its grid)."""
    digest = hashlib.blake2b(digest_size=16)
    for part in polylines:
        digest.update(np.ascontiguousarray(part, np.float64).tobytes())
        digest.update(b"|")
    digest.update(np.asarray([*lo, *shape, cell, band], np.float64).tobytes())
    key = digest.digest()
    grid = _GRID_CACHE.get(key)
    if grid is None:
        seg = RoadEdgeSegments.from_polylines(polylines)
        grid = signed_distance_field(seg, (float(lo[0]), float(lo[1])), shape, cell, band).numpy()
        grid.setflags(write=False)
        _GRID_CACHE[key] = grid
        if len(_GRID_CACHE) > _GRID_CACHE_SIZE:
            _GRID_CACHE.popitem(last=False)
    else:
        _GRID_CACHE.move_to_end(key)
    return grid


@dataclass(frozen=True)
class RoadField:
    """Signed distance to the nearest road edge (WOSAC sign: > 0 off the road), sampled on a grid per scene.

    Attributes:
        sdf: ``[B, 1, H, W]`` metres, value at cell ``(row i, column j)`` = point ``lo + (j, i) * cell``
            (scene frame); scenes smaller than the largest are padded with their border values.
        lo: ``[B, 2]`` scene-frame (x, y) of cell (0, 0), metres.
        cell: metres per cell.
        has_edges: ``[B]`` bool, scenes with at least one road edge (elsewhere the field is -1000 m).
    """

    sdf: Tensor
    lo: Tensor
    cell: float
    has_edges: Tensor

    @classmethod
    def build(
        cls,
        road_edges: Sequence[Sequence[np.ndarray]],
        centres: Sequence[np.ndarray],
        reach: float,
        cell: float,
        band: float,
        device: torch.device | str = "cpu",
    ) -> RoadField:
        """Per scene ``b``: the road-edge polylines ``road_edges[b]`` (``[n, 2|3]``, road on the left) and the
        points ``centres[b]`` ``[N, 2]`` (agents now) around which the field must be accurate: the grid
        covers their bounding box grown by ``reach``, cut to the edges' bounding box grown by 2 cells."""
        grids: list[np.ndarray] = []
        los: list[np.ndarray] = []
        has: list[bool] = []
        for edges, pts in zip(road_edges, centres):
            kept = [np.asarray(p, np.float64)[:, :2] for p in edges if len(p) >= 2]
            pts = np.asarray(pts, np.float64).reshape(-1, 2)
            if not kept or pts.shape[0] == 0:
                grids.append(np.full((2, 2), -_FAR, np.float32))
                los.append(pts.min(0) if pts.shape[0] else np.zeros(2))
                has.append(False)
                continue
            allpts = np.concatenate(kept, 0)
            lo = np.maximum(pts.min(0) - reach, allpts.min(0) - 2 * cell)
            hi = np.minimum(pts.max(0) + reach, allpts.max(0) + 2 * cell)
            hi = np.maximum(hi, lo + cell)
            nx, ny = (np.ceil((hi - lo) / cell).astype(int) + 1).tolist()
            grids.append(_cached_grid(kept, lo, (ny, nx), cell, band))
            los.append(lo)
            has.append(True)
        h = max(g.shape[0] for g in grids)
        w = max(g.shape[1] for g in grids)
        sdf = np.stack([np.pad(g, ((0, h - g.shape[0]), (0, w - g.shape[1])), mode="edge") for g in grids])
        return cls(
            torch.as_tensor(sdf, device=device).unsqueeze(1),
            torch.as_tensor(np.stack(los), dtype=torch.float32, device=device),
            float(cell),
            torch.as_tensor(has, device=device),
        )

    def lookup(self, points: Tensor) -> Tensor:
        """Bilinear signed distance at ``points [B, ..., 2]`` (scene frame, rows = scenes) -> ``[B, ...]``."""
        b = points.shape[0]
        shape = points.shape[:-1]
        h, w = self.sdf.shape[-2:]
        ij = (points.reshape(b, -1, 2) - self.lo[:, None, :].to(points.dtype)) / self.cell
        size = torch.tensor([max(w - 1, 1), max(h - 1, 1)], dtype=points.dtype, device=points.device)
        grid = (2.0 * ij / size - 1.0).unsqueeze(2)  # [B, N, 1, 2] as (x, y) in [-1, 1]
        out = F.grid_sample(
            self.sdf.to(points.dtype), grid, mode="bilinear", padding_mode="border", align_corners=True
        )
        return out[:, 0, :, 0].reshape(shape)

    def lookup_rows(self, points: Tensor, scene: Tensor) -> Tensor:
        """:meth:`lookup` of ``points [N, P, 2]``, row ``n`` in scene ``scene[n]`` (long ``[N]``) -> ``[N, P]``."""
        n, p = points.shape[:2]
        b = self.sdf.shape[0]
        if b == 1:  # one scene (a single rollout, the editor, the env): no grouping needed
            return self.lookup(points.reshape(1, n * p, 2)).reshape(n, p)
        counts = torch.bincount(scene, minlength=b)
        first = torch.cumsum(counts, 0) - counts
        order = torch.argsort(scene, stable=True)
        slot = torch.empty_like(scene)
        slot[order] = torch.arange(n, device=scene.device) - first[scene[order]]
        grouped = points.new_zeros(b, max(int(counts.max()), 1), p, 2)
        grouped[scene, slot] = points
        return self.lookup(grouped.reshape(b, -1, 2)).reshape(b, -1, p)[scene, slot]


def _violation(
    field: RoadField, xy: Tensor, heading: Tensor, size: Tensor, allow: Tensor, scene: Tensor
) -> Tensor:
    """``[C, N]`` metres by which the boxes at ``xy [C, N, K, 2]`` / ``heading [C, N, K]`` (sizes ``[N, 2]``,
    agent ``n`` in scene ``scene[n]``) go beyond ``allow [N]`` (signed distance to the road edge) at their
    worst corner."""
    c, n, k = heading.shape
    sz = size[None, :, None, :].expand(c, -1, k, -1)
    corners = box_corners(xy, heading, sz[..., 0], sz[..., 1])  # [C, N, K, 4, 2]
    sd = field.lookup_rows(corners.transpose(0, 1).reshape(n, -1, 2), scene)  # [N, C*K*4]
    sd = sd.reshape(n, c, k, 4).amax(-1).transpose(0, 1)  # [C, N, K]
    return (sd - allow[None, :, None]).clamp_min(0).amax(-1)


def _first_clean_or_least(violation: Tensor) -> Tensor:
    """``[N]`` index of the first candidate of ``violation [C, N]`` with none, else of the least (ties: the
    earlier one)."""
    c = violation.shape[0]
    order = torch.arange(c, device=violation.device)[:, None]
    first_clean = torch.where(violation <= 0, order, torch.full_like(order, c)).amin(0)
    return torch.where(first_clean < c, first_clean, violation.argmin(0))


def shift_profiles(params: RoadGuardParams, steps: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """``[C, steps]`` sideways shifts (metres, + = the agent's left) tried by the road guard, smallest first.

    Candidate 0 is no shift; then ``±o * t / steps`` (a small heading correction) for every ``o`` of
    ``offsets`` and ``±q * (t / steps)^2`` (a bend) for every ``q`` of ``bends``, ordered by their mean
    size over the steps (``o / 2``, ``q / 3``; the left one first on a tie).
    """
    t = torch.arange(1, steps + 1, dtype=dtype, device=device) / steps
    shapes = [(o, t, o / 2) for o in params.offsets] + [(q, t * t, q / 3) for q in params.bends]
    shapes.sort(key=lambda item: item[2])
    rows = [torch.zeros_like(t)]
    for size, form, _ in shapes:
        rows += [size * form, -size * form]
    return torch.stack(rows)


def batch_road_edges(batch: SceneBatch) -> list[list[np.ndarray]]:
    """Per scene of ``batch``: its road-edge map tokens as polylines ``[n, 2]`` (only the ``max_segments``
    map segments nearest to the SDC that the batch keeps; consecutive segments share their end points)."""
    keep = (batch.map_mask.bool().cpu().numpy()) & is_road_edge_token(batch.map_type.cpu().numpy())
    points = batch.map_points.detach().cpu().numpy()
    point_ok = batch.map_point_mask.bool().cpu().numpy()
    return [[points[b, s][point_ok[b, s]] for s in np.flatnonzero(keep[b])] for b in range(keep.shape[0])]


def steer_onto_road(
    plan: Tensor,
    pose: Tensor,
    size: Tensor,
    eligible: Tensor,
    field: RoadField,
    num_rollouts: int,
    dt: float,
    params: RoadGuardParams,
) -> Tensor:
    """Shift the eligible agents' plans sideways where they would leave the road.

    Args:
        plan: ``[R, A, G, 3]`` planned (x, y, heading) of steps 1..G, scene frame, rows ``b*M + m``.
        pose: ``[R, A, 3]`` current (x, y, heading). size: ``[R, A, 2]`` (length, width) metres.
        eligible: ``[R, A]`` bool, agents whose plans may be shifted.
        field: the batch's :class:`RoadField` (``B = R / num_rollouts`` scenes). dt: seconds per step.
    Returns:
        ``[R, A, G, 3]``: ``plan`` with the eligible agents' chosen shift applied (the others unchanged).
    """
    r, a, g_full, _ = plan.shape
    g = min(params.horizon, g_full)
    m = int(num_rollouts)
    if g < 1 or not bool(eligible.any()):
        return plan
    dev, dtype = plan.device, plan.dtype
    with torch.no_grad():
        eligible = eligible & field.has_edges.repeat_interleave(m)[:, None]
        if not bool(eligible.any()):
            return plan
        every = torch.arange(params.check_every - 1, g, params.check_every)
        checked = torch.unique(torch.cat([every, torch.tensor([g - 1])])).to(dev)
        # the plans as they are: only the agents whose plan goes beyond its allowance get candidates
        rows, slots = torch.nonzero(eligible, as_tuple=True)
        scene = torch.div(rows, m, rounding_mode="floor")
        p0, sz, base = pose[rows, slots], size[rows, slots], plan[rows, slots, :g].detach()  # [N, ...]
        now = box_corners(p0[:, :2], p0[:, 2], sz[:, 0], sz[:, 1])  # [N, 4, 2]
        allow = torch.maximum(
            field.lookup_rows(now, scene).amax(-1), torch.full_like(p0[:, 0], -params.margin)
        )
        as_planned = _violation(
            field, base[None, :, checked, :2], base[None, :, checked, 2], sz, allow, scene
        )[0]
        need = as_planned > 0
        if not bool(need.any()):
            return plan
        rows, slots, scene, p0, sz, base, allow = (t[need] for t in (rows, slots, scene, p0, sz, base, allow))
        profile = shift_profiles(params, g, dtype, dev)  # [C, G] metres to the agent's left
        left = torch.stack([-torch.sin(p0[:, 2]), torch.cos(p0[:, 2])], -1)  # [N, 2]
        xy = base[None, :, :, :2] + profile[:, None, :, None] * left[None, :, None, :]  # [C, N, G, 2]
        # headings turn with the shifted path: the angle between each shifted step and the planned one
        step = base[:, :, :2] - torch.cat([p0[:, None, :2], base[:, :-1, :2]], 1)  # [N, G, 2]
        d_prof = torch.diff(profile, dim=-1, prepend=torch.zeros_like(profile[:, :1]))  # [C, G]
        shifted = step[None] + d_prof[:, None, :, None] * left[None, :, None, :]
        turn = torch.atan2(
            step[None, ..., 0] * shifted[..., 1] - step[None, ..., 1] * shifted[..., 0],
            (step[None] * shifted).sum(-1),
        )
        moving = torch.linalg.vector_norm(step, dim=-1) > 0.05  # [N, G]
        turn = torch.where(moving[None], turn, torch.zeros_like(turn))
        head = frames.wrap(base[None, :, :, 2] + turn)  # [C, N, G]
        violation = _violation(field, xy[:, :, checked], head[:, :, checked], sz, allow, scene)  # [C, N]
        choice = _first_clean_or_least(violation)  # [N]
        new_xy = xy[choice, torch.arange(choice.shape[0], device=dev)]  # [N, G, 2]
        new_head = head[choice, torch.arange(choice.shape[0], device=dev)]  # [N, G]
        left_over = violation[choice, torch.arange(choice.shape[0], device=dev)]
        path = torch.cat([new_xy, new_head.unsqueeze(-1)], -1)  # [N, G, 3]
        brake = left_over > params.brake_over
        if params.brake_over < math.inf and bool(brake.any()):
            # no shift keeps it on the road (a dead end, the map's border): brake along the chosen path
            full = torch.cat([p0[:, None], path], 1)[None]  # [1, N, G+1, 3]
            tau = braking_steps(path[None], p0[None, :, :2], dt, params.max_decel, params.levels)[:, 0]
            tau = torch.cat([tau, torch.zeros_like(tau[:1])], 0)  # [D, N, G]; last resort: hold
            braked = retime(full, tau[:, None, :, checked])[:, 0]  # [D, N, K, 3]
            level = _first_clean_or_least(
                _violation(field, braked[..., :2], braked[..., 2], sz, allow, scene)
            )
            slowed = retime(full, tau[level, torch.arange(level.shape[0], device=dev)][None, None])[0, 0]
            path = torch.where(brake[:, None, None], slowed, path)
    out = plan.clone()
    out[rows, slots, :g] = path
    if g < g_full:  # the rest of the plan (not executed) keeps the final shift, or holds where it braked
        tail = plan[rows, slots, g:]
        shift_end = new_xy[:, -1] - base[:, -1, :2]
        tail_xy = torch.where(brake[:, None, None], path[:, -1:, :2], tail[..., :2] + shift_end[:, None, :])
        tail_head = torch.where(brake[:, None], path[:, -1:, 2], tail[..., 2])
        out[rows, slots, g:] = torch.cat([tail_xy, tail_head.unsqueeze(-1)], -1)
    return out
