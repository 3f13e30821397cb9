"""The Policy's constant-velocity motion prior and its re-plan prompt encoding."""

from __future__ import annotations

import pytest
import torch

from prosim.errors import ConfigError
from prosim.model import ProSimModel
from prosim.model.config import HeadKind, MotionPrior
from prosim.model.synthetic import synthetic_batch, tiny_model_config

SMALL = dict(  # on top of tiny_model_config
    future_steps=30,
    replan_every=10,
)


def _zero_head(m: ProSimModel) -> ProSimModel:
    with torch.no_grad():
        m.policy.head[-1].weight.zero_()
        m.policy.head[-1].bias.zero_()
    return m.eval()


def test_untrained_head_drives_at_constant_velocity() -> None:
    """With a zero residual, every driven agent continues at its current velocity and heading."""
    for head in (HeadKind.GAUSSIAN, HeadKind.MIXTURE):
        torch.manual_seed(0)
        m = _zero_head(ProSimModel(tiny_model_config(**SMALL, head=head, plan_horizon=30)))
        b = synthetic_batch(2, 5, 20, segment_points=6, prompt_fraction=0.5, seed=2)
        with torch.no_grad():
            ro = m.rollout(b, 1, temperature=0.0)
        h = 11
        p0, v0, h0 = b.agent_pos[:, :, h - 1], b.agent_vel[:, :, h - 1], b.agent_heading[:, :, h - 1]
        t = torch.arange(1, 31, dtype=p0.dtype) * 0.1
        expect = p0[:, :, None] + v0[:, :, None] * t[None, None, :, None]
        assert torch.allclose(ro.position[:, 0], expect, atol=1e-3), head
        dh = torch.remainder(ro.heading[:, 0] - h0[:, :, None] + torch.pi, 2 * torch.pi) - torch.pi
        assert float(dh.abs().max()) < 1e-5


def test_no_prior_stands_still_and_a_parked_agent_stays_put() -> None:
    torch.manual_seed(0)
    m = _zero_head(ProSimModel(tiny_model_config(**SMALL, motion_prior=MotionPrior.NONE)))
    b = synthetic_batch(1, 4, 20, segment_points=6, seed=3)
    with torch.no_grad():
        still = m.rollout(b, 1, temperature=0.0).position[:, 0]
    assert torch.allclose(still, b.agent_pos[:, :, 10:11].expand_as(still), atol=1e-5)
    torch.manual_seed(0)
    cv = _zero_head(ProSimModel(tiny_model_config(**SMALL)))
    b.agent_vel[:, 1] = 0.0  # a parked agent: zero logged velocity, constant logged position
    b.agent_pos[:, 1, :11] = b.agent_pos[:, 1, 10:11]
    with torch.no_grad():
        pos = cv.rollout(b, 1, temperature=0.0).position[0, 0, 1]
    assert float((pos - b.agent_pos[0, 1, 10]).norm(dim=-1).max()) < 1e-5


def test_replan_prompts_reach_the_policy_after_the_first_plan() -> None:
    """Re-encoding the prompts at each re-plan changes the later plans, not the first one's inputs."""
    torch.manual_seed(0)
    m = ProSimModel(tiny_model_config(**SMALL, replan_prompts=True)).eval()
    b = synthetic_batch(1, 4, 20, segment_points=6, prompt_fraction=1.0, seed=4)
    with torch.no_grad():
        with_prompts = m.rollout(b, 1, temperature=0.0).position
        m.policy.replan_prompts = None
        without = m.rollout(b, 1, temperature=0.0).position
    assert not torch.allclose(with_prompts, without)
    assert tiny_model_config(**SMALL, replan_prompts=False).replan_prompts is False


def test_plan_horizon_is_validated_and_only_k_steps_execute() -> None:
    import pytest

    from prosim.errors import ConfigError

    with pytest.raises(ConfigError, match="plan_horizon"):
        tiny_model_config(**SMALL, plan_horizon=5)
    torch.manual_seed(0)
    m = ProSimModel(tiny_model_config(**SMALL, head=HeadKind.MIXTURE, plan_horizon=30)).eval()
    b = synthetic_batch(1, 3, 10, segment_points=6, seed=5)
    with torch.no_grad():
        ro = m.rollout(b, 2, torch.Generator().manual_seed(0))
    assert ro.position.shape == (1, 2, 3, 30, 2)
    assert ro.outputs[0].mean.shape[-2] == 30 and ro.outputs[0].trajectory.shape[-2] == 10


def test_plan_noise_is_one_smooth_draw_scaled_by_the_cumulative_std() -> None:
    """``plan_noise: plan`` deviates each plan from its mean by ``temperature * std_t * eps`` with one
    draw per agent and axis: the offset grows with the predicted std of the cumulative position, the
    heading follows the mean, a seed reproduces it, and ``step`` noise does not have these properties."""
    from prosim.model.config import PlanNoise

    torch.manual_seed(0)
    cfg = tiny_model_config(**SMALL, plan_noise=PlanNoise.PLAN, plan_horizon=30)
    m = _zero_head(ProSimModel(cfg))
    with torch.no_grad():  # std of the cumulative position: 0.1 m at the first step, 1.0 m at the tenth
        stds = torch.linspace(0.1, 1.0, 10)
        ls = torch.log(torch.cat([stds, torch.full((20,), 1.0)]))
        bias = m.policy.head[-1].bias.view(30, 6)
        bias[:, 3] = ls
        bias[:, 4] = ls
        bias[:, 5] = 2.0  # a heading scale that plan noise must ignore
    b = synthetic_batch(1, 6, 20, segment_points=6, seed=4)
    with torch.no_grad():
        mean = m.rollout(b, 1, temperature=0.0)
        s1 = m.rollout(b, 1, temperature=1.0, generator=torch.Generator().manual_seed(3))
        s2 = m.rollout(b, 1, temperature=1.0, generator=torch.Generator().manual_seed(3))
    assert torch.equal(s1.position, s2.position)
    driven = m.controlled_mask(b)[0]
    off = (s1.position - mean.position)[0, 0, driven, :10]  # first plan, in the scene frame
    ratio = off.norm(dim=-1) / stds  # constant per agent: one draw scaled by std_t
    assert float((ratio - ratio[:, :1]).abs().max()) < 1e-3
    assert float(ratio[:, 0].min()) > 0.0
    assert torch.allclose(s1.heading, mean.heading, atol=1e-5)
    torch.manual_seed(0)
    step = _zero_head(ProSimModel(tiny_model_config(**SMALL, plan_horizon=30)))
    step.load_state_dict(m.state_dict())
    with torch.no_grad():
        noisy = step.rollout(b, 1, temperature=1.0, generator=torch.Generator().manual_seed(3))
    assert float((noisy.heading - mean.heading).abs().max()) > 0.5


def test_smooth_plan_noise_starts_each_plan_at_the_current_pose_and_velocity() -> None:
    """``plan_noise: smooth`` takes ``plan``'s draw (same seed, same ``eps``) but brings it in with a
    smoothstep over the executed window: the deviation from the mean is ``std_t * eps * s(t / 10)``, so it
    is near zero and flat at the first step of every re-plan (no jump of the position, as ``plan`` makes
    with a large one-step std), and equal to ``plan``'s from the window's last executed step on."""
    from prosim.model.config import PlanNoise

    def model(noise: PlanNoise) -> ProSimModel:
        torch.manual_seed(0)
        m = _zero_head(ProSimModel(tiny_model_config(**SMALL, plan_noise=noise, plan_horizon=30)))
        with torch.no_grad():  # a large std already after one step, as the shipped head predicts
            bias = m.policy.head[-1].bias.view(30, 6)
            bias[:, 3] = bias[:, 4] = torch.log(torch.linspace(0.5, 1.5, 30))
        return m

    b = synthetic_batch(1, 6, 20, segment_points=6, seed=4)
    plan, smooth = model(PlanNoise.PLAN), model(PlanNoise.SMOOTH)
    driven = plan.controlled_mask(b)[0]
    with torch.no_grad():
        mean = plan.rollout(b, 1, temperature=0.0).position[0, 0, driven]
        out = {}
        for name, m in (("plan", plan), ("smooth", smooth)):
            ro = m.rollout(b, 1, temperature=1.0, generator=torch.Generator().manual_seed(3))
            out[name] = ro.position[0, 0, driven]
            again = m.rollout(b, 1, temperature=1.0, generator=torch.Generator().manual_seed(3))
            assert torch.equal(ro.position, again.position)
    # the first plan (steps 1..10 from the logged current pose): smoothstep of plan's deviation
    u = torch.arange(1, 11, dtype=mean.dtype) / 10
    ramp = u * u * (3 - 2 * u)
    dev_plan, dev_smooth = out["plan"][:, :10] - mean[:, :10], out["smooth"][:, :10] - mean[:, :10]
    assert torch.allclose(dev_smooth, dev_plan * ramp[None, :, None], atol=1e-4)
    assert float(dev_plan[:, 0].norm(dim=-1).max()) > 0.1  # plan jumps at its first step
    assert float(dev_smooth[:, 0].norm(dim=-1).max()) < 0.03 * float(dev_plan[:, 0].norm(dim=-1).max()) + 1e-6

    def worst_accel(p: torch.Tensor) -> float:  # m/s^2 over the rollout, from second differences
        return float((p[:, 2:] - 2 * p[:, 1:-1] + p[:, :-2]).norm(dim=-1).max()) / 0.01

    assert worst_accel(out["smooth"]) < 0.25 * worst_accel(out["plan"])


def _gate(m: ProSimModel, bias: float) -> ProSimModel:
    with torch.no_grad():
        last = m.policy.stop_head[-1]
        last.weight.zero_()
        last.bias.fill_(bias)
    return m.eval()


def test_stop_gate_holds_slow_agents_exactly_and_never_a_moving_one() -> None:
    """A positive gate logit holds every driven agent slower than stop_speed at its pose (no creep from
    the residual head); faster agents keep their plans; a negative logit changes nothing."""
    torch.manual_seed(0)
    cfg = tiny_model_config(**SMALL, stop_gate=True, stop_speed=0.5)
    b = synthetic_batch(1, 4, 20, segment_points=6, seed=3)
    b.agent_vel[:, 1] = 0.0  # slow agent: logged still, but an untrained residual head would move it
    b.agent_pos[:, 1, :11] = b.agent_pos[:, 1, 10:11]
    b.agent_vel[:, 2] = torch.tensor([3.0, 0.0])  # moving agent
    b.agent_pos[:, 2, :11] = b.agent_pos[:, 2, 10:11] + torch.arange(-10, 1)[:, None] * torch.tensor(
        [0.3, 0.0]
    )
    m = ProSimModel(cfg)
    with torch.no_grad():
        m.policy.head[-1].bias.fill_(0.03)  # a residual of 3 cm per step: creep without the gate
        free = _gate(m, -5.0).rollout(b, 1, temperature=0.0)
        held = _gate(m, 5.0).rollout(b, 1, temperature=0.0)
        sampled = _gate(m, 5.0).rollout(b, 2, temperature=1.0, generator=torch.Generator().manual_seed(1))
    p_still = b.agent_pos[0, 1, 10]
    assert float((free.position[0, 0, 1] - p_still).norm(dim=-1).max()) > 0.5
    for ro, r in ((held, 0), (sampled, 0), (sampled, 1)):
        assert float((ro.position[0, r, 1] - p_still).norm(dim=-1).max()) == 0.0
        assert float((ro.heading[0, r, 1] - b.agent_heading[0, 1, 10]).abs().max()) == 0.0
    # the moving agent is not slow: the gate never applies to it (its first plan is the same; later ones
    # differ only through what it observes of the held agent)
    assert torch.allclose(held.position[0, 0, 2, :10], free.position[0, 0, 2, :10])
    assert float((held.position[0, 0, 2, -1] - b.agent_pos[0, 2, 10]).norm()) > 5.0


def test_stop_threshold_decides_which_gate_logits_hold() -> None:
    """A logit of -1 releases the slow agent at the default threshold (0) and holds it at -2."""
    b = synthetic_batch(1, 4, 20, segment_points=6, seed=3)
    b.agent_vel[:, 1] = 0.0
    b.agent_pos[:, 1, :11] = b.agent_pos[:, 1, 10:11]
    p_still = b.agent_pos[0, 1, 10]
    moved = {}
    for thr in (0.0, -2.0):
        torch.manual_seed(0)
        m = ProSimModel(tiny_model_config(**SMALL, stop_gate=True, stop_threshold=thr))
        with torch.no_grad():
            m.policy.head[-1].bias.fill_(0.03)
            ro = _gate(m, -1.0).rollout(b, 1, temperature=0.0)
        moved[thr] = float((ro.position[0, 0, 1] - p_still).norm(dim=-1).max())
    assert moved[0.0] > 0.5 and moved[-2.0] == 0.0


@pytest.mark.parametrize("collision_guard", [False, True])
def test_unprompted_stop_threshold_holds_only_agents_without_prompts_in_rollouts(
    collision_guard: bool,
) -> None:
    """``stop_threshold_unprompted`` -2 holds a slow agent whose gate logit (-1) the default threshold releases,
    in ``plan`` (the Simulator's path) and only while it has no prompt; ``rollout`` (training) is unchanged.
    One above ``stop_threshold`` (0) changes nothing."""
    moved = {}
    for thr in (None, -2.0, 1.0):
        for fraction in (0.0, 1.0):  # no agent prompted / every agent prompted
            b = synthetic_batch(1, 4, 20, segment_points=6, seed=3, prompt_fraction=fraction)
            b.agent_vel[:, 1] = 0.0
            b.agent_pos[:, 1, :11] = b.agent_pos[:, 1, 10:11]
            torch.manual_seed(0)
            m = ProSimModel(tiny_model_config(**SMALL, stop_gate=True, stop_threshold_unprompted=thr))
            with torch.no_grad():
                m.policy.head[-1].bias.fill_(0.03)
                _gate(m, -1.0)
                ctx = m.prepare(b, 1, temperature=0.0, collision_guard=collision_guard)
                assert ctx.initial is not None
                plan = m.plan(ctx, ctx.initial)
                ro = m.rollout(b, 1, temperature=0.0)
            moved[thr, fraction] = float((plan[0, 1, :, :2] - b.agent_pos[0, 1, 10]).norm(dim=-1).max())
            assert float((ro.position[0, 0, 1] - b.agent_pos[0, 1, 10]).norm(dim=-1).max()) > 0.1
    assert moved[None, 0.0] > 0.1 and moved[None, 1.0] > 0.1
    assert moved[-2.0, 0.0] == 0.0 and moved[-2.0, 1.0] > 0.1
    assert moved[1.0, 0.0] == moved[None, 0.0]


def test_stop_gate_is_validated_and_absent_by_default() -> None:
    import pytest

    from prosim.errors import ConfigError

    assert ProSimModel(tiny_model_config(**SMALL)).policy.stop_head is None
    with pytest.raises(ConfigError, match="stop_speed"):
        tiny_model_config(**SMALL, stop_gate=True, stop_speed=-1.0)
    with pytest.raises(ConfigError, match="stop_threshold"):
        tiny_model_config(**SMALL, stop_gate=True, stop_threshold=float("nan"))
    for bad in (float("nan"), float("-inf")):
        with pytest.raises(ConfigError) as err:
            tiny_model_config(**SMALL, stop_gate=True, stop_threshold_unprompted=bad)
        assert err.value.field == "stop_threshold_unprompted"


def test_motion_heading_points_along_the_plan_and_keeps_reversing_and_slow_agents() -> None:
    from prosim.model.policy import motion_heading

    k = 5
    t = torch.arange(1, k + 1, dtype=torch.float32)
    xy = torch.stack(
        [
            torch.stack([t, 0.5 * t], -1),  # forwards, at atan(0.5), planned heading 0.1 rad
            torch.stack([-t, torch.zeros(k)], -1),  # reversing along -x, planned heading 0
            torch.stack([0.01 * t, torch.zeros(k)], -1),  # 0.1 m/s: too slow to set the heading
            torch.stack([t, t], -1),  # a pedestrian-like agent that is not applied
        ]
    )[None]
    plan = torch.tensor([0.1, 0.0, 0.3, -1.0])[None, :, None].expand(1, 4, k)
    apply = torch.tensor([[True, True, True, False]])
    out = motion_heading(torch.zeros(1, 4, 2), xy, plan, apply, min_step=0.1)
    assert torch.allclose(out[0, 0], torch.full((k,), float(torch.atan(torch.tensor(0.5)))))
    assert float(out[0, 1].abs().max()) < 1e-6  # reversing: still facing +x
    assert torch.equal(out[0, 2], plan[0, 2]) and torch.equal(out[0, 3], plan[0, 3])


def test_heading_from_motion_aligns_every_driven_vehicle_with_its_motion() -> None:
    torch.manual_seed(0)
    m = ProSimModel(tiny_model_config(**SMALL, heading_from_motion=True, plan_horizon=30)).eval()
    b = synthetic_batch(2, 5, 20, segment_points=6, prompt_fraction=0.5, seed=2)
    with torch.no_grad():
        ro = m.rollout(b, 1, temperature=0.0)
    pos, head, valid = ro.position[:, 0], ro.heading[:, 0], ro.valid[:, 0]
    step = torch.diff(pos, dim=-2)
    fast = (torch.linalg.vector_norm(step, dim=-1) >= 0.1) & valid[..., 1:] & valid[..., :-1]
    fast &= (b.agent_type != 2)[..., None]  # pedestrians keep the plan's heading
    along = torch.atan2(step[..., 1], step[..., 0])
    err = torch.remainder(along - head[..., 1:] + torch.pi, 2 * torch.pi) - torch.pi
    err = torch.minimum(err.abs(), torch.pi - err.abs())  # reversing agents face the other way
    assert bool(fast.any()) and float(err[fast].max()) < 1e-4
    with pytest.raises(ConfigError, match="heading_motion_speed"):
        tiny_model_config(heading_motion_speed=0.0)


def test_hold_instead_of_reversing_stands_still_through_backward_steps_only() -> None:
    from prosim.model.policy import hold_instead_of_reversing

    pose = torch.tensor([[[10.0, 5.0, 0.0], [0.0, 0.0, torch.pi / 2], [0.0, 0.0, 0.0]]])  # [1, 3, 3]
    forward_x = torch.tensor([1.0, 2.0, 1.5, 1.0, 2.0])  # agent 0: on, back 0.5 m, back 0.5 m, on 1 m
    plan = torch.zeros(1, 3, 5, 3)
    plan[0, 0, :, 0] = 10.0 + forward_x
    plan[0, 0, :, 1] = 5.0
    plan[0, 0, :, 2] = torch.tensor([0.0, 0.1, 0.2, 0.3, 0.4])
    plan[0, 1, :, 1] = -torch.arange(1.0, 6.0)  # agent 1 faces +y and drives along -y: every step back
    plan[0, 1, :, 2] = torch.pi / 2
    plan[0, 2, :, 0] = -torch.arange(1.0, 6.0)  # agent 2 reverses too but is not applied
    out = hold_instead_of_reversing(plan, pose, torch.tensor([[True, True, False]]))
    # agent 0: steps +1, +1, (hold), (hold), +1 from where it stood
    assert torch.allclose(out[0, 0, :, 0], torch.tensor([11.0, 12.0, 12.0, 12.0, 13.0]))
    assert torch.allclose(out[0, 0, :, 1], torch.full((5,), 5.0))
    assert torch.allclose(out[0, 0, :, 2], torch.tensor([0.0, 0.1, 0.1, 0.1, 0.4]))  # heading holds too
    assert torch.allclose(out[0, 1, :, :2], torch.zeros(5, 2))  # never moves, still facing +y
    assert torch.allclose(out[0, 1, :, 2], torch.full((5,), torch.pi / 2))
    assert torch.equal(out[0, 2], plan[0, 2])
    # an applied agent that only moves forwards keeps its plan to the last bit beside one that reverses
    far = torch.tensor([[[1234.567, -987.654, 0.3], [0.0, 0.0, 0.0]]])
    on = far[:, :1, None, :] + torch.cumsum(torch.tensor([0.3137, 0.0123, 0.001]).expand(1, 1, 6, 3), 2)
    back_plan = torch.zeros(1, 1, 6, 3) - torch.arange(1.0, 7.0)[None, None, :, None] * torch.tensor(
        [1.0, 0, 0]
    )
    both = hold_instead_of_reversing(torch.cat([on, back_plan], 1), far, torch.tensor([[True, True]]))
    assert torch.equal(both[0, 0], on[0, 0]) and torch.allclose(both[0, 1], torch.zeros(6, 3))
    forward = torch.tensor([0.0, 1.0, 2.0])[None, None, :, None] * torch.tensor([1.0, 0.0, 0.0])
    moving_on = pose[:, :1, None, :] + forward[..., :3]
    assert torch.equal(hold_instead_of_reversing(moving_on, pose[:, :1], torch.tensor([[True]])), moving_on)


def _reversing_model(forward_only: bool) -> ProSimModel:
    """A tiny model whose every planned step is 0.5 m slower than constant velocity: slow agents reverse."""
    torch.manual_seed(0)
    m = ProSimModel(tiny_model_config(**SMALL, forward_only=forward_only))
    with torch.no_grad():
        m.policy.head[-1].bias.zero_()
        m.policy.head[-1].bias.view(-1, 6)[:, 0] = -0.5
    return m


def test_forward_only_stops_vehicles_that_would_reverse_in_rollouts_not_in_training() -> None:
    """``forward_only``: ``plan`` (the Simulator's path) never moves a vehicle backwards; a pedestrian and
    ``rollout`` (training) are unchanged."""
    b = synthetic_batch(1, 4, 20, segment_points=6, seed=3)
    b.agent_type[0, :] = 1  # vehicles
    b.agent_type[0, 3] = 2  # a pedestrian
    plans = {}
    for forward_only in (False, True):
        m = _reversing_model(forward_only)
        with torch.no_grad():
            ctx = m.prepare(b, 1, temperature=0.0)
            assert ctx.initial is not None
            plans[forward_only] = m.plan(ctx, ctx.initial)
            ro = m.rollout(b, 1, temperature=0.0)
        plans[forward_only, "rollout"] = ro.position
    pos = b.agent_pos[0, :, 10]
    head = b.agent_heading[0, :, 10]
    start = torch.cat([pos[:, None], plans[True][0, :, :-1, :2]], 1)
    step = plans[True][0, :, :, :2] - start
    along = step[..., 0] * torch.cos(head)[:, None] + step[..., 1] * torch.sin(head)[:, None]
    before = plans[False][0, :, :, :2] - torch.cat([pos[:, None], plans[False][0, :, :-1, :2]], 1)
    along_before = before[..., 0] * torch.cos(head)[:, None] + before[..., 1] * torch.sin(head)[:, None]
    vehicles = b.agent_vel[0, :, 10, 0] * torch.cos(head) + b.agent_vel[0, :, 10, 1] * torch.sin(head) > -0.5
    vehicles &= b.agent_type[0] == 1
    assert bool((along_before[vehicles] < -1e-3).any())  # the plan does reverse without the rule
    assert float(along[vehicles].min()) >= -1e-5
    assert torch.equal(plans[True][0, 3], plans[False][0, 3])  # the pedestrian
    assert torch.equal(plans[True, "rollout"], plans[False, "rollout"])


def test_forward_only_is_overridden_per_rollout_like_the_guards() -> None:
    """``prepare(forward_only=)`` / ``SimConfig.forward_only`` override the checkpoint's setting either way."""
    from prosim.sim import SimConfig

    b = synthetic_batch(1, 4, 20, segment_points=6, seed=3)
    b.agent_type[0, :] = 1
    plans = {}
    for config_value in (False, True):
        m = _reversing_model(config_value)
        with torch.no_grad():
            for override in (None, not config_value):
                ctx = m.prepare(b, 1, temperature=0.0, forward_only=override)
                assert ctx.initial is not None and ctx.forward_only == (
                    config_value if override is None else override
                )
                plans[config_value, override] = m.plan(ctx, ctx.initial)
    assert torch.equal(plans[False, True], plans[True, None])
    assert torch.equal(plans[True, False], plans[False, None])
    assert not torch.equal(plans[True, None], plans[False, None])
    with pytest.raises(ConfigError) as err:
        SimConfig(forward_only="yes")  # type: ignore[arg-type]
    assert err.value.field == "SimConfig.forward_only"
