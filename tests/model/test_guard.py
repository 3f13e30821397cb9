"""The collision guard (prosim.model.guard): who yields, the re-timed plan, and the model's plan() with it."""

from __future__ import annotations

import math

import pytest
import torch

from prosim.geometry import boxes_overlap
from prosim.model.guard import GuardParams, brake_to_avoid

DT = 0.1
CAR = (4.5, 2.0)


def straight(x0: float, y0: float, heading: float, speed: float, steps: int) -> torch.Tensor:
    """``[steps, 3]`` constant-speed plan along ``heading`` from (x0, y0), steps 1..steps."""
    t = torch.arange(1, steps + 1, dtype=torch.float32) * DT * speed
    return torch.stack(
        [x0 + t * math.cos(heading), y0 + t * math.sin(heading), torch.full_like(t, heading)], -1
    )


def scene(agents: list[tuple[float, float, float, float]], steps: int = 30) -> dict[str, torch.Tensor]:
    """One row of agents (x, y, heading, speed), each planning constant speed ahead."""
    plan = torch.stack([straight(x, y, h, v, steps) for x, y, h, v in agents])[None]
    pose = torch.tensor([[x, y, h] for x, y, h, _ in agents])[None]
    vel = torch.tensor([[v * math.cos(h), v * math.sin(h)] for _, _, h, v in agents])[None]
    size = torch.tensor([CAR] * len(agents))[None]
    ones = torch.ones(1, len(agents), dtype=torch.bool)
    return {"plan": plan, "pose": pose, "velocity": vel, "size": size, "present": ones, "driven": ones}


def any_overlap(traj_a: torch.Tensor, traj_b: torch.Tensor) -> bool:
    size = torch.tensor(CAR)
    return bool(boxes_overlap(traj_a[:, :2], traj_a[:, 2], size, traj_b[:, :2], traj_b[:, 2], size).any())


def test_follower_brakes_behind_a_stopped_leader_and_the_leader_is_unchanged() -> None:
    s = scene([(0.0, 0.0, 0.0, 10.0), (20.0, 0.0, 0.0, 0.0)])  # follower at 10 m/s, leader stopped 20 m ahead
    assert any_overlap(s["plan"][0, 0], s["plan"][0, 1])  # as planned it runs into the leader
    out = brake_to_avoid(**s, dt=DT, params=GuardParams(horizon=30))
    assert not any_overlap(out[0, 0], out[0, 1])
    torch.testing.assert_close(out[0, 1], s["plan"][0, 1])
    # same path (y = 0, heading 0), less progress, never backwards
    assert torch.allclose(out[0, 0, :, 1:], torch.zeros(30, 2))
    x = torch.cat([torch.zeros(1), out[0, 0, :, 0]])
    assert bool((x.diff() >= -1e-6).all()) and float(x[-1]) < float(s["plan"][0, 0, -1, 0])


def test_clear_road_and_agents_in_other_lanes_keep_their_plans() -> None:
    s = scene([(0.0, 0.0, 0.0, 10.0), (20.0, 3.7, 0.0, 0.0), (-30.0, 0.0, 0.0, 10.0)])
    out = brake_to_avoid(**s, dt=DT, params=GuardParams())
    torch.testing.assert_close(out, s["plan"])


def test_at_a_crossing_tie_the_lower_slot_goes_first() -> None:
    # both 10 m from the crossing point at 8 m/s: equally far ahead of each other, so slot 1 yields
    s = scene([(0.0, -10.0, math.pi / 2, 8.0), (-10.0, 0.0, 0.0, 8.0)])
    assert any_overlap(s["plan"][0, 0], s["plan"][0, 1])
    out = brake_to_avoid(**s, dt=DT, params=GuardParams(horizon=30))
    torch.testing.assert_close(out[0, 0], s["plan"][0, 0])
    assert not torch.allclose(out[0, 1], s["plan"][0, 1])
    assert not any_overlap(out[0, 0], out[0, 1])


def test_the_agent_nearer_the_crossing_goes_first() -> None:
    s = scene([(-20.0, 0.0, 0.0, 8.0), (0.0, -6.0, math.pi / 2, 6.0)])
    out = brake_to_avoid(**s, dt=DT, params=GuardParams(horizon=30))
    torch.testing.assert_close(out[0, 1], s["plan"][0, 1])  # 6 m from it against 20 m: it goes first


def test_an_agent_with_the_right_of_way_brakes_for_a_stopped_one_in_its_path() -> None:
    # slot 1 waits beside slot 0's lane, facing it, its nose 0.25 m into slot 0's path; it is about as far
    # ahead of slot 0 as slot 0 is of it (a tie: slot 1 yields), but a stopped agent cannot give way
    s = scene([(0.0, 0.0, 0.0, 5.0), (3.8, 3.0, -math.pi / 2, 0.0)])
    assert any_overlap(s["plan"][0, 0], s["plan"][0, 1])
    out = brake_to_avoid(**s, dt=DT, params=GuardParams(horizon=30))
    assert not any_overlap(out[0, 0], out[0, 1])
    torch.testing.assert_close(out[0, 1], s["plan"][0, 1])
    # without the rule only the yield order counts: slot 0 keeps its plan and runs into it
    old = brake_to_avoid(**s, dt=DT, params=GuardParams(horizon=30, still=0.0))
    torch.testing.assert_close(old[0, 0], s["plan"][0, 0])


def test_an_agent_held_short_of_the_path_is_not_braked_for() -> None:
    # slot 1 waits 0.25 m short of slot 0's lane and plans to drive into it: it yields and holds, slot 0 goes
    s = scene([(0.0, 0.0, 0.0, 5.0), (3.8, 3.5, -math.pi / 2, 3.0)])
    out = brake_to_avoid(**s, dt=DT, params=GuardParams(horizon=30))
    torch.testing.assert_close(out[0, 0], s["plan"][0, 0])
    assert torch.allclose(out[0, 1], s["pose"][0, 1].expand(30, -1))


def test_an_agent_held_in_the_path_is_braked_for_in_the_next_pass() -> None:
    # as above with its nose already 0.25 m into the lane: it holds (pass 1), so slot 0 brakes (pass 2)
    s = scene([(0.0, 0.0, 0.0, 5.0), (3.8, 3.0, -math.pi / 2, 3.0)])
    one = brake_to_avoid(**s, dt=DT, params=GuardParams(horizon=30, passes=1))
    assert torch.allclose(one[0, 1], s["pose"][0, 1].expand(30, -1))
    torch.testing.assert_close(one[0, 0], s["plan"][0, 0])
    two = brake_to_avoid(**s, dt=DT, params=GuardParams(horizon=30, passes=2))
    assert not any_overlap(two[0, 0], two[0, 1])


def test_head_on_both_brake() -> None:
    s = scene([(0.0, 0.0, 0.0, 8.0), (30.0, 0.0, math.pi, 8.0)])
    out = brake_to_avoid(**s, dt=DT, params=GuardParams(horizon=30))
    for a in (0, 1):
        assert not torch.allclose(out[0, a], s["plan"][0, a])
    assert not any_overlap(out[0, 0], out[0, 1])


def test_a_log_agent_closing_in_from_behind_is_not_yielded_to_and_is_not_changed() -> None:
    s = scene([(0.0, 0.0, 0.0, 5.0), (-12.0, 0.0, 0.0, 15.0)])
    s["driven"] = torch.tensor([[True, False]])
    out = brake_to_avoid(**s, dt=DT, params=GuardParams())
    torch.testing.assert_close(out, s["plan"])  # braking would not help the one in front


def test_a_log_agent_stopped_ahead_is_predicted_at_constant_velocity_and_yielded_to() -> None:
    s = scene([(0.0, 0.0, 0.0, 10.0), (22.0, 0.0, 0.0, 0.0)])
    s["driven"] = torch.tensor([[True, False]])
    s["plan"][0, 1] = straight(22.0, 0.0, 0.0, 50.0, 30)  # not read: the guard predicts it from its velocity
    out = brake_to_avoid(**s, dt=DT, params=GuardParams())
    still = s["pose"][0, 1].expand(30, 3)
    assert any_overlap(s["plan"][0, 0], still) and not any_overlap(out[0, 0], still)
    torch.testing.assert_close(out[0, 1], s["plan"][0, 1])


def test_pairs_that_overlap_now_are_left_alone() -> None:
    s = scene([(0.0, 0.0, 0.0, 5.0), (3.0, 0.0, 0.0, 0.0)])
    out = brake_to_avoid(**s, dt=DT, params=GuardParams())
    torch.testing.assert_close(out, s["plan"])


def test_plan_longer_than_the_horizon_holds_the_retimed_end() -> None:
    s = scene([(0.0, 0.0, 0.0, 10.0), (20.0, 0.0, 0.0, 0.0)], steps=50)
    out = brake_to_avoid(**s, dt=DT, params=GuardParams(horizon=30))
    assert out.shape == s["plan"].shape
    torch.testing.assert_close(out[0, 0, 30:], out[0, 0, 29:30].expand(20, 3))


@pytest.mark.parametrize("rows", [1, 3])
def test_rows_are_independent(rows: int) -> None:
    one = scene([(0.0, 0.0, 0.0, 10.0), (20.0, 0.0, 0.0, 0.0), (0.0, 30.0, 0.0, 5.0)])
    many = {k: v.expand(rows, *v.shape[1:]).clone() for k, v in one.items()}
    many["present"][1:, 1] = False  # the leader is absent in the other rows: nothing to brake for there
    out = brake_to_avoid(**many, dt=DT, params=GuardParams())
    torch.testing.assert_close(out[0], brake_to_avoid(**one, dt=DT, params=GuardParams())[0])
    for r in range(1, rows):
        torch.testing.assert_close(out[r], many["plan"][r])


def test_a_reversing_agent_yields_to_the_one_behind_it() -> None:
    s = scene([(0.0, 0.0, 0.0, 0.0), (8.0, 0.0, 0.0, 0.0)])  # the second car backs towards the first
    s["plan"][0, 1] = straight(8.0, 0.0, math.pi, 3.0, 30)
    s["plan"][0, 1, :, 2] = 0.0  # it keeps facing forwards
    s["velocity"][0, 1] = torch.tensor([-3.0, 0.0])
    assert any_overlap(s["plan"][0, 0], s["plan"][0, 1])
    out = brake_to_avoid(**s, dt=DT, params=GuardParams(horizon=30))
    torch.testing.assert_close(out[0, 0], s["plan"][0, 0])
    assert not any_overlap(out[0, 0], out[0, 1])


def test_sim_config_turns_the_models_guard_on_and_off() -> None:
    from prosim.errors import ConfigError
    from prosim.model import ProSimModel
    from prosim.model.synthetic import tiny_model_config
    from prosim.sim import SimConfig, Simulator
    from prosim.synth.embedded import embedded_scenes

    scene = embedded_scenes()[0]
    torch.manual_seed(0)
    model = ProSimModel(tiny_model_config(collision_guard=True)).eval()
    with torch.no_grad():
        for setting, expected in ((None, True), (False, False), (True, True)):
            state = Simulator(model, SimConfig(collision_guard=setting)).reset([scene], seed=0)
            assert state.ctx.collision_guard is expected
    with pytest.raises(ConfigError, match="collision_guard"):
        SimConfig(collision_guard="yes")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="guard.headway"):
        tiny_model_config(guard={"headway": -1})
    with pytest.raises(ConfigError, match="guard.margn"):
        tiny_model_config(guard={"margn": 0.1})  # a typo is an error, not a silent default
    with pytest.raises(ConfigError, match="guard.max_decel"):
        GuardParams(max_decel=0.0)
    from prosim.model import ModelConfig

    cfg = tiny_model_config(collision_guard=True, guard={"margin": 0.1})
    assert cfg.guard == GuardParams(margin=0.1)
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg  # the checkpoint round trip


def test_only_the_retimed_types_are_braked_and_the_others_are_still_yielded_to() -> None:
    from prosim.errors import ConfigError
    from prosim.model.guard import retimed_agents
    from prosim.scene import AgentType

    # a pedestrian (slot 0) walking into a stopped car (slot 1): braked by default, not with vehicles only
    s = scene([(0.0, 0.0, 0.0, 1.5), (5.0, 0.0, 0.0, 0.0)])
    types = torch.tensor([[int(AgentType.PEDESTRIAN), int(AgentType.VEHICLE)]])
    for params, braked in ((GuardParams(), True), (GuardParams(retimed_types=("vehicle",)), False)):
        driven = retimed_agents(s["driven"], types, params)
        out = brake_to_avoid(**{**s, "driven": driven}, dt=DT, params=params)
        assert (not torch.equal(out[0, 0], s["plan"][0, 0])) is braked
        torch.testing.assert_close(out[0, 1], s["plan"][0, 1])
    # a car (slot 0) driving at a pedestrian that stands in its lane: the car still brakes for it
    s = scene([(0.0, 0.0, 0.0, 10.0), (20.0, 0.0, 0.0, 0.0)])
    types = torch.tensor([[int(AgentType.VEHICLE), int(AgentType.PEDESTRIAN)]])
    params = GuardParams(retimed_types=("vehicle",))
    out = brake_to_avoid(**{**s, "driven": retimed_agents(s["driven"], types, params)}, dt=DT, params=params)
    assert not any_overlap(out[0, 0], out[0, 1])
    # four names, one repeated: "other" is still left out (the set of types counts, not the list's length)
    four = GuardParams(retimed_types=("vehicle", "vehicle", "pedestrian", "cyclist"))
    all_types = torch.tensor([[int(t) for t in AgentType]])
    got = retimed_agents(torch.ones_like(all_types, dtype=torch.bool), all_types, four)
    assert got.tolist() == [[t is not AgentType.OTHER for t in AgentType]]
    with pytest.raises(ConfigError, match="car") as err:
        GuardParams(retimed_types=("car",))
    assert err.value.field == "guard.retimed_types"
    from prosim.model import ModelConfig
    from prosim.model.synthetic import tiny_model_config

    cfg = tiny_model_config(collision_guard=True, guard={"retimed_types": ["Vehicle", "cyclist"]})
    assert cfg.guard.retimed_types == ("vehicle", "cyclist")
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg


def test_people_walking_side_by_side_are_held_only_with_a_margin() -> None:
    """Two pedestrians (0.8 m boxes) walking abreast 0.9 m apart: the 0.2 m margin makes the second "run
    into" the first and the guard brakes it; without the margin both keep their plans."""
    plan = torch.stack([straight(0.0, 0.0, 0.0, 1.4, 30), straight(0.0, 0.9, 0.0, 1.4, 30)])[None]
    s = {
        "plan": plan,
        "pose": torch.tensor([[[0.0, 0.0, 0.0], [0.0, 0.9, 0.0]]]),
        "velocity": torch.tensor([[[1.4, 0.0], [1.4, 0.0]]]),
        "size": torch.tensor([[[0.8, 0.8], [0.8, 0.8]]]),
        "present": torch.ones(1, 2, dtype=torch.bool),
        "driven": torch.ones(1, 2, dtype=torch.bool),
    }
    held = brake_to_avoid(**s, dt=DT, params=GuardParams(margin=0.2, headway=5))
    assert not torch.equal(held, plan)
    free = brake_to_avoid(**s, dt=DT, params=GuardParams(margin=0.0, headway=0))
    torch.testing.assert_close(free, plan)


def test_prompted_agents_are_those_with_a_goal_sketch_action_or_interaction() -> None:
    from types import SimpleNamespace

    from prosim.model.prompt_encoders import PromptTensors
    from prosim.model.prosim import interacting_agents, prompted_agents

    like = torch.zeros(2, 5, dtype=torch.bool)
    goal_mask = torch.tensor([[True, False, False, False, False], [False] * 5])
    sketch_mask = torch.zeros(2, 5, 3, dtype=torch.bool)
    sketch_mask[1, 2, 1] = True
    action_mask = torch.zeros(2, 5, 4, dtype=torch.bool)
    action_mask[0, 3, 0] = True
    prompts = PromptTensors(
        torch.zeros(2, 5, 3),
        goal_mask,
        torch.zeros(2, 5, 3, 2),
        sketch_mask,
        torch.zeros(2, 5, 4, dtype=torch.long),
        torch.zeros(2, 5, 4, 2),
        action_mask,
    )
    batch = SimpleNamespace(
        agent_mask=torch.ones(2, 5, dtype=torch.bool),
        interaction_slots=torch.tensor([[[1, 4], [0, 0]], [[0, 0], [0, 0]]]),
        interaction_mask=torch.tensor([[True, False], [False, False]]),  # padding entries point at slot 0
    )
    interacting = interacting_agents(batch)  # type: ignore[arg-type]
    assert interacting.tolist() == [[False, True, False, False, True], [False] * 5]
    got = prompted_agents(prompts, interacting, like)
    assert got.tolist() == [[True, True, False, True, True], [False, False, True, False, False]]
    assert not prompted_agents(None, None, like).any()


@pytest.mark.parametrize("name", ["collision_guard", "road_guard"])
def test_eval_and_simulate_hand_the_switch_to_the_simulator(name: str) -> None:
    """Both guards' switches (the collision guard and :mod:`prosim.model.road_guard`) travel the same way."""
    import argparse

    from prosim.cli.commands import eval as eval_cmd
    from prosim.cli.commands import simulate as simulate_cmd
    from prosim.eval.config import EvalConfig
    from prosim.eval.rollouts import make_simulator
    from prosim.sim import ConstantVelocity

    flag_name = "--" + name.replace("_", "-")
    for setting in (None, True, False):
        sim = make_simulator(ConstantVelocity(), [], EvalConfig(**{name: setting}))
        assert getattr(sim.config, name) is setting
    for module in (eval_cmd, simulate_cmd):
        root = argparse.ArgumentParser()
        module.register(root.add_subparsers(dest="command"))
        cmd = "eval" if module is eval_cmd else "simulate"
        base = [cmd, "--out", "x.npz"] if module is simulate_cmd else [cmd, "--out", "x"]
        no_flag = "--no-" + flag_name[2:]
        for flag, expected in (([], None), ([flag_name], True), ([no_flag], False)):
            assert getattr(root.parse_args(base + flag), name) is expected
