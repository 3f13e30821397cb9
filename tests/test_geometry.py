"""prosim.geometry: box signed distances and road-edge signed distances against shapely."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from shapely.geometry import MultiLineString, Point, Polygon

from prosim.geometry import (
    FAR_DISTANCE,
    RoadEdgeSegments,
    box_corners,
    box_signed_distance,
    boxes_overlap,
    pairwise_box_signed_distance,
    rounded_box_signed_distance,
    rounding_radius,
    signed_distance_field,
    signed_distance_to_polylines,
)


def _random_boxes(n: int, seed: int, spread: float = 8.0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    c = torch.rand(n, 2, 2, generator=g, dtype=torch.float64) * spread
    h = (torch.rand(n, 2, generator=g, dtype=torch.float64) - 0.5) * 2 * np.pi
    length = torch.rand(n, 2, generator=g, dtype=torch.float64) * 5 + 0.5
    width = torch.rand(n, 2, generator=g, dtype=torch.float64) * 2 + 0.3
    return c, h, length, width


def _penetration_brute_force(a: np.ndarray, b: np.ndarray, n_dirs: int = 7200) -> float:
    """Minimum translation distance separating convex polygons, by sampling directions."""
    th = np.linspace(0, 2 * np.pi, n_dirs, endpoint=False)
    d = np.stack([np.cos(th), np.sin(th)], 1)
    need = (a @ d.T).max(0) - (b @ d.T).min(0)  # shift b by t*d, t >= need separates them
    return float(need.min())


def test_box_corners_counter_clockwise_and_extent() -> None:
    c = box_corners(torch.tensor([1.0, 2.0]), torch.tensor(np.pi / 2), torch.tensor(4.0), torch.tensor(2.0))
    poly = Polygon(c.numpy())
    assert poly.exterior.is_ccw
    assert poly.area == pytest.approx(8.0)
    # heading +y: the front-left corner is at (centre.x - w/2, centre.y + l/2)
    assert c[0].tolist() == pytest.approx([0.0, 4.0], abs=1e-6)


def test_box_signed_distance_matches_shapely_and_brute_force() -> None:
    c, h, length, width = _random_boxes(600, seed=1)
    corners = box_corners(c, h, length, width)
    sd = box_signed_distance(corners[:, 0], corners[:, 1]).numpy()
    n_apart = n_overlap = 0
    for i in range(len(sd)):
        a, b = corners[i, 0].numpy(), corners[i, 1].numpy()
        pa, pb = Polygon(a), Polygon(b)
        if pa.intersection(pb).area > 1e-9:
            n_overlap += 1
            pen = _penetration_brute_force(a, b)
            # exact minimum over edge normals <= sampled minimum, and close to it
            assert -sd[i] <= pen + 1e-9
            assert -sd[i] == pytest.approx(pen, abs=5e-3)
        else:
            n_apart += 1
            assert sd[i] == pytest.approx(pa.distance(pb), abs=1e-9)
    assert n_apart > 100 and n_overlap > 50


def test_box_signed_distance_is_antisymmetric_free_and_differentiable() -> None:
    c, h, length, width = _random_boxes(40, seed=2, spread=4.0)
    c.requires_grad_(True)
    h.requires_grad_(True)
    corners = box_corners(c, h, length, width)
    ab = box_signed_distance(corners[:, 0], corners[:, 1])
    ba = box_signed_distance(corners[:, 1], corners[:, 0])
    assert torch.allclose(ab, ba, atol=1e-9)  # the signed distance is symmetric
    ab.sum().backward()
    assert torch.isfinite(c.grad).all() and torch.isfinite(h.grad).all()
    assert (c.grad.abs().sum(-1) > 0).all()
    # two separated unit squares along x: d/dx of the gap is +-1
    x = torch.tensor([3.0], dtype=torch.float64, requires_grad=True)
    a = box_corners(
        torch.zeros(2, dtype=torch.float64),
        torch.tensor(0.0, dtype=torch.float64),
        torch.tensor(1.0, dtype=torch.float64),
        torch.tensor(1.0, dtype=torch.float64),
    )
    b = box_corners(
        torch.stack([x[0], torch.tensor(0.0, dtype=torch.float64)]),
        torch.tensor(0.0, dtype=torch.float64),
        torch.tensor(1.0, dtype=torch.float64),
        torch.tensor(1.0, dtype=torch.float64),
    )
    d = box_signed_distance(a, b)
    d.backward()
    assert d.item() == pytest.approx(2.0)
    assert x.grad.item() == pytest.approx(1.0)


def test_rounded_box_distance_matches_shapely_buffer() -> None:
    c, h, length, width = _random_boxes(300, seed=3, spread=12.0)
    d = rounded_box_signed_distance(
        c[:, 0], h[:, 0], length[:, 0], width[:, 0], c[:, 1], h[:, 1], length[:, 1], width[:, 1]
    ).numpy()
    s = rounding_radius(length, width)
    core = box_corners(c, h, length - 2 * s, width - 2 * s).numpy()
    checked = 0
    for i in range(len(d)):
        ra = Polygon(core[i, 0]).buffer(float(s[i, 0]), quad_segs=256)
        rb = Polygon(core[i, 1]).buffer(float(s[i, 1]), quad_segs=256)
        if ra.distance(rb) > 1e-3:
            assert d[i] == pytest.approx(ra.distance(rb), abs=2e-3)
            checked += 1
        else:
            assert d[i] < 2e-3
    assert checked > 100


def test_pairwise_cutoff_matches_dense_and_carries_gradients() -> None:
    g = torch.Generator().manual_seed(4)
    n = 30
    centre = (torch.rand(3, n, 2, generator=g, dtype=torch.float64) * 60).requires_grad_(True)
    heading = torch.rand(3, n, generator=g, dtype=torch.float64) * 6
    length = torch.full((3, n), 4.5, dtype=torch.float64)
    width = torch.full((3, n), 2.0, dtype=torch.float64)
    valid = torch.rand(3, n, generator=g) > 0.1
    dense = pairwise_box_signed_distance(centre, heading, length, width, valid)
    cut = pairwise_box_signed_distance(centre, heading, length, width, valid, cutoff=5.0)
    near = dense < 5.0
    assert torch.allclose(cut[near], dense[near])
    assert (cut[~near] > 5.0).all()
    eye = torch.eye(n, dtype=torch.bool).expand(3, n, n)
    assert (dense[eye] == FAR_DISTANCE).all()
    invalid = ~(valid[:, :, None] & valid[:, None, :])
    assert (dense[invalid] == FAR_DISTANCE).all()
    # brute force reference for a few pairs
    corners = box_corners(centre, heading, length, width)
    ref = box_signed_distance(corners[0, 1], corners[0, 2])
    if valid[0, 1] and valid[0, 2]:
        assert dense[0, 1, 2].item() == pytest.approx(ref.item())
    torch.clamp(cut, max=5.0).sum().backward()
    assert torch.isfinite(centre.grad).all()
    # query rows
    q = pairwise_box_signed_distance(centre, heading, length, width, valid, query=[3, 7])
    assert torch.equal(q, dense[:, [3, 7]])


def _star_polygon(seed: int, k: int = 40) -> np.ndarray:
    rng = np.random.default_rng(seed)
    ang = np.sort(rng.uniform(0, 2 * np.pi, k))
    r = rng.uniform(10, 30, k)
    return np.stack([r * np.cos(ang), r * np.sin(ang)], 1)


def test_road_edge_signed_distance_on_a_closed_nonconvex_road() -> None:
    pts = _star_polygon(5)
    poly = Polygon(pts)
    assert poly.exterior.is_ccw  # road inside = on the left of the edge
    seg = RoadEdgeSegments.from_polylines([np.concatenate([pts, pts[:1]])], dtype=torch.float64)
    q = np.random.default_rng(6).uniform(-40, 40, (3000, 2))
    sd = signed_distance_to_polylines(torch.tensor(q), seg).numpy()
    ref = np.array([poly.exterior.distance(Point(x)) * (-1.0 if poly.contains(Point(x)) else 1.0) for x in q])
    np.testing.assert_allclose(sd, ref, atol=1e-9)
    inside = signed_distance_to_polylines(torch.tensor(q), seg, inside_positive=True).numpy()
    np.testing.assert_allclose(inside, -sd)


def test_road_edge_distance_random_polylines_pruning_is_exact() -> None:
    rng = np.random.default_rng(7)
    pls = [
        np.cumsum(rng.normal(0, 2, (int(rng.integers(2, 80)), 3)) * [1, 1, 0], 0)
        + rng.uniform(-80, 80, 3) * [1, 1, 0]
        for _ in range(40)
    ]
    seg = RoadEdgeSegments.from_polylines(pls, dtype=torch.float64)
    q = torch.tensor(np.concatenate([rng.uniform(-90, 90, (500, 2)), np.zeros((500, 1))], 1))
    pruned = signed_distance_to_polylines(q, seg)
    brute = signed_distance_to_polylines(q, seg, prune=False)
    assert torch.equal(pruned, brute)
    ml = MultiLineString([p[:, :2] for p in pls])
    ref = np.array([ml.distance(Point(x)) for x in q[:300, :2].numpy()])
    np.testing.assert_allclose(pruned[:300].abs().numpy(), ref, atol=1e-9)


@pytest.mark.parametrize("cell", [1.0, 0.7])
def test_signed_distance_field_is_exact_within_the_band_and_keeps_the_sign_beyond(cell: float) -> None:
    rng = np.random.default_rng(3)
    # random walks (segments of 0.3-6 m, so some are cut into pieces) and one long straight edge
    pls = [
        np.cumsum(rng.normal(0, 2, (int(rng.integers(2, 60)), 2)), 0) + rng.uniform(-40, 40, 2)
        for _ in range(12)
    ] + [np.array([[-45.0, -30.0], [45.0, -30.0]])]
    seg = RoadEdgeSegments.from_polylines(pls)
    lo, shape = (-50.0, -40.0), (int(80 / cell), int(100 / cell))
    field = signed_distance_field(seg, lo, shape, cell, band=3.0)
    assert field.shape == shape and field.dtype == torch.float32
    ys, xs = torch.meshgrid(torch.arange(shape[0]), torch.arange(shape[1]), indexing="ij")
    pts = torch.stack([lo[0] + cell * xs, lo[1] + cell * ys], -1).to(torch.float32)
    ref = signed_distance_to_polylines(pts, seg)
    near = (ref.abs() <= 3.0 - 1e-3) & (ref != 0)  # WOSAC's sign is 0 in line with an open end's segment
    assert int(near.sum()) > 2000
    torch.testing.assert_close(field[near].abs(), ref[near].abs(), atol=1e-4, rtol=0)
    # the sign too, except where two segments are equally near and the WOSAC sign rule disagrees between
    # them (a vertex where a random walk crosses itself): there the two searches' rounding picks either
    same = (field[near] - ref[near]).abs() <= 1e-4
    assert float(same.float().mean()) > 0.995
    beyond = (ref.abs() > 3.0 + 1e-3) & (ref != 0)
    assert bool((field[beyond].abs() >= 3.0 - 1e-3).all())
    assert float((torch.sign(field[beyond]) == torch.sign(ref[beyond])).float().mean()) > 0.95
    # a grid that covers only part of the edges (the road guard's: around the agents) is exact in its band too
    part = signed_distance_field(seg, (-10.0, -12.0), (int(30 / cell), int(25 / cell)), cell, band=3.0)
    ys, xs = torch.meshgrid(torch.arange(part.shape[0]), torch.arange(part.shape[1]), indexing="ij")
    ref_part = signed_distance_to_polylines(
        torch.stack([-10.0 + cell * xs, -12.0 + cell * ys], -1).float(), seg
    )
    near_part = (ref_part.abs() <= 3.0 - 1e-3) & (ref_part != 0)
    assert int(near_part.sum()) > 100
    torch.testing.assert_close(part[near_part].abs(), ref_part[near_part].abs(), atol=1e-4, rtol=0)
    empty = signed_distance_field(RoadEdgeSegments.from_polylines([]), lo, (4, 5), cell, band=3.0)
    assert torch.equal(empty, torch.full((4, 5), -3.0))


def test_road_edge_sign_open_edge_and_z_stretch_overpass() -> None:
    # straight edge along +x: the road is on its left (+y side)
    edge = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [20.0, 0.0, 0.0]])
    seg = RoadEdgeSegments.from_polylines([edge])
    pts = torch.tensor([[5.0, 2.0, 0.0], [5.0, -3.0, 0.0], [15.0, -1.0, 0.0]])
    sd = signed_distance_to_polylines(pts, seg)
    assert sd.tolist() == pytest.approx([-2.0, 3.0, 1.0])
    # an overpass edge 8 m above, 1 m away in xy: the z stretch picks the ground-level edge
    over = np.array([[0.0, 1.5, 8.0], [20.0, 1.5, 8.0]])
    seg2 = RoadEdgeSegments.from_polylines([edge, over[::-1]])
    p = torch.tensor([[5.0, 2.0, 0.0]])
    assert signed_distance_to_polylines(p, seg2).item() == pytest.approx(-2.0)
    assert signed_distance_to_polylines(p, seg2, z_stretch=0.0).item() == pytest.approx(0.5)
    # 2-D points work too (no z)
    assert signed_distance_to_polylines(torch.tensor([[5.0, -3.0]]), seg).item() == pytest.approx(3.0)
    # differentiable in the query point: moving off-road increases the distance
    q = torch.tensor([[5.0, -3.0, 0.0]], requires_grad=True)
    signed_distance_to_polylines(q, seg).sum().backward()
    assert q.grad[0, :2].tolist() == pytest.approx([0.0, -1.0])


def test_road_edges_without_segments_are_far() -> None:
    seg = RoadEdgeSegments.from_polylines([np.zeros((1, 3))])  # a single point is dropped
    assert seg.num_segments == 0
    assert signed_distance_to_polylines(torch.zeros(4, 3), seg).eq(FAR_DISTANCE).all()


def test_boxes_overlap_axis_aligned_and_rotated() -> None:
    size = torch.tensor([4.0, 2.0])
    zero = torch.zeros(2)
    cases = [
        ((3.9, 0.0), 0.0, True),  # bumper to bumper, 0.1 m of overlap
        ((4.1, 0.0), 0.0, False),
        ((0.0, 1.9), 0.0, True),
        ((0.0, 2.1), 0.0, False),
        ((2.9, 0.0), math.pi / 2, True),  # b across a's nose: half-length 2 + half-width 1 = 3
        ((3.1, 0.0), math.pi / 2, False),
        ((2.9, 2.9), math.pi / 4, True),  # a's corner (2, 1) is 0.02 m inside b's rear edge
        ((3.0, 3.0), math.pi / 4, False),
    ]
    for (x, y), heading_b, expected in cases:
        got = boxes_overlap(
            zero, torch.tensor(0.0), size, torch.tensor([x, y]), torch.tensor(heading_b), size
        )
        assert bool(got) is expected, ((x, y), heading_b)
        # symmetric
        back = boxes_overlap(
            torch.tensor([x, y]), torch.tensor(heading_b), size, zero, torch.tensor(0.0), size
        )
        assert bool(back) is expected


def test_boxes_overlap_agrees_with_the_signed_distance() -> None:
    g = torch.Generator().manual_seed(7)
    n = 4000
    ca, cb = torch.rand(n, 2, generator=g) * 8, torch.rand(n, 2, generator=g) * 8
    ha, hb = torch.rand(n, generator=g) * 6.3, torch.rand(n, generator=g) * 6.3
    sa, sb = 0.5 + torch.rand(n, 2, generator=g) * 4, 0.5 + torch.rand(n, 2, generator=g) * 4
    sd = box_signed_distance(box_corners(ca, ha, sa[:, 0], sa[:, 1]), box_corners(cb, hb, sb[:, 0], sb[:, 1]))
    got = boxes_overlap(ca, ha, sa, cb, hb, sb)
    clear = sd.abs() > 1e-4  # away from touching, where rounding decides
    assert bool(got[clear].eq(sd[clear] < 0).all())
    assert 0.1 < float(got.float().mean()) < 0.9
