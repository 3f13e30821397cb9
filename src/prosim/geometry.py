"""Shared differentiable 2-D geometry: oriented boxes, box-box signed distance, road-edge signed distance.

Used by the WOSAC-style realism metric (:mod:`prosim.eval.realism`), the training losses (collision /
offroad), the collision guard (:mod:`prosim.model.guard`) and the AV env's collision flag. Everything is torch, batched over leading dimensions and differentiable almost
everywhere (the arg-min selections are piecewise constant; the distances carry gradients).

Conventions
-----------
* Units: metres and radians; headings are counter-clockwise from +x; any common frame (the scene frame
  in prosim).
* A box is (centre ``[..., 2]``, heading ``[...]``, length ``[...]``, width ``[...]``); length is along
  the heading. :func:`box_corners` returns the 4 corners counter-clockwise (front-left, rear-left,
  rear-right, front-right).
* **Box signed distance** (:func:`box_signed_distance`): positive = the boxes are apart (the Euclidean
  gap), negative = they overlap (minus the penetration depth: the length of the shortest translation that
  separates them), zero = touching. It is the signed distance from the origin to the Minkowski
  difference ``A + (-B)`` (the set of ``a - b``), which contains the origin iff the boxes intersect.
* **Box overlap** (:func:`boxes_overlap`): a boolean separating-axis test on (centre, heading, size), much
  cheaper than the signed distance where only "do they touch" matters; touching counts as overlapping.
* **Road-edge signed distance** (:func:`signed_distance_to_polylines`): road edges are oriented with the
  road on their left (port) side (the WOMD convention). By default the sign follows WOSAC: **positive =
  off-road** (right of the nearest edge), negative = on the road. Pass ``inside_positive=True`` to get
  the training-loss convention (on the road positive); it is exactly the negation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from prosim.errors import ProsimError

#: Value given to box pairs that are skipped (self pairs, invalid agents, beyond the cut-off). It is the
#: WOSAC ``EXTREMELY_LARGE_DISTANCE`` (``interaction_features.py`` / ``map_metric_features.py``).
FAR_DISTANCE = 1e10

#: WOSAC rounded boxes: each side shrinks by ``s = factor / 2 * min(length, width)`` and the core is
#: inflated by a disc of radius ``s`` (``interaction_features.CORNER_ROUNDING_FACTOR = 0.7``).
CORNER_ROUNDING_FACTOR = 0.7

#: WOSAC road-edge lookup multiplies the vertical offset by 3 before picking the nearest segment
#: (``map_metric_features._Z_STRETCH_FACTOR``), so edges of over/underpasses are not chosen.
Z_STRETCH = 3.0

#: A road-edge polyline is cyclic if its first and last points are closer than 1 m (squared distance
#: < 1 m², 3-D; ``map_metric_features._CYCLIC_MAP_FEATURE_TOLERANCE_M2``).
CYCLIC_TOLERANCE_M2 = 1.0

_EPS = 1e-12


def _cross2(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _dot2(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def _safe_norm(v: torch.Tensor) -> torch.Tensor:
    """Euclidean norm over the last axis with a finite gradient at 0."""
    return torch.sqrt(torch.clamp_min((v * v).sum(-1), _EPS))


def box_corners(
    center: torch.Tensor, heading: torch.Tensor, length: torch.Tensor, width: torch.Tensor
) -> torch.Tensor:
    """Corners of oriented boxes.

    Args:
        center: ``[..., 2]`` box centres (metres).
        heading: ``[...]`` yaw (radians, counter-clockwise from +x).
        length, width: ``[...]`` box extents (metres) along / across the heading.

    Returns:
        ``[..., 4, 2]`` corners counter-clockwise: front-left, rear-left, rear-right, front-right.
    """
    c, s = torch.cos(heading), torch.sin(heading)
    hl, hw = 0.5 * length, 0.5 * width
    # local corner offsets (front-left, rear-left, rear-right, front-right): counter-clockwise
    lx = torch.stack([hl, -hl, -hl, hl], dim=-1)
    ly = torch.stack([hw, hw, -hw, -hw], dim=-1)
    c, s = c[..., None], s[..., None]
    x = center[..., 0:1] + c * lx - s * ly
    y = center[..., 1:2] + s * lx + c * ly
    return torch.stack([x, y], dim=-1)


def boxes_overlap(
    center_a: torch.Tensor,
    heading_a: torch.Tensor,
    size_a: torch.Tensor,
    center_b: torch.Tensor,
    heading_b: torch.Tensor,
    size_b: torch.Tensor,
) -> torch.Tensor:
    """Whether oriented boxes overlap (separating-axis test on the four box axes), broadcast.

    Args:
        center_a, center_b: ``[..., 2]`` metres. heading_a, heading_b: ``[...]`` radians.
        size_a, size_b: ``[..., 2]`` (length, width) metres.
    Returns:
        ``[...]`` bool; touching boxes count as overlapping.
    """
    d = center_b - center_a
    ca, sa = torch.cos(heading_a), torch.sin(heading_a)
    cb, sb = torch.cos(heading_b), torch.sin(heading_b)
    c = (ca * cb + sa * sb).abs()  # |cos(h_b - h_a)|
    s = (ca * sb - sa * cb).abs()  # |sin(h_b - h_a)|
    la, wa = 0.5 * size_a[..., 0], 0.5 * size_a[..., 1]
    lb, wb = 0.5 * size_b[..., 0], 0.5 * size_b[..., 1]
    # |d| projected on a's axes, then on b's axes
    da_l = (d[..., 0] * ca + d[..., 1] * sa).abs()
    da_w = (-d[..., 0] * sa + d[..., 1] * ca).abs()
    db_l = (d[..., 0] * cb + d[..., 1] * sb).abs()
    db_w = (-d[..., 0] * sb + d[..., 1] * cb).abs()
    return (
        (da_l <= la + lb * c + wb * s)
        & (da_w <= wa + lb * s + wb * c)
        & (db_l <= lb + la * c + wa * s)
        & (db_w <= wb + la * s + wa * c)
    )


def _point_segment_distance(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Distance from points ``p`` to segments ``[a, b]`` (broadcast ``[..., 2]`` -> ``[...]``)."""
    ab = b - a
    t = _dot2(p - a, ab) / torch.clamp_min(_dot2(ab, ab), _EPS)
    closest = a + torch.clamp(t, 0.0, 1.0)[..., None] * ab
    return _safe_norm(p - closest)


def box_signed_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Signed distance between convex polygons (e.g. oriented boxes), batched.

    The signed distance from the origin to the Minkowski difference ``D = A + (-B)``:

    * origin outside ``D`` (the polygons are apart): the distance from the origin to ``D``'s boundary.
      Every boundary edge of ``D`` is a vertex of one polygon minus an edge of the other, so it is the
      minimum over the ``2·P·Q`` candidate segments ``a_i - [b_j, b_j+1]`` and ``[a_i, a_i+1] - b_j``
      (all of which lie inside ``D``), i.e. the minimum vertex-to-edge distance.
    * origin inside ``D`` (overlap): minus the distance to the nearest supporting line of ``D``'s edges,
      whose outward normals are the edge normals of ``A`` and of ``-B``; this is the separating-axis
      maximum, ``max_n (min_j n·b_j - max_i n·a_i)`` over the edge normals ``n`` of both polygons.

    Args:
        a: ``[..., P, 2]`` vertices of convex polygons, counter-clockwise (as from :func:`box_corners`).
        b: ``[..., Q, 2]`` vertices of convex polygons, counter-clockwise. Leading dims broadcast.

    Returns:
        ``[...]`` signed distance in metres: > 0 apart, < 0 overlapping (= -penetration depth).
        Differentiable in the vertices.
    """
    a_next = torch.roll(a, -1, dims=-2)
    b_next = torch.roll(b, -1, dims=-2)

    # -- separating-axis value along the outward edge normals of both polygons ------------------------
    def axis_separation(p: torch.Tensor, p_next: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        edge = p_next - p  # [..., P, 2]
        normal = torch.stack([edge[..., 1], -edge[..., 0]], dim=-1)  # outward for CCW
        length = torch.sqrt((normal * normal).sum(-1))
        unit = normal / torch.clamp_min(length, 1e-9)[..., None]
        # separation of q from p along each normal: min_j n·(q_j - p_i)
        sep = (unit[..., :, None, :] * (q[..., None, :, :] - p[..., :, None, :])).sum(-1).amin(-1)
        return torch.where(length > 1e-9, sep, torch.full_like(sep, -math.inf))

    sat = torch.maximum(axis_separation(a, a_next, b).amax(-1), axis_separation(b, b_next, a).amax(-1))

    # -- Euclidean distance when apart: min vertex-to-edge distance -----------------------------------
    d_ab = _point_segment_distance(a[..., :, None, :], b[..., None, :, :], b_next[..., None, :, :])
    d_ba = _point_segment_distance(b[..., :, None, :], a[..., None, :, :], a_next[..., None, :, :])
    apart = torch.minimum(d_ab.flatten(-2).amin(-1), d_ba.flatten(-2).amin(-1))

    # sat == -inf only when both polygons are degenerate (points): their distance is the point distance
    return torch.where((sat > 0) | torch.isinf(sat), apart, sat)


def rounding_radius(
    length: torch.Tensor, width: torch.Tensor, factor: float = CORNER_ROUNDING_FACTOR
) -> torch.Tensor:
    """WOSAC corner-rounding radius ``s = factor / 2 · min(length, width)`` (``[...]``, metres)."""
    return 0.5 * factor * torch.minimum(length, width)


def rounded_box_signed_distance(
    center_a: torch.Tensor,
    heading_a: torch.Tensor,
    length_a: torch.Tensor,
    width_a: torch.Tensor,
    center_b: torch.Tensor,
    heading_b: torch.Tensor,
    length_b: torch.Tensor,
    width_b: torch.Tensor,
    factor: float = CORNER_ROUNDING_FACTOR,
) -> torch.Tensor:
    """Signed distance between WOSAC rounded boxes (``[...]`` metres, > 0 apart, < 0 overlapping).

    Each box is shrunk by ``s = factor/2·min(L, W)`` on every side (core ``L-2s`` by ``W-2s``) and then
    inflated by a disc of radius ``s``, so ``d = sd(core_a, core_b) - s_a - s_b``
    (``interaction_features.compute_distance_to_nearest_object``). Arguments as :func:`box_corners`.
    """
    s_a = rounding_radius(length_a, width_a, factor)
    s_b = rounding_radius(length_b, width_b, factor)
    ca = box_corners(center_a, heading_a, length_a - 2 * s_a, width_a - 2 * s_a)
    cb = box_corners(center_b, heading_b, length_b - 2 * s_b, width_b - 2 * s_b)
    return box_signed_distance(ca, cb) - s_a - s_b


def pairwise_box_signed_distance(
    center: torch.Tensor,
    heading: torch.Tensor,
    length: torch.Tensor,
    width: torch.Tensor,
    valid: torch.Tensor | None = None,
    *,
    query: torch.Tensor | Sequence[int] | None = None,
    cutoff: float | None = None,
    rounded: bool = False,
    far_value: float = FAR_DISTANCE,
) -> torch.Tensor:
    """Signed distances between every query box and every box, with a spatial cut-off.

    Box work is done only for pairs that can be within ``cutoff``: a pair is skipped when the lower
    bound ``|c_q - c_n| - (L_q + W_q)/2 - (L_n + W_n)/2`` (centre distance minus the half-perimeter
    bound on each box's reach) exceeds ``cutoff``, so every skipped pair truly has a distance above
    ``cutoff``. The cheap centre-distance test is ``O(Q·N)``; the box-pair work is ``O(#near pairs)``
    (gathered with ``nonzero``), so it stays sub-quadratic in practice. Gradients flow to the computed
    pairs.

    Args:
        center: ``[..., N, 2]`` box centres; heading, length, width: ``[..., N]``.
        valid: ``[..., N]`` bool; pairs with an invalid box get ``far_value``. None = all valid.
        query: ``[Q]`` indices of the boxes giving the rows (default all ``N``, then ``Q = N``).
        cutoff: metres; None computes every valid pair.
        rounded: use WOSAC rounded boxes (:func:`rounded_box_signed_distance`) instead of plain boxes.
        far_value: value for self pairs, invalid pairs and pairs beyond the cut-off.

    Returns:
        ``[..., Q, N]`` signed distances (metres; > 0 apart, < 0 overlap).
    """
    n = center.shape[-2]
    if query is None:
        q_idx = torch.arange(n, device=center.device)
    else:
        q_idx = torch.as_tensor(query, dtype=torch.long, device=center.device).reshape(-1)
    if valid is None:
        valid = torch.ones(center.shape[:-1], dtype=torch.bool, device=center.device)
    if rounded:
        s = rounding_radius(length, width)
        corners = box_corners(center, heading, length - 2 * s, width - 2 * s)
    else:
        s = torch.zeros_like(length)
        corners = box_corners(center, heading, length, width)
    cq = center[..., q_idx, :]
    with torch.no_grad():
        near = valid[..., q_idx, None] & valid[..., None, :]
        near = near & (q_idx[:, None] != torch.arange(n, device=center.device)[None, :])
        if cutoff is not None:
            reach = 0.5 * (length + width)
            lower = (
                torch.linalg.vector_norm(cq[..., :, None, :] - center[..., None, :, :], dim=-1)
                - reach[..., q_idx, None]
                - reach[..., None, :]
            )
            near = near & (lower <= cutoff)
        idx = near.nonzero(as_tuple=True)
    lead, qi, ni = idx[:-2], idx[-2], idx[-1]
    rows = q_idx[qi]
    sd = box_signed_distance(corners[(*lead, rows)], corners[(*lead, ni)])
    sd = sd - s[(*lead, rows)] - s[(*lead, ni)]
    out = torch.full(near.shape, far_value, dtype=center.dtype, device=center.device)
    return out.index_put(idx, sd)


# ------------------------------------------------------------------------------------------------------
# Road edges
# ------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RoadEdgeSegments:
    """Road-edge polylines flattened into segments, with each segment's neighbours for the sign rules.

    Built by :meth:`from_polylines`. All tensors have ``S`` rows (one per real segment).

    Attributes:
        start, end: ``[S, 3]`` segment end points (x, y, z), metres.
        prev_start, prev_end: ``[S, 2]`` the previous segment (xy); meaningful where ``has_prev``.
        next_start, next_end: ``[S, 2]`` the next segment (xy); meaningful where ``has_next``.
        has_prev, has_next: ``[S]`` bool, whether the neighbour's sign is consulted (WOSAC rules, below).
        convex_prev: ``[S]`` bool, ``cross(prev_dir, dir) > 0`` (the corner before the segment is convex).
        convex_next: ``[S]`` bool, ``cross(dir, next_dir) > 0``.
        polyline: ``[S]`` long, index of the source polyline (after dropping polylines with < 2 points).
    """

    start: torch.Tensor
    end: torch.Tensor
    prev_start: torch.Tensor
    prev_end: torch.Tensor
    next_start: torch.Tensor
    next_end: torch.Tensor
    has_prev: torch.Tensor
    has_next: torch.Tensor
    convex_prev: torch.Tensor
    convex_next: torch.Tensor
    polyline: torch.Tensor

    @property
    def num_segments(self) -> int:
        return int(self.start.shape[0])

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> RoadEdgeSegments:
        def mv(t: torch.Tensor) -> torch.Tensor:
            return t.to(device=device, dtype=dtype) if t.is_floating_point() else t.to(device=device)

        return RoadEdgeSegments(**{k: mv(getattr(self, k)) for k in self.__dataclass_fields__})

    def select(self, rows: torch.Tensor) -> RoadEdgeSegments:
        """The subset of segments ``rows`` (indices or a bool mask), neighbour data carried along."""
        return RoadEdgeSegments(**{k: getattr(self, k)[rows] for k in self.__dataclass_fields__})

    @classmethod
    def from_polylines(
        cls,
        polylines: Sequence[np.ndarray],
        *,
        wosac_padding_quirk: bool = True,
        dtype: torch.dtype = torch.float32,
    ) -> RoadEdgeSegments:
        """Flatten polylines ``[n_i, 2|3]`` (road on the left) into segments.

        Sign rules (WOSAC ``map_metric_features._compute_signed_distance_to_polylines``): a point whose
        projection falls before a segment's start (``t < 0``) takes ``max(n, n_prev)`` if the corner is
        convex else ``min(n, n_prev)``; after the end (``t > 1``) the same with the next segment; here
        ``n = sign(cross(p - a, b - a))``. Cyclic polylines (first/last point within 1 m) wrap around.

        With ``wosac_padding_quirk`` (default, for bit-exact agreement with Waymo's code) the wrap-around
        only applies to cyclic polylines of maximal length, since WOSAC takes neighbours by index in a
        zero-padded array: at the ends of every other polyline the sign is just ``n``. With
        ``wosac_padding_quirk=False`` every cyclic polyline wraps around (the geometrically right rule).
        Polylines with fewer than 2 points are dropped.
        """
        kept = []
        for pl in polylines:
            arr = np.asarray(pl, dtype=np.float64)
            if arr.ndim != 2 or arr.shape[1] not in (2, 3):
                raise ProsimError(
                    f"road-edge polyline has shape {list(arr.shape)}; expected [n, 2|3]", field="map.points"
                )
            if arr.shape[1] == 2:
                arr = np.concatenate([arr, np.zeros((arr.shape[0], 1))], axis=1)
            if arr.shape[0] >= 2:
                kept.append(arr)
        max_len = max((p.shape[0] for p in kept), default=0)
        starts, ends, pst, pen, nst, nen, hp, hn, pid = [], [], [], [], [], [], [], [], []
        for i, p in enumerate(kept):
            k = p.shape[0] - 1
            cyclic = float(((p[0] - p[-1]) ** 2).sum()) < CYCLIC_TOLERANCE_M2
            wrap = cyclic and (p.shape[0] == max_len or not wosac_padding_quirk)
            a, b = p[:-1], p[1:]
            prev = np.arange(k) - 1
            nxt = np.arange(k) + 1
            has_prev = prev >= 0
            has_next = nxt < k
            if wrap:
                prev[0], has_prev[0] = k - 1, k > 1
                nxt[-1], has_next[-1] = 0, k > 1
            prev = np.clip(prev, 0, k - 1)
            nxt = np.clip(nxt, 0, k - 1)
            starts.append(a), ends.append(b)
            pst.append(a[prev, :2]), pen.append(b[prev, :2])
            nst.append(a[nxt, :2]), nen.append(b[nxt, :2])
            hp.append(has_prev), hn.append(has_next)
            pid.append(np.full(k, i))

        def cat(parts: list[np.ndarray], width: int) -> torch.Tensor:
            arr = np.concatenate(parts, 0) if parts else np.zeros((0, width))
            return torch.as_tensor(arr, dtype=dtype)

        start, end = cat(starts, 3), cat(ends, 3)
        ps, pe, ns, ne = cat(pst, 2), cat(pen, 2), cat(nst, 2), cat(nen, 2)
        d = end[:, :2] - start[:, :2]
        convex_prev = _cross2(pe - ps, d) > 0
        convex_next = _cross2(d, ne - ns) > 0
        has_prev = torch.as_tensor(np.concatenate(hp) if hp else np.zeros(0, bool))
        has_next = torch.as_tensor(np.concatenate(hn) if hn else np.zeros(0, bool))
        polyline = torch.as_tensor(np.concatenate(pid) if pid else np.zeros(0, np.int64), dtype=torch.long)
        return cls(start, end, ps, pe, ns, ne, has_prev, has_next, convex_prev, convex_next, polyline)


def _nearest_segments(
    p: torch.Tensor, seg: RoadEdgeSegments, z_stretch: float, chunk: int, prune: bool, max_pairs: int
) -> torch.Tensor:
    """Index ``[K]`` of each point's nearest segment by the z-stretched 3-D point-segment distance.

    Points are grouped in chunks of ``chunk`` consecutive points; chunks are processed in blocks, each a
    dense ``[chunks, chunk, kept segments]`` computation (few large ops rather than many small ones).
    With ``prune``, a segment is kept for a chunk only if its 2-D distance to the chunk's bounding box is
    at most an upper bound on every chunk point's nearest distance (exact: skipped segments can never be
    the nearest). No gradient.
    """
    k_pts, n_seg = p.shape[0], seg.num_segments
    n_chunks = -(-k_pts // chunk)
    pad = n_chunks * chunk - k_pts
    pts = torch.cat([p, p[-1:].expand(pad, 3)]) if pad else p
    pts = pts.reshape(n_chunks, chunk, 3)
    a3, b3 = seg.start, seg.end
    ab3 = b3 - a3
    stretch = torch.tensor([1.0, 1.0, z_stretch], dtype=p.dtype, device=p.device)
    seg_lo = torch.minimum(a3[:, :2], b3[:, :2])
    seg_hi = torch.maximum(a3[:, :2], b3[:, :2])
    den = _dot2(ab3, ab3)
    den_safe = torch.where(den > 0, den, torch.ones_like(den))
    # 1) which segments each chunk must consider
    if prune:
        keep = torch.empty(n_chunks, n_seg, dtype=torch.bool, device=p.device)
        for c0 in range(0, n_chunks, 64):
            bp = pts[c0 : c0 + 64]  # [C, chunk, 3]
            lo, hi = bp[..., :2].amin(1), bp[..., :2].amax(1)  # [C, 2]
            zlo, zhi = bp[..., 2].amin(1), bp[..., 2].amax(1)  # [C]
            corners = torch.stack(
                [lo, torch.stack([lo[:, 0], hi[:, 1]], -1), hi, torch.stack([hi[:, 0], lo[:, 1]], -1)], 1
            )  # [C, 4, 2]
            dxy2 = ((corners[:, :, None, :] - a3[None, None, :, :2]) ** 2).sum(-1).amax(1)  # [C, S]
            dz = torch.maximum((zhi[:, None] - a3[None, :, 2]).abs(), (zlo[:, None] - a3[None, :, 2]).abs())
            upper2 = (dxy2 + (z_stretch * dz) ** 2).amin(1)  # [C]
            gap = torch.clamp_min(torch.maximum(seg_lo[None] - hi[:, None], lo[:, None] - seg_hi[None]), 0.0)
            keep[c0 : c0 + 64] = (gap**2).sum(-1) <= upper2[:, None] * (1 + 1e-5) + 1e-6
        counts = keep.sum(1)
    else:
        counts = torch.full((n_chunks,), n_seg, dtype=torch.long, device=p.device)
    # 2) dense [chunks, chunk, K] blocks over chunks of similar K, within the pair budget
    by_count = torch.argsort(counts)
    counts_sorted = counts[by_count].tolist()
    best = torch.empty(n_chunks, chunk, dtype=torch.long, device=p.device)
    g0 = 0
    while g0 < n_chunks:
        g1 = g0 + 1
        while g1 < n_chunks and (g1 + 1 - g0) * chunk * counts_sorted[g1] <= max_pairs:
            g1 += 1
        rows = by_count[g0:g1]
        kmax = max(1, counts_sorted[g1 - 1])
        if prune:
            # kept segment ids in ascending order (ties resolve to the lowest id, like a global argmin)
            kidx = torch.argsort((~keep[rows]).to(torch.int8), dim=1, stable=True)[:, :kmax]
            kval = torch.arange(kmax, device=p.device)[None] < counts[rows][:, None]
        else:
            kidx = torch.arange(n_seg, device=p.device)[None].expand(len(rows), n_seg)
            kval = torch.ones_like(kidx, dtype=torch.bool)
        bp = pts[rows]  # [C, chunk, 3]
        a, ab = a3[kidx][:, None], ab3[kidx][:, None]  # [C, 1, K, 3]
        ap = bp[:, :, None, :] - a  # [C, chunk, K, 3]
        t = torch.where(den[kidx][:, None] > 0, _dot2(ap, ab) / den_safe[kidx][:, None], 0.0)
        off = (ap - ab * torch.clamp(t, 0.0, 1.0)[..., None]) * stretch
        d3 = (off * off).sum(-1)
        d3 = torch.where(kval[:, None, :], d3, math.inf)
        best[rows] = torch.gather(kidx, 1, d3.argmin(-1))
        g0 = g1
    return best.reshape(-1)[:k_pts]


def _signed_distance_to(p: torch.Tensor, seg: RoadEdgeSegments, best: torch.Tensor) -> torch.Tensor:
    """WOSAC signed 2-D distance ``[K]`` of points ``p`` ``[K, 3]`` to their chosen segments ``best``."""

    def pick(x: torch.Tensor) -> torch.Tensor:  # x[best]; index_select is several times faster on CPU
        return x.index_select(0, best)

    a, b = pick(seg.start)[:, :2], pick(seg.end)[:, :2]
    p2 = p[:, :2]
    ap, ab = p2 - a, b - a
    den = _dot2(ab, ab)
    t = torch.where(
        den > 0, _dot2(ap, ab) / torch.where(den > 0, den, torch.ones_like(den)), torch.zeros_like(den)
    )
    n = torch.sign(_cross2(ap, ab))
    d2 = _safe_norm(ap - ab * torch.clamp(t, 0.0, 1.0)[..., None])
    ps, pe = pick(seg.prev_start), pick(seg.prev_end)
    ns, ne = pick(seg.next_start), pick(seg.next_end)
    n_prev = torch.sign(_cross2(p2 - ps, pe - ps))
    n_next = torch.sign(_cross2(p2 - ns, ne - ns))
    before = torch.where(pick(seg.convex_prev), torch.maximum(n, n_prev), torch.minimum(n, n_prev))
    after = torch.where(pick(seg.convex_next), torch.maximum(n, n_next), torch.minimum(n, n_next))
    sign = torch.where(
        (t < 0) & pick(seg.has_prev), before, torch.where((t > 1) & pick(seg.has_next), after, n)
    )
    return sign * d2


def _spread_bits(v: torch.Tensor) -> torch.Tensor:
    """Insert a zero bit between each of the low 16 bits of ``v`` (int64)."""
    v = (v | (v << 8)) & 0x00FF00FF
    v = (v | (v << 4)) & 0x0F0F0F0F
    v = (v | (v << 2)) & 0x33333333
    return (v | (v << 1)) & 0x55555555


def morton_order(xy: torch.Tensor, cell: float = 0.5) -> torch.Tensor:
    """Permutation sorting points ``[K, 2]`` along a Z-order curve (``cell`` metres), for compact chunks."""
    with torch.no_grad():
        q = torch.floor((xy - xy.amin(0)) / cell).to(torch.int64).clamp(0, (1 << 16) - 1)
        return torch.argsort(_spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << 1))


def signed_distance_to_polylines(
    points: torch.Tensor,
    segments: RoadEdgeSegments,
    *,
    z_stretch: float = Z_STRETCH,
    inside_positive: bool = False,
    chunk: int = 128,
    prune: bool = True,
    max_pairs: int = 4_000_000,
) -> torch.Tensor:
    """Signed 2-D distance of points to road-edge polylines (WOSAC rules), batched and chunked.

    For each point the nearest segment is chosen by the 3-D distance with the vertical offset multiplied
    by ``z_stretch`` (WOSAC: 3; ignored for 2-D points), and the **2-D** distance to it is returned with
    the sign rules of :meth:`RoadEdgeSegments.from_polylines`.

    Pruning (exact): points are sorted along a Z-order curve and processed in chunks of ``chunk``
    points. For a chunk, a segment whose 2-D distance to the chunk's bounding box exceeds an upper bound
    on every point's nearest-segment distance can never be the nearest one and is skipped.

    Args:
        points: ``[..., 2|3]`` query points (metres).
        segments: road edges from :meth:`RoadEdgeSegments.from_polylines` (same device/dtype).
        z_stretch: vertical weight in the nearest-segment search.
        inside_positive: False (default, WOSAC): > 0 off-road (right of the edge), < 0 on the road.
            True (training losses): on the road > 0; the exact negation.
        chunk: points per chunk (the pruning granularity).
        prune: skip segments that cannot be the nearest (exact; disable to brute-force).
        max_pairs: bound on the (point, segment) pairs evaluated at once (memory ~ 40 bytes each).

    Returns:
        ``[...]`` signed distances in metres; ``+FAR_DISTANCE`` (WOSAC sign) when there are no segments.
    """
    shape = points.shape[:-1]
    if points.shape[-1] == 2:
        points = torch.cat([points, torch.zeros_like(points[..., :1])], dim=-1)
        z_stretch = 1.0
    flat = points.reshape(-1, 3)
    if segments.num_segments == 0 or flat.shape[0] == 0:
        out = torch.full((flat.shape[0],), FAR_DISTANCE, dtype=points.dtype, device=points.device)
        out = out + 0 * flat.sum(-1)
        return (-out if inside_positive else out).reshape(shape)
    order = morton_order(flat[:, :2]) if prune else None
    if order is not None:
        flat = flat[order]
    with torch.no_grad():
        best = _nearest_segments(flat.detach(), segments, z_stretch, chunk, prune, max_pairs)
    out = _signed_distance_to(flat, segments, best)
    if order is not None:
        out = torch.empty_like(out).index_put((order,), out)
    return (-out if inside_positive else out).reshape(shape)


def signed_distance_field(
    segments: RoadEdgeSegments,
    lo: tuple[float, float],
    shape: tuple[int, int],
    cell: float,
    band: float,
    piece: float = 2.0,
) -> torch.Tensor:
    """Signed 2-D distance to the road edges (WOSAC sign: > 0 off-road) at the centres of a grid.

    Cell ``(i, j)`` is the point ``lo + (j, i) * cell``. Within ``band`` metres of an edge the value is
    :func:`signed_distance_to_polylines`' (2-D), computed only for the (cell, segment) pairs near each
    segment: every segment is cut into pieces of at most ``piece`` metres and each piece is compared with the
    cells that can lie within ``band`` of it (a disc around its middle), so the nearest segment of every cell
    within ``band`` is found exactly. A cell farther away takes the sign of the nearest in-band cell (no edge lies between them)
    and the magnitude ``band`` plus its grid distance to that cell (an upper bound; the true value is at
    least ``band``), or ``-band`` when no cell is within the band.

    Args:
        segments: road edges (2-D or 3-D; only x, y are used). lo: scene-frame (x, y) of cell (0, 0), metres.
        shape: ``(rows ny, columns nx)``. cell: metres per cell. band: metres of exact values.
    Returns:
        ``[ny, nx]`` float32 metres.
    """
    from scipy import ndimage

    ny, nx = int(shape[0]), int(shape[1])
    dtype = torch.float32
    lo_t = torch.tensor(lo, dtype=dtype)
    far = torch.full((ny * nx,), -float(band), dtype=dtype)
    if segments.num_segments == 0 or nx * ny == 0:
        return far.reshape(ny, nx)
    a = segments.start[:, :2].to(dtype)
    b = segments.end[:, :2].to(dtype)
    length = torch.linalg.vector_norm(b - a, dim=-1)
    n_piece = torch.clamp(torch.ceil(length / piece), min=1).long()
    seg_of = torch.repeat_interleave(torch.arange(a.shape[0]), n_piece)
    first = torch.cumsum(n_piece, 0) - n_piece
    k = torch.arange(seg_of.shape[0]) - first[seg_of]
    mid = a[seg_of] + (b - a)[seg_of] * ((k + 0.5) / n_piece[seg_of]).unsqueeze(-1)
    longest = float((length / n_piece).max())
    # the cells whose centres can lie within ``band`` of a piece: a disc around the cell nearest its middle
    # (that cell's centre is at most half a cell diagonal from the middle)
    radius = (0.5 * longest + band) / cell + 0.5 * math.sqrt(2.0)
    half = int(math.ceil(radius))
    off = torch.arange(-half, half + 1)
    off_grid = torch.stack(torch.meshgrid(off, off, indexing="xy"), -1).reshape(-1, 2)  # (column, row)
    off_grid = off_grid[off_grid.square().sum(-1) <= radius * radius]  # [O, 2]
    # on a grid padded by ``half`` cells every window lies inside it (no bounds checks); cropped below
    pad_nx = nx + 2 * half
    # (a piece off the grid is moved onto its border: the grid cells near it are no farther from there)
    centre = torch.round((mid - lo_t) / cell).long().clamp_min(0)  # [P, 2] (column, row)
    centre = torch.minimum(centre, torch.tensor([nx - 1, ny - 1]))
    # every (piece, cell) pair at once, in the piece's segment's terms: p - a = base + off * cell
    a_p, ab_p = a[seg_of], (b - a)[seg_of]  # [P, 2]
    base = lo_t + cell * centre.to(dtype) - a_p  # [P, 2]
    off_m = cell * off_grid.to(dtype)  # [O, 2]
    den = torch.clamp_min(_dot2(ab_p, ab_p), _EPS)  # [P]
    t = ((_dot2(base, ab_p)[:, None] + ab_p @ off_m.T) / den[:, None]).clamp(0.0, 1.0)  # [P, O]
    rx = base[:, None, 0] + off_m[None, :, 0] - t * ab_p[:, None, 0]
    ry = base[:, None, 1] + off_m[None, :, 1] - t * ab_p[:, None, 1]
    dist2 = rx.square() + ry.square()  # [P, O]
    # the nearest segment of every padded cell, by scatter-min over all (piece, cell) pairs: pairs beyond
    # ``band`` take the sentinels inf / ``none`` (no boolean indexing: on a large map its nonzero calls
    # cost more than the arithmetic)
    near = dist2 <= band * band
    flat_centre = (centre[:, 1] + half) * pad_nx + centre[:, 0] + half  # [P]
    flat_pad = (flat_centre[:, None] + (off_grid[:, 1] * pad_nx + off_grid[:, 0])[None, :]).reshape(-1)
    dist = torch.where(near, dist2.sqrt(), torch.full_like(dist2, math.inf)).reshape(-1)
    size_pad = (ny + 2 * half) * pad_nx
    best_d = torch.full((size_pad,), math.inf, dtype=dtype).scatter_reduce(0, flat_pad, dist, "amin")
    none = segments.num_segments
    is_min = near.reshape(-1) & (dist <= best_d.index_select(0, flat_pad))  # (faster than [flat_pad])
    pair_seg = torch.where(
        is_min.view_as(near), seg_of[:, None], torch.full_like(flat_pad.view_as(near), none)
    )
    best = torch.full((size_pad,), none, dtype=torch.long)
    best = best.scatter_reduce(0, flat_pad, pair_seg.reshape(-1), "amin")  # ties: the lowest segment id
    best = best.view(ny + 2 * half, pad_nx)[half : half + ny, half : half + nx].reshape(-1)
    in_band = best < none
    if not bool(in_band.any()):
        return far.reshape(ny, nx)
    cells = torch.nonzero(in_band)[:, 0]
    pts = lo_t + cell * torch.stack([cells % nx, cells // nx], -1).to(dtype)
    seg32 = segments.to(dtype=dtype)
    value = far.clone()
    value[cells] = _signed_distance_to(
        torch.cat([pts, torch.zeros_like(pts[:, :1])], -1), seg32, best.index_select(0, cells)
    )
    band_mask = in_band.reshape(ny, nx).numpy()
    if not band_mask.all():
        grid_dist, (ri, ci) = ndimage.distance_transform_edt(~band_mask, return_indices=True)
        nearest = torch.as_tensor(ri * nx + ci).reshape(-1)
        sign = torch.sign(value.index_select(0, nearest))
        sign = torch.where(sign == 0, torch.ones_like(sign), sign)
        far_value = sign * (band + cell * torch.as_tensor(grid_dist, dtype=dtype).reshape(-1))
        value = torch.where(in_band, value, far_value)
    return value.reshape(ny, nx)
