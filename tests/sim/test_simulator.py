"""Simulator mechanics: determinism, controllers, step-wise use, log replay, constant velocity."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from prosim.errors import ConfigError, ProsimError, SceneValidationError
from prosim.sim import IDM, ConstantVelocity, Controller, LogGap, LogReplay, SimConfig, SimState, Simulator

H = 11


def _gt(scene, t=80):
    """Logged future positions in the scene frame [A, T, 2] and validity."""
    c = scene.current_index
    return scene.agents.position[:, c + 1 : c + 1 + t, :2], scene.agents.valid[:, c + 1 : c + 1 + t]


def test_log_replay_reproduces_the_log_exactly(make_straight):
    scene = make_straight([(0, 0, 10), (30, 0, 8), (-20, 0, 12)])
    ro = Simulator(LogReplay()).rollout([scene], num_rollouts=3, seed=5)
    assert ro.position.shape == (1, 3, 3, 80, 2)
    gt, _ = _gt(scene)
    slots = ro.agent_index[0]
    np.testing.assert_array_equal(
        ro.position[0, :, :, :, :], np.broadcast_to(gt[slots], ro.position.shape[1:])
    )
    np.testing.assert_array_equal(ro.heading[0, 0], scene.agents.heading[slots, 11:91])
    assert ro.valid.all()
    assert (ro.controller == int(Controller.LOG)).all()
    # velocity: finite differences of logged constant speed
    speeds = np.array([10.0, 8.0, 12.0])[slots]
    np.testing.assert_allclose(
        ro.velocity[0, 0, :, :, 0], np.broadcast_to(speeds[:, None], (3, 80)), atol=1e-3
    )
    # back to the source frame: origin is the SDC position at the current step
    src = ro.source_position()
    c = scene.current_index
    np.testing.assert_allclose(src[0, 0, 0, 0], np.array([1001.0, 2000.0, 5.0]), atol=1e-3)
    assert ro.origin[0].tolist() == [1000.0, 2000.0, 5.0]
    assert ro.z[0, 0, 0, 0] == pytest.approx(0.0) and c == 10


def test_log_gaps_follow_the_documented_rule(make_straight):
    scene = make_straight([(0, 0, 10), (30, 0, 8)], gaps={1: [50, 51, 52]})
    ro = Simulator(LogReplay()).rollout([scene])
    s1 = int(np.flatnonzero(ro.agent_ids[0] == "11")[0])
    f = [50 - 11, 51 - 11, 52 - 11]
    assert not ro.valid[0, 0, s1, f].any() and ro.valid[0, 0, s1, 38] and ro.valid[0, 0, s1, 42]
    assert (ro.position[0, 0, s1, f] == 0).all() and (ro.velocity[0, 0, s1, f] == 0).all()
    assert ro.velocity[0, 0, s1, 42, 0] == pytest.approx(8.0, abs=1e-3)  # forward difference after the gap
    held = Simulator(LogReplay(), SimConfig(log_gap=LogGap.HOLD)).rollout([scene])
    assert held.valid.all()
    np.testing.assert_allclose(held.position[0, 0, s1, f], np.repeat(held.position[0, 0, s1, 38:39], 3, 0))
    # the same rules when log replay runs through plan() (POLICY controller) instead of the LOG controller
    planned = Simulator(LogReplay()).rollout([scene], controllers={"10": "policy", "11": "policy"})
    np.testing.assert_array_equal(planned.valid, ro.valid)
    np.testing.assert_array_equal(planned.position, ro.position)
    planned_hold = Simulator(LogReplay(log_gap="hold")).rollout([scene], controllers={"11": "policy"})
    np.testing.assert_array_equal(planned_hold.position, held.position)
    assert planned_hold.valid.all()


def test_agent_invalid_at_current_step_is_not_simulated(make_straight):
    scene = make_straight([(0, 0, 10), (30, 0, 8), (60, 0, 5)], gaps={2: [10]})
    for policy in (LogReplay(), ConstantVelocity(), IDM()):
        ro = Simulator(policy).rollout([scene])
        slot = np.flatnonzero(ro.agent_ids[0] == "12")
        assert slot.size == 1, "the agent still has a batch slot (it is valid in the history)"
        assert not ro.valid[0, :, slot[0]].any()
        assert (ro.position[0, :, slot[0]] == 0).all()
        assert not ro.simulated[0, slot[0]] and ro.simulated[0].sum() == 2
        assert "12" not in ro.scene_agent_ids(0)


def test_constant_velocity_extrapolates(make_straight):
    scene = make_straight([(0, 0, 10), (30, 5, 8, 0.5)])
    ro = Simulator(ConstantVelocity()).rollout([scene])
    s1 = int(np.flatnonzero(ro.agent_ids[0] == "11")[0])
    start = scene.agents.position[1, 10, :2]
    v = 8 * np.array([np.cos(0.5), np.sin(0.5)])
    want = start + v * (np.arange(1, 81) * 0.1)[:, None]
    np.testing.assert_allclose(ro.position[0, 0, s1], want, atol=1e-3)
    np.testing.assert_allclose(ro.heading[0, 0, s1], 0.5, atol=1e-6)
    np.testing.assert_allclose(ro.velocity[0, 0, s1], np.broadcast_to(v, (80, 2)), atol=1e-2)


def test_rollouts_are_deterministic_for_a_seed(make_straight):
    scenes = [
        make_straight([(0, 0, 10), (40, 0, 0)], scenario_id="a"),
        make_straight([(0, 0, 5), (25, 0, 3), (-30, 0, 9)], scenario_id="b"),
    ]
    sim = Simulator(IDM())
    r1 = sim.rollout(scenes, num_rollouts=4, seed=7)
    r2 = sim.rollout(scenes, num_rollouts=4, seed=7)
    r3 = sim.rollout(scenes, num_rollouts=4, seed=8)
    np.testing.assert_array_equal(r1.position, r2.position)
    np.testing.assert_array_equal(r1.valid, r2.valid)
    assert not np.array_equal(r1.position, r3.position)  # the per-rollout desired-speed noise differs
    # rollouts within a batch differ from each other, too
    assert not np.array_equal(r1.position[0, 0], r1.position[0, 1])
    assert list(r1.scenario_ids) == ["a", "b"] and r1.position.shape[:3] == (2, 4, 3)
    assert not r1.agent_mask[0, 2] and not r1.valid[0, :, 2].any()  # padding slot of the 2-agent scene


def test_step_wise_equals_rollout(make_straight):
    scene = make_straight([(0, 0, 10), (40, 0, 2), (-25, 0, 12)])
    sim = Simulator(IDM())
    whole = sim.rollout([scene], num_rollouts=2, seed=3)
    state = sim.reset([scene], num_rollouts=2, seed=3)
    assert isinstance(state, SimState) and state.step == 0
    n = 0
    while not state.done:
        sim.step(state)
        n += 1
        assert state.position.shape == (2, 3, H + n, 2)
    stepped = sim.to_rollout(state)
    np.testing.assert_array_equal(whole.position, stepped.position)
    with pytest.raises(ConfigError, match="finished"):
        sim.step(state)


def test_external_ego_brakes_and_idm_follower_reacts(make_straight):
    """The SDC is driven step by step from outside (the AV under test); the IDM follower keeps a gap."""
    scene = make_straight([(30, 0, 10), (0, 0, 10)])
    sim = Simulator(IDM())
    state = sim.reset([scene], controllers={"sdc": "external"})
    x, v = 0.0, 10.0
    while not state.done:
        v = max(v - 4.0 * 0.1, 0.0)
        x += v * 0.1
        sim.step(state, external=np.array([x, 0.0, 0.0]))
    ro = sim.to_rollout(state)
    ego, fol = ro.position[0, 0, 0, :, 0], ro.position[0, 0, 1, :, 0]
    np.testing.assert_allclose(ego[-1], x, atol=1e-4)
    assert ro.controller[0, 0] == int(Controller.EXTERNAL) and ro.controller[0, 1] == int(Controller.POLICY)
    gap = ego - fol - 4.5
    assert gap.min() > 0.5, "the follower must not collide with the braking ego"
    assert np.linalg.norm(ro.velocity[0, 0, 1, -1]) < 1.0, "the follower stops behind the stopped ego"
    # the same ego under log replay (driving on at 10 m/s): the follower does not stop
    free = sim.rollout([scene])
    assert np.linalg.norm(free.velocity[0, 0, 1, -1]) > 8.0


def test_external_callback_in_rollout_and_errors(make_straight):
    scene = make_straight([(0, 0, 10), (30, 0, 8)])
    sim = Simulator(ConstantVelocity())
    calls = []

    def hold_still(state):
        calls.append(state.step)
        return state.current_pose()[:, 0]  # [B*M, 3]: the external agent stays where it is

    ro = sim.rollout([scene], num_rollouts=2, controllers=[{"10": Controller.EXTERNAL}], external=hold_still)
    assert calls == list(range(80))
    np.testing.assert_allclose(ro.position[0, :, 0], 0.0, atol=1e-6)
    with pytest.raises(ConfigError, match="external"):
        sim.rollout([scene], controllers={"sdc": "external"})
    with pytest.raises(ConfigError, match="unknown controller"):
        sim.rollout([scene], controllers={"sdc": "teleport"})
    with pytest.raises(ProsimError, match="unknown agent id"):
        sim.rollout([scene], controllers={"999": "log"})
    with pytest.raises(ConfigError, match=r"expected \[1, 2, 3\]"):
        state = sim.reset([scene], controllers={"sdc": "external"})
        sim.step(state, external=np.zeros((1, 5, 3)))


def test_mixed_controllers_log_agent_in_policy_rollout(make_straight):
    scene = make_straight([(0, 0, 10), (30, 0, 8)])
    ro = Simulator(ConstantVelocity()).rollout([scene], controllers={"11": "log"})
    gt, _ = _gt(scene)
    np.testing.assert_allclose(ro.position[0, 0, 1], gt[1], atol=1e-5)


class _BadPolicy:
    def prepare(self, batch, num_rollouts, generator):
        return None

    def plan(self, ctx, state):
        return torch.zeros(state.num_rows, state.num_agents, 3)


def test_bad_policy_output_and_config_errors(make_straight):
    scene = make_straight([(0, 0, 10)])
    with pytest.raises(ConfigError, match="plan returned shape"):
        Simulator(_BadPolicy()).rollout([scene])
    with pytest.raises(ConfigError, match="not a rollout policy"):
        Simulator(object())  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="future_steps"):
        SimConfig(future_steps=0)
    with pytest.raises(SceneValidationError, match="dt"):
        Simulator(LogReplay(), SimConfig(dt=0.2)).rollout([scene])
    with pytest.raises(ConfigError, match="num_rollouts"):
        Simulator(LogReplay()).rollout([scene], num_rollouts=0)


def test_shorter_horizon_and_replan(make_straight):
    scene = make_straight([(0, 0, 10), (40, 0, 0)])
    ro = Simulator(IDM(), SimConfig(future_steps=25, replan_every=5)).rollout([scene])
    assert ro.position.shape == (1, 1, 2, 25, 2)
    assert ro.valid.all()


def test_simulate_keeps_autograd_graph(make_straight):
    """A differentiable policy gets gradients through every re-plan (list mode, no in-place writes)."""
    scene = make_straight([(0, 0, 10), (30, 0, 8)])

    class Shift(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.speed = torch.nn.Parameter(torch.tensor(5.0))

        def prepare(self, batch, num_rollouts, generator):
            return None

        def plan(self, ctx, state):
            now = state.position[:, :, -1]  # reads the (differentiable) history
            k = state.replan_every
            steps = torch.arange(1, k + 1, dtype=now.dtype) * state.dt * self.speed
            xy = now[:, :, None, :] + torch.stack([steps, torch.zeros_like(steps)], -1)
            return torch.cat([xy, torch.zeros_like(xy[..., :1])], -1)

    policy = Shift()
    sim = Simulator(policy)
    batch = sim.collate([scene])
    state = sim.simulate(batch, num_rollouts=2, scenes=[scene])
    final = state.position[:, :, -1, 0]
    final.sum().backward()
    # x_T = x_0 + speed * T * dt for each of 2 agents x 2 rollouts -> d/d speed = 4 * 8.0
    assert policy.speed.grad is not None and policy.speed.grad.item() == pytest.approx(32.0, rel=1e-4)


def test_a_time_window_that_disagrees_with_the_policy_is_a_config_error(make_straight):
    from prosim.batch import BatchConfig, collate
    from prosim.model import ProSimModel
    from prosim.model.synthetic import tiny_model_config

    torch.manual_seed(0)
    model = ProSimModel(tiny_model_config()).eval()
    assert model.window.history_steps == H and model.window.replan_every == 10
    # a simulator whose history is 5 steps would hand the model a future step as "now"
    with pytest.raises(ConfigError) as err:
        Simulator(model, SimConfig(history_steps=5))
    msg = str(err.value)
    assert "history_steps 5" in msg and f"has {H}" in msg and "SimConfig" in msg and "ProSimModel" in msg
    with pytest.raises(ConfigError, match=r"dt 0\.2 s but the policy \(ProSimModel\) has 0\.1 s"):
        Simulator(model, SimConfig(dt=0.2))
    with pytest.raises(ConfigError, match="re-plans every 20 steps but the policy .* plans only 10"):
        Simulator(model, SimConfig(replan_every=20, future_steps=40))
    # a shorter horizon and more frequent re-planning use a prefix of each plan: allowed
    scene = make_straight([(0, 0, 10), (30, 0, 8)])
    ro = Simulator(model, SimConfig(future_steps=20, replan_every=5)).rollout([scene])
    assert ro.num_steps == 20
    # baselines have no window of their own and run with any
    assert Simulator(ConstantVelocity(), SimConfig(history_steps=5)).rollout([scene]).num_steps == 80
    # a batch cut with another window meets the model: the same error, from the model
    short = collate([scene], config=BatchConfig(history_steps=5))
    assert short.window.history_steps == 5
    with pytest.raises(ConfigError, match=f"the batch has history_steps 5 but the model has {H}"):
        model.prepare(short)
    # and a batch handed to the simulator must be cut with its window
    with pytest.raises(ConfigError, match="the batch has history_steps 5 but the SimConfig has 11"):
        Simulator(ConstantVelocity()).reset(None, batch=short)
