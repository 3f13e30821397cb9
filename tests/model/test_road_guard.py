"""The road guard (prosim.model.road_guard): the distance field, the steered / braked plan, and the switches."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from prosim.errors import ConfigError
from prosim.geometry import box_corners
from prosim.model.road_guard import RoadField, RoadGuardParams, shift_profiles, steer_onto_road
from prosim.scene import MapFeatureKind

DT = 0.1
CAR = (4.5, 2.0)


def straight_road(half_width: float = 4.0, length: float = 400.0) -> list[np.ndarray]:
    """Two road edges along x (road on the left of each): y = -half_width eastwards, +half_width westwards."""
    x = np.linspace(-length / 2, length / 2, 201)
    right = np.stack([x, np.full_like(x, -half_width)], -1)
    left = np.stack([x[::-1], np.full_like(x, half_width)], -1)
    return [right, left]


def dead_end(end_x: float = 30.0, half_width: float = 4.0) -> list[np.ndarray]:
    """A road along x from x = -100 that ends at ``end_x`` (one closed edge ring, road inside, CCW)."""
    ring = [(-100.0, -half_width), (end_x, -half_width), (end_x, half_width), (-100.0, half_width)]
    pts = []
    for (x0, y0), (x1, y1) in zip(ring, ring[1:] + ring[:1]):
        n = int(max(abs(x1 - x0), abs(y1 - y0)) / 2) + 1
        pts.append(
            np.stack([np.linspace(x0, x1, n, endpoint=False), np.linspace(y0, y1, n, endpoint=False)], -1)
        )
    closed = np.concatenate(pts + [pts[0][:1]], 0)
    return [closed]


def field_of(edges: list[np.ndarray], centre: tuple[float, float] = (0.0, 0.0)) -> RoadField:
    return RoadField.build([edges], [np.array([centre])], reach=80.0, cell=1.0, band=3.0)


def drifting_plan(y_end: float, speed: float = 10.0, steps: int = 30) -> torch.Tensor:
    """``[1, 1, steps, 3]``: from (0, 0) heading east at ``speed``, drifting linearly to ``y = y_end``."""
    t = torch.arange(1, steps + 1, dtype=torch.float32)
    x = t * DT * speed
    y = y_end * t / steps
    return torch.stack([x, y, torch.zeros_like(x)], -1)[None, None]


def worst_corner(field: RoadField, plan: torch.Tensor) -> float:
    """Largest signed distance (> 0 off the road) of the car's corners over ``plan [1, 1, G, 3]``."""
    g = plan.shape[2]
    corners = box_corners(
        plan[0, 0, :, :2], plan[0, 0, :, 2], torch.full((g,), CAR[0]), torch.full((g,), CAR[1])
    )
    return float(field.lookup(corners.reshape(1, -1, 2)).max())


def steer(plan: torch.Tensor, field: RoadField, eligible: bool = True, **params: object) -> torch.Tensor:
    pose = torch.zeros(1, 1, 3)
    size = torch.tensor([[CAR]])
    ok = torch.tensor([[eligible]])
    return steer_onto_road(plan, pose, size, ok, field, 1, DT, RoadGuardParams(**params))  # type: ignore[arg-type]


def test_the_field_is_the_wosac_signed_distance_near_the_edges() -> None:
    from prosim.geometry import RoadEdgeSegments, signed_distance_to_polylines

    rng = np.random.default_rng(0)
    # a wavy two-edge road plus a closed island, with segments of mixed lengths
    x = np.sort(rng.uniform(-60, 60, 40))
    wave = 2.0 * np.sin(x / 9.0)
    edges = [
        np.stack([x, wave - 5.0], -1),
        np.stack([x[::-1], wave[::-1] + 5.0], -1),
        np.array([[10.0, 12.0], [10.0, 16.0], [14.0, 16.0], [14.0, 12.0], [10.0, 12.0]]),
    ]
    field = RoadField.build([edges], [np.zeros((1, 2))], reach=40.0, cell=1.0, band=3.0)
    sdf = field.sdf[0, 0]
    ny, nx = sdf.shape
    xs = float(field.lo[0, 0]) + np.arange(nx)
    ys = float(field.lo[0, 1]) + np.arange(ny)
    grid = np.stack(np.meshgrid(xs, ys, indexing="xy"), -1).reshape(-1, 2)
    ref = signed_distance_to_polylines(
        torch.as_tensor(grid, dtype=torch.float32), RoadEdgeSegments.from_polylines(edges)
    ).reshape(ny, nx)
    near = ref.abs() <= 2.9
    assert int(near.sum()) > 1000
    torch.testing.assert_close(sdf[near], ref[near], atol=1e-4, rtol=0)
    far = ref.abs() > 3.1
    assert float((torch.sign(sdf[far]) == torch.sign(ref[far])).float().mean()) > 0.97
    assert bool((sdf[far].abs() >= 3.0).all())
    # bilinear lookup between cells of a straight edge is exact (the field is linear there)
    straight = field_of(straight_road())
    pts = torch.tensor([[[0.3, -3.7], [5.55, 3.2], [-20.25, 0.0]]])
    torch.testing.assert_close(straight.lookup(pts), torch.tensor([[-0.3, -0.8, -4.0]]), atol=1e-4, rtol=0)


def test_a_scene_without_road_edges_is_on_the_road_everywhere_and_left_alone() -> None:
    field = RoadField.build([[]], [np.zeros((1, 2))], reach=50.0, cell=1.0, band=3.0)
    assert not bool(field.has_edges[0])
    plan = drifting_plan(10.0)
    torch.testing.assert_close(steer(plan, field), plan)


def test_a_plan_that_stays_on_the_road_is_unchanged() -> None:
    field = field_of(straight_road())
    plan = drifting_plan(0.5)
    torch.testing.assert_close(steer(plan, field), plan)


def test_a_drifting_plan_is_steered_back_with_the_smallest_shift_and_the_same_progress() -> None:
    field = field_of(straight_road())
    plan = drifting_plan(4.0)  # the car's left corners leave the road after about 1.5 s
    assert worst_corner(field, plan) > 0.5
    out = steer(plan, field)
    assert worst_corner(field, out) <= -0.2 + 1e-4  # within the margin
    shift = out[0, 0, :, 1] - plan[0, 0, :, 1]
    assert float(shift[-1]) < 0  # to the right, back towards the lane
    # the smallest candidate that works: the next smaller one of the same side does not
    profiles = shift_profiles(RoadGuardParams(), 30, torch.float32, torch.device("cpu"))
    used = int(torch.argmin((profiles - shift[None]).abs().amax(-1)))
    assert torch.allclose(profiles[used], shift, atol=1e-5)
    smaller = [i for i in range(1, used) if float(profiles[i, -1]) < 0]
    for i in smaller:
        trial = plan.clone()
        trial[0, 0, :, 1] += profiles[i]
        assert worst_corner(field, trial) > -0.2 + 1e-4
    # progress along the road is the model's; the heading turns with the shifted path
    torch.testing.assert_close(out[..., 0], plan[..., 0])
    assert float(out[0, 0, 0, 2]) < 0 and bool((out[0, 0, :, 2].abs() < 0.2).all())


def test_an_agent_already_off_the_road_may_stay_but_not_go_further() -> None:
    field = field_of(straight_road())
    pose = torch.tensor([[[0.0, 4.5, 0.0]]])  # its left half is over the edge now
    plan = drifting_plan(0.0)
    plan[..., 1] += 4.5
    size = torch.tensor([[CAR]])
    ok = torch.tensor([[True]])
    out = steer_onto_road(plan, pose, size, ok, field, 1, DT, RoadGuardParams())
    torch.testing.assert_close(out, plan)  # as far off as it is now: allowed
    worse = plan.clone()
    worse[..., 1] += torch.linspace(0.1, 3.0, 30)
    worse[..., 2] = math.atan2(0.1, 1.0)  # pointing where it drifts
    out = steer_onto_road(worse, pose, size, ok, field, 1, DT, RoadGuardParams())
    assert worst_corner(field, out) <= worst_corner(field, plan) + 1e-3


def test_at_a_dead_end_it_brakes_along_its_path_and_stops_before_the_edge() -> None:
    field = field_of(dead_end(end_x=30.0))
    plan = drifting_plan(0.0, speed=12.0)  # 36 m in 3 s: past the end of the road
    assert worst_corner(field, plan) > 1.5  # (beyond the edges the field holds its border values)
    out = steer(plan, field)
    assert worst_corner(field, out) <= -0.2 + 1e-4
    x = torch.cat([torch.zeros(1), out[0, 0, :, 0]])
    assert bool((x.diff() >= -1e-5).all()) and float(x[-1]) < 30.0 - CAR[0] / 2
    torch.testing.assert_close(out[0, 0, :, 1:], torch.zeros(30, 2), atol=1e-5, rtol=0)
    # with braking off it only does what a shift can (the least violation)
    no_brake = steer(plan, field, brake_over=math.inf)
    assert worst_corner(field, no_brake) > 0.0


def test_ineligible_agents_and_other_rows_are_unchanged() -> None:
    edges = straight_road()
    field = RoadField.build([edges, edges], [np.zeros((1, 2))] * 2, reach=80.0, cell=1.0, band=3.0)
    plan = torch.cat([drifting_plan(4.0), drifting_plan(4.0)], 1).repeat(4, 1, 1, 1)  # B = 2 scenes x M = 2
    pose = torch.zeros(4, 2, 3)
    size = torch.tensor([CAR, CAR]).expand(4, 2, 2)
    eligible = torch.tensor([[True, False], [False, False], [False, True], [True, True]])
    out = steer_onto_road(plan, pose, size, eligible, field, 2, DT, RoadGuardParams())
    for r in range(4):
        for a in range(2):
            same = torch.equal(out[r, a], plan[r, a])
            assert same is (not bool(eligible[r, a])), (r, a)
    torch.testing.assert_close(out[0, 0], out[3, 1])  # same situation, same answer, in any row


def test_bad_parameters_are_config_errors() -> None:
    from prosim.model.synthetic import tiny_model_config

    with pytest.raises(ConfigError, match="road.offsets"):
        RoadGuardParams(offsets=(0.5, -1.0))
    with pytest.raises(ConfigError, match="road.offsets"):
        RoadGuardParams(offsets=(), bends=())
    with pytest.raises(ConfigError, match="road.cell"):
        RoadGuardParams(cell=0.0)
    with pytest.raises(ConfigError, match="road.max_decel"):
        RoadGuardParams(max_decel=-1.0)
    with pytest.raises(ConfigError, match="road.margn"):
        tiny_model_config(road={"margn": 0.1})
    from prosim.model import ModelConfig

    cfg = tiny_model_config(road_guard=True, road={"offsets": [1.0, 0.5], "margin": 0.3})
    assert cfg.road == RoadGuardParams(offsets=(0.5, 1.0), margin=0.3)
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg  # the checkpoint round trip


def test_the_simulator_hands_the_switch_and_the_scenes_to_the_model() -> None:
    from prosim.model import ProSimModel
    from prosim.model.synthetic import tiny_model_config
    from prosim.sim import SimConfig, Simulator
    from prosim.synth.embedded import embedded_scenes

    scene = embedded_scenes()[0]
    torch.manual_seed(0)
    model = ProSimModel(tiny_model_config(road_guard=True)).eval()
    with torch.no_grad():
        for setting, expected in ((None, True), (False, False), (True, True)):
            state = Simulator(model, SimConfig(road_guard=setting)).reset([scene], seed=0)
            assert (state.ctx.road_field is not None) is expected
        state = Simulator(model).reset([scene], seed=0)
        expected_field = RoadField.build(
            [scene.map.polylines_of(MapFeatureKind.ROAD_EDGE)],
            [
                state.batch.agent_pos[
                    0, state.batch.agent_mask[0] & state.batch.agent_valid[0, :, 10], 10
                ].numpy()
            ],
            model.config.road.reach,
            model.config.road.cell,
            model.config.road.band,
        )
        torch.testing.assert_close(state.ctx.road_field.sdf, expected_field.sdf)
        # a batch without its scenes: the field comes from the batch's road-edge map tokens
        batch_only = Simulator(model).reset(None, batch=state.batch, seed=0)
        assert batch_only.ctx.road_field is not None and bool(batch_only.ctx.road_field.has_edges[0])
    with pytest.raises(ConfigError, match="road_guard"):
        SimConfig(road_guard="yes")  # type: ignore[arg-type]
