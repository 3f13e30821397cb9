"""The shipped trigger scenarios (``examples/scenarios/*.json``) in ``ProsimAVEnv`` with a scripted ego.

Each scenario names its embedded scene; the ego replays its logged motion through POSE actions. The
tests check that each trigger fires (once, at a re-plan), that the triggered agent's prompts reach the
model and are scored by the prompt-following scorer, and record whether the shipped model passes it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from prosim.env import EnvConfig, ProsimAVEnv
from prosim.env.av_env import ActionMode
from prosim.errors import PromptValidationError
from prosim.eval.scenarios import run_episode, triggered_scores
from prosim.labels.scoring import PromptKind
from prosim.prompts import load_prompts, prompts_from_dict

SCENARIOS = sorted((Path(__file__).resolve().parents[2] / "examples" / "scenarios").glob("*.json"))
NAMES = [p.stem for p in SCENARIOS]
CONFIG = EnvConfig(action=ActionMode.POSE, max_pose_delta=(5.0, 3.0, 0.6))  # the shipped checkpoint drives
#: the scenarios whose triggered agent the shipped checkpoint does not yet bring to its prompts at seed 0
#: (the weights of docs/MODEL_CARD.md's latest landing, seed 0: the cut-in reaches its goal, 1.7 m, but its
#: lateral move is not labelled a lane change; the hard-brake lead, braking at about 4-5 m/s^2 where 6 are
#: needed, overshoots its goal and stops 4.7 m past it (it used to back up to it; ``forward_only`` now keeps a
#: car from reversing), still moving when its Stopping tag starts; the pedestrian ends 3.1 m from its goal
#: (2 m passes; it must cover 14 m in 5 s); the oncoming car of the unprotected left reaches its goal, 1.0 m,
#: but is still for 69 % of its Stopping tag, under the 70 % that passes. Over 8 episodes every triggered
#: prompt passes in 0 / 0 / 0 / 88 % of them, ``prosim eval --scenarios``. With earlier weights the same
#: prompts given at the start of a scene cut from the rollout at the firing step were followed no better
#: (goal 5.1 / 0.2 / 3.6 / 6.6 m), so what is missing is behaviour the training logs rarely show, not
#: training with prompts that arrive mid-rollout)
SHIPPED_MISSES = {"cut_in", "hard_brake_lead", "pedestrian_crossing", "unprotected_left_yield"}


def test_four_scenarios_are_shipped_and_name_their_scenes():
    assert set(NAMES) == {"cut_in", "hard_brake_lead", "pedestrian_crossing", "unprotected_left_yield"}
    for path in SCENARIOS:
        p = load_prompts(path)
        assert p.scene and p.scene.startswith("embedded#") and p.triggers and p.description


@pytest.mark.parametrize("path", SCENARIOS, ids=NAMES)
def test_each_scenario_fires_its_trigger_once_with_the_shipped_model(path):
    env = ProsimAVEnv.from_scenario(path, CONFIG)  # the shipped checkpoint drives everyone but the ego
    assert env.policy_info is not None and env.policy_info.kind == "checkpoint"
    info = run_episode(env, seed=0)
    events = info["prompt_events"]
    names = [t.name for t in env.prompts[0].triggers]
    assert [e["name"] for e in events] == names  # each trigger fired, once
    assert all(0 <= e["step"] < 80 and e["step"] % CONFIG.replan_every == 0 for e in events)
    scores = triggered_scores(env)
    assert scores and all(s.kind in (PromptKind.GOAL, PromptKind.ACTION) for s in scores)


@pytest.mark.parametrize("path", SCENARIOS, ids=NAMES)
def test_a_goal_following_policy_passes_the_scorer_on_each_triggered_goal(path, tiny_prompt_model):
    """The trigger -> re-prompt -> policy -> scorer path with a scripted policy that follows goals."""
    env = ProsimAVEnv.from_scenario(path, CONFIG, policy=tiny_prompt_model(goal_seeking=True))
    info = run_episode(env, seed=0)
    assert [e["name"] for e in info["prompt_events"]] == [t.name for t in env.prompts[0].triggers]
    goals = [s for s in triggered_scores(env) if s.kind is PromptKind.GOAL]
    assert goals and all(s.passed for s in goals), [(s.agents, s.value) for s in goals]


@pytest.mark.parametrize(
    "path",
    [
        pytest.param(
            p,
            marks=pytest.mark.xfail(
                strict=True,
                reason="the shipped checkpoint misses this triggered prompt (given at the start of a scene it misses "
                "it too; see SHIPPED_MISSES); remove the name from SHIPPED_MISSES when a model that follows it ships",
            )
            if p.stem in SHIPPED_MISSES
            else (),
        )
        for p in SCENARIOS
    ],
    ids=NAMES,
)
def test_the_shipped_model_passes_the_scorer_on_each_triggered_agent(path):
    env = ProsimAVEnv.from_scenario(path, CONFIG)
    run_episode(env, seed=0)
    scores = triggered_scores(env)
    assert scores and all(s.passed for s in scores), [(s.kind.value, s.tag, s.value) for s in scores]


def test_triggered_vehicle_goals_lie_on_a_lane_centreline():
    """A goal between two lanes cannot be followed together with its lane tags (the cut-in's goal once lay
    1.2 m off the target lane's centre: an agent reaching it exactly moved 1.5 m sideways, less than the 2 m
    the labeller needs for a lane change)."""
    import prosim.api as ps
    from prosim.labels.lanes import LaneIndex
    from prosim.labels.thresholds import DEFAULT_THRESHOLDS
    from prosim.scene import AgentType

    for path in SCENARIOS:
        scene, prompts = ps.load_scenario(path)
        lanes = LaneIndex.build(scene.map, DEFAULT_THRESHOLDS)
        for trigger in prompts.triggers:
            for agent in trigger.agents:
                row = scene.agents.index_of(agent.agent)
                if agent.goal is None or scene.agents.types[row] != AgentType.VEHICLE:
                    continue
                gap = np.linalg.norm(lanes.points - np.array([agent.goal.x, agent.goal.y]), axis=1).min()
                assert gap < 0.5, (path.stem, agent.agent, gap)


def test_triggered_stops_ask_for_a_braking_a_car_can_do():
    """A triggered stop (goal + Stopping) fired with every agent on its log asks for at most an ordinary hard
    braking, v^2 / 2d <= 7 m/s^2 from the firing pose, and the hard-brake lead's for a hard one (>= 4.5 m/s^2):
    its goal once lay 8 m on from 11 m/s (7.4 m/s^2 on its log, 8-12 m/s^2 from where the model had driven it
    by then, more than a car's brakes give), so no policy that drives like a car could pass it."""
    from prosim.labels.actions import ActionType
    from prosim.policies import load_policy

    policy, _ = load_policy("log-replay")
    needed = {}
    for path in SCENARIOS:
        env = ProsimAVEnv.from_scenario(path, CONFIG, policy=policy)
        info = run_episode(env, seed=0, steps=40)
        fired = {e["name"]: e["step"] for e in info["prompt_events"]}
        scene = env.scene
        for trigger in env.prompts[0].triggers:
            for agent in trigger.agents:
                if agent.goal is None or not any(a.tag == ActionType.STOPPING for a in agent.actions):
                    continue
                row = scene.agents.index_of(agent.agent)
                step = scene.current_index + fired[trigger.name]
                speed = float(np.linalg.norm(scene.agents.velocity[row, step]))
                gap = float(np.hypot(*(scene.agents.position[row, step, :2] - [agent.goal.x, agent.goal.y])))
                needed[path.stem] = speed**2 / (2 * gap)
    assert set(needed) == {"hard_brake_lead", "unprotected_left_yield"}
    assert all(decel <= 7.0 for decel in needed.values()), needed
    assert needed["hard_brake_lead"] >= 4.5, needed


def test_bad_triggers_name_the_field(tmp_path):
    base = {"scene": "embedded#2", "triggers": []}

    def trig(when, agents=None):
        return {**base, "triggers": [{"when": when, "agents": agents or [{"agent": "flow0.30"}]}]}

    cases = {
        "triggers[0].when.distance.between": trig({"distance": {"between": ["ego", "ego"], "below": 5}}),
        "triggers[0].when.all[1].speed.below": trig(
            {"all": [{"time": {"after": 1}}, {"speed": {"agent": "ego", "below": "fast"}}]}
        ),
        "triggers[0].when.ttc.below": trig({"ttc": {"between": ["ego", "flow0.30"]}}),
        "triggers[0].when": trig({"time": {"after": 1}, "speed": {"agent": "ego", "above": 1}}),
        "triggers[0].when.time.after": trig({"time": {"after": -1}}),
    }
    for field, data in cases.items():
        with pytest.raises(PromptValidationError) as err:
            prompts_from_dict(data)
        assert err.value.field == field, (field, str(err.value))
    # agents are checked against the scene, with the file named
    path = tmp_path / "s.json"
    path.write_text(json.dumps(trig({"distance": {"between": ["ego", "nobody"], "below": 5}})))
    with pytest.raises(PromptValidationError) as err:
        ProsimAVEnv.from_scenario(path, CONFIG)
    assert err.value.field == "triggers[0].when.distance.between[1]" and "s.json" in str(err.value)
    path.write_text(json.dumps(trig({"time": {"after": 1}}, [{"agent": "ego"}])))
    with pytest.raises(PromptValidationError) as err:
        ProsimAVEnv.from_scenario(path, CONFIG)
    assert err.value.field == "triggers[0].agents[0].agent"
    path.write_text(json.dumps({"agents": []}))
    with pytest.raises(PromptValidationError) as err:
        ProsimAVEnv.from_scenario(path, CONFIG)
    assert err.value.field == "scene"
