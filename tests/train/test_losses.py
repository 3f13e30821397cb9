"""prosim.train.losses: imitation / collision / offroad losses (paper Section 4.4)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from shapely.geometry import Polygon

from prosim.geometry import RoadEdgeSegments, box_corners
from prosim.scene.types import AgentType
from prosim.train.losses import (
    action_tag_window_weights,
    box_signed_distance,
    collision_loss,
    corner_road_distance,
    imitation_loss,
    offroad_loss,
    road_edges_of_scene,
    window_loss,
)


def _poly(center, heading, length, width) -> Polygon:
    c = box_corners(
        torch.tensor(center, dtype=torch.float64),
        torch.tensor(heading, dtype=torch.float64),
        torch.tensor(length, dtype=torch.float64),
        torch.tensor(width, dtype=torch.float64),
    )
    return Polygon(c.numpy())


def test_imitation_loss_huber_masked() -> None:
    gt = torch.zeros(1, 2, 3, 2)
    pred = gt.clone()
    pred[0, 0, 0] = torch.tensor([0.5, 0.0])  # quadratic part: 0.5 * 0.25 = 0.125
    pred[0, 1, 2] = torch.tensor([3.0, 0.0])  # linear part: 3 - 0.5 = 2.5, but masked out
    valid = torch.ones(1, 2, 3, dtype=torch.bool)
    valid[0, 1, 2] = False
    loss = imitation_loss(pred, gt, valid)
    assert loss.item() == pytest.approx(0.125 / 5)
    pred.requires_grad_(True)
    imitation_loss(pred, gt, valid).backward()
    assert pred.grad is not None and pred.grad[0, 1, 2].abs().sum() == 0 and pred.grad[0, 0, 0, 0] > 0


def test_box_distance_used_by_collision_matches_shapely_on_random_boxes() -> None:
    """The collision loss's per-pair value is relu(-sd); sd agrees with shapely on random boxes."""
    rng = np.random.default_rng(3)
    n = 300
    c = rng.uniform(-4, 4, size=(n, 2, 2))
    h = rng.uniform(-math.pi, math.pi, size=(n, 2))
    ln = rng.uniform(0.5, 5.0, size=(n, 2))
    wd = rng.uniform(0.5, 2.5, size=(n, 2))
    # two agents, one step, n independent scenes
    pos = torch.tensor(c, dtype=torch.float64).unsqueeze(2)  # [n, 2, 1, 2]
    head = torch.tensor(h, dtype=torch.float64).unsqueeze(2)
    size = torch.tensor(np.stack([ln, wd], -1), dtype=torch.float64)  # [n, 2, 2]
    valid = torch.ones(n, 2, 1, dtype=torch.bool)
    corners = box_corners(pos[:, :, 0], head[:, :, 0], size[..., 0], size[..., 1])
    sd = box_signed_distance(corners[:, 0], corners[:, 1])
    overlaps = 0
    for i in range(n):
        pa = _poly(c[i, 0], h[i, 0], ln[i, 0], wd[i, 0])
        pb = _poly(c[i, 1], h[i, 1], ln[i, 1], wd[i, 1])
        if pa.intersection(pb).area > 1e-9:
            overlaps += 1
            assert sd[i] < 0
            # penetration depth: translating b by |sd| along some axis separates them, so |sd| is at most
            # the smallest box extent sum and at least the overlap area / the longest possible overlap chord
            assert -sd[i] <= (ln[i].max() + wd[i].max()) + 1e-9
        else:
            assert sd[i].item() == pytest.approx(pa.distance(pb), abs=1e-6)
        per_scene = collision_loss(
            pos[i : i + 1], head[i : i + 1], size[i : i + 1], valid[i : i + 1], cutoff=1.0
        )
        # one unordered pair over 2 valid agent-steps
        assert per_scene.item() == pytest.approx(max(0.0, -sd[i].item()) / 2, abs=1e-9)
    assert 30 < overlaps < n - 30


def test_collision_zero_apart_positive_for_planted_overlap_and_gradients() -> None:
    pos = torch.tensor([[[[0.0, 0.0]], [[10.0, 0.0]], [[0.0, 6.0]]]])  # [1, 3, 1, 2]
    head = torch.zeros(1, 3, 1)
    size = torch.tensor([[[4.5, 2.0, 1.5]] * 3])
    valid = torch.ones(1, 3, 1, dtype=torch.bool)
    assert collision_loss(pos, head, size, valid).item() == 0.0
    planted = pos.clone()
    planted[0, 1, 0] = torch.tensor([3.0, 0.5])  # overlaps agent 0 by 1.5 m
    planted.requires_grad_(True)
    loss = collision_loss(planted, head, size, valid)
    assert loss.item() == pytest.approx(1.5 / 3, abs=1e-5)
    loss.backward()
    assert planted.grad[0, 1, 0, 0] < 0 and planted.grad[0, 0, 0, 0] > 0  # pushes them apart
    assert planted.grad[0, 2].abs().sum() == 0
    # an invalid agent takes part in no pair
    valid2 = valid.clone()
    valid2[0, 1] = False
    assert collision_loss(planted.detach(), head, size, valid2).item() == 0.0


def _straight_road(width: float = 8.0, length: float = 100.0) -> RoadEdgeSegments:
    xs = np.linspace(-length / 2, length / 2, 201)
    right = np.stack([xs, np.full_like(xs, -width / 2)], 1)  # road on the left: +x direction
    left = np.stack([xs[::-1], np.full_like(xs, width / 2)], 1)  # -x direction
    return RoadEdgeSegments.from_polylines([right, left], wosac_padding_quirk=False)


def test_offroad_synthetic_road() -> None:
    edges = _straight_road()
    pos = torch.tensor([[[[0.0, 0.0], [5.0, 1.0]], [[0.0, 3.5], [0.0, 6.0]]]])  # [1, 2, 2, 2]
    head = torch.zeros(1, 2, 2)
    size = torch.tensor([[[4.0, 2.0, 1.5], [4.0, 2.0, 1.5]]])
    valid = torch.ones(1, 2, 2, dtype=torch.bool)
    d = corner_road_distance(pos[0], head[0], size[0], edges)
    assert d[0, 0].min().item() == pytest.approx(3.0, abs=1e-5)  # 4 m half width - 1 m half box width
    on = offroad_loss(pos[:, :1], head[:, :1], size[:, :1], valid[:, :1], [edges])
    assert on.item() == 0.0
    pos = pos.clone().requires_grad_(True)
    loss = offroad_loss(pos, head, size, valid, [edges])
    # agent 1: at y=3.5 two corners 0.5 m out; at y=6.0 two corners 3 m and two 1 m out
    assert loss.item() == pytest.approx((2 * 0.5 + 2 * 3.0 + 2 * 1.0) / 4, abs=1e-4)
    loss.backward()
    assert pos.grad[0, 1, :, 1].gt(0).all() and pos.grad[0, 0].abs().sum() == 0
    # masked: zero
    assert offroad_loss(pos.detach(), head, size, torch.zeros_like(valid), [edges]).item() == 0.0


def _gt_terms(scene, vehicles_only: bool = True):
    from prosim.batch import collate
    from prosim.batch.config import BatchConfig

    b = collate([scene], None, BatchConfig(max_agents=64, max_segments=64))
    h = 11
    pos, head, valid = b.agent_pos[:, :, h:], b.agent_heading[:, :, h:], b.agent_valid[:, :, h:].clone()
    if vehicles_only:
        valid &= (b.agent_type == int(AgentType.VEHICLE))[..., None]
    return b, pos, head, valid


def _shapely_overlaps(pos, head, size, valid):
    """Set of (agent, step) pairs whose GT box overlaps another valid GT box (shapely)."""
    out = set()
    a, t = valid.shape[1:]
    for s in range(0, t, 5):
        polys = {
            i: _poly(pos[0, i, s].tolist(), float(head[0, i, s]), float(size[0, i, 0]), float(size[0, i, 1]))
            for i in range(a)
            if valid[0, i, s]
        }
        keys = list(polys)
        for x in range(len(keys)):
            for y in range(x + 1, len(keys)):
                gap = float(torch.linalg.vector_norm(pos[0, keys[x], s] - pos[0, keys[y], s]))
                if gap > float(size[0, keys[x], :2].sum() + size[0, keys[y], :2].sum()):
                    continue  # too far apart to touch
                if polys[keys[x]].intersection(polys[keys[y]]).area > 1e-6:
                    out.add((keys[x], s))
                    out.add((keys[y], s))
    return out


@pytest.mark.parametrize("which", ["embedded", "womd"])
def test_collision_and_offroad_zero_on_ground_truth_logs(which: str, request) -> None:
    if which == "embedded":
        from prosim.synth.embedded import embedded_scenes

        ds = embedded_scenes()
        scenes = [ds.load(i) for i in range(3)]
    else:
        from prosim.io.registry import load_scene

        womd = request.getfixturevalue("womd_dir")
        scenes = [
            load_scene(str(Path(womd) / "motion_data_one_scenario.tfrecord")),
            load_scene(str(Path(womd) / "womd_scenario_input.tfrecord")),
        ]
    for scene in scenes:
        b, pos, head, valid = _gt_terms(scene)
        # keep every 5th step (shapely check cost) and drop agents that overlap in the log itself
        pos, head, valid = pos[:, :, ::5], head[:, :, ::5], valid[:, :, ::5]
        bad = _shapely_overlaps(pos, head, b.agent_size, valid)
        for i, _ in bad:
            valid[0, i] = False
        assert valid.sum() > 20
        assert collision_loss(pos, head, b.agent_size, valid).item() == 0.0
        # planted overlap: move one vehicle onto another at one step -> positive
        idx = valid[0, :, 0].nonzero().squeeze(-1)
        planted = pos.clone()
        planted[0, idx[1], 0] = pos[0, idx[0], 0] + 0.3
        assert collision_loss(planted, head, b.agent_size, valid).item() > 0.0
        # offroad: logged vehicle boxes that are on the road give exactly zero
        edges = road_edges_of_scene(scene)
        assert edges.num_segments > 0
        d = corner_road_distance(pos[0], head[0], b.agent_size[0], edges)  # [A, T, 4]
        on = valid[0] & (d >= 0).all(-1)
        frac = on.sum().item() / max(1, valid[0].sum().item())
        assert frac > 0.6, f"only {frac:.0%} of logged vehicle boxes are on the road in {scene.scenario_id}"
        assert offroad_loss(pos, head, b.agent_size, on[None], [edges]).item() == 0.0
        # planted off-road box: far outside every road edge -> positive
        far = pos.clone()
        k = on.nonzero()[0]
        far[0, k[0], k[1]] = pos[0, k[0], k[1]] + torch.tensor([0.0, 300.0])
        off = offroad_loss(far, head, b.agent_size, on[None], [edges])
        d_far = corner_road_distance(
            far[0, k[0] : k[0] + 1, k[1] : k[1] + 1],
            head[0, k[0] : k[0] + 1, k[1] : k[1] + 1],
            b.agent_size[0, k[0] : k[0] + 1],
            edges,
        )
        if (d_far < 0).any():
            assert off.item() > 0.0


def test_action_tag_window_weights_pick_the_largest_listed_kept_tag_overlapping_each_window() -> None:
    from prosim.batch import ACTION_TAGS

    tag = {name: ACTION_TAGS.index(name) for name in ("LeftLaneChange", "Stopping", "Straight")}
    # one scene, three agents, two tag slots each; windows cover 0-1 s, 1-2 s and 2-3 s
    action = torch.tensor(
        [[[tag["LeftLaneChange"], tag["Stopping"]], [tag["Straight"], 0], [tag["Stopping"], 0]]]
    )
    times = torch.tensor([[[[0.5, 1.5], [2.2, 3.0]], [[0.0, 3.0], [0.0, 0.0]], [[0.0, 3.0], [0.0, 0.0]]]])
    mask = torch.tensor([[[True, True], [True, False], [False, False]]])  # agent 2's Stopping was masked out
    start = torch.tensor([0.0, 1.0, 2.0])
    w = action_tag_window_weights(
        action, times, mask, {"LeftLaneChange": 8.0, "Stopping": 3.0}, start, start + 1
    )
    assert w.shape == (3, 3)
    assert w[:, 0].tolist() == [8.0, 8.0, 3.0]  # the lane change (0.5-1.5 s) over windows 0, 1; Stopping in 2
    assert w[:, 1].tolist() == [1.0, 1.0, 1.0]  # an unlisted tag weighs 1
    assert w[:, 2].tolist() == [1.0, 1.0, 1.0]  # a masked tag weighs 1


def test_window_loss_agent_weights_are_a_weighted_mean_and_all_ones_changes_nothing() -> None:
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(2, 3, 4, 3, generator=g) * 0.3
    log_std = torch.zeros(2, 3, 4, 3)
    target = torch.randn(2, 3, 4, 2, generator=g)
    heading = torch.zeros(2, 3, 4)
    valid = torch.ones(2, 3, 4, dtype=torch.bool)
    plain = window_loss(mean, log_std, None, target, heading, valid)
    ones = window_loss(mean, log_std, None, target, heading, valid, agent_weight=torch.ones(2, 3))
    assert torch.allclose(plain.total, ones.total)
    # all the weight on one (window, agent): the loss becomes that agent's own
    only = torch.zeros(2, 3)
    only[1, 2] = 5.0
    one = window_loss(mean, log_std, None, target, heading, valid, agent_weight=only)
    alone = window_loss(mean[1:, 2:], log_std[1:, 2:], None, target[1:, 2:], heading[1:, 2:], valid[1:, 2:])
    assert torch.allclose(one.total, alone.total)
    assert torch.allclose(one.ade, plain.ade)  # the metric stays unweighted
