"""Prompts that change mid-rollout: ``ScenePrompts.schedule`` applied by the Simulator at re-plans.

The model tests use a tiny ProSimModel whose head residual is zero (so the plan mean is the constant-
velocity prior) and, for the goal test, a scripted Policy wrapper that steers each agent towards the
goal in the Policy's re-plan prompts. A wrapper that ignored prompt changes (or a Simulator that did
not apply them) fails the goal test; any leak of the change into other agents' noise or policy tokens
fails the invariance assertions.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from prosim.errors import PromptValidationError
from prosim.prompts import (
    ActionTag,
    AgentPrompts,
    GoalPoint,
    InteractionTag,
    ScenePrompts,
    ScheduledPrompts,
    ScheduleMode,
    load_prompts,
    save_prompts,
)
from prosim.sim import SimConfig, Simulator

K = 10  # re-plan every 10 steps: re-plan 4 is at 4.0 s
CHANGE_STEP = 4 * K


CARS = [(0, 0, 10), (25, 0, 9), (50, 0, 10), (-40, 0, 8), (120, 0, 10)]
AGENT = "12"  # the third car


def _slot(rollout, agent: str) -> int:
    return int(np.flatnonzero(rollout.agent_ids[0] == agent)[0])


def test_a_goal_changed_at_replan_4_is_followed_and_other_agents_are_unchanged(
    tiny_prompt_model, make_straight
):
    scene = make_straight(CARS)
    model = tiny_prompt_model(goal_seeking=True)
    sim = Simulator(model, SimConfig(replan_every=K))
    old_goal = GoalPoint(x=130.0, y=0.0, t=8.0)  # straight on, ahead
    new_goal = GoalPoint(x=80.0, y=-25.0, t=4.0)  # 4 s after the change, to the right
    base = ScenePrompts(agents=[AgentPrompts(agent=AGENT, goal=old_goal)])
    changed = base.model_copy(
        update={"schedule": (ScheduledPrompts(at=4.0, agents=[AgentPrompts(agent=AGENT, goal=new_goal)]),)}
    )
    for seed in (0, 1, 2):
        r0 = sim.rollout([scene], [base], num_rollouts=3, seed=seed)
        r1 = sim.rollout([scene], [changed], num_rollouts=3, seed=seed)
        a = _slot(r0, AGENT)
        assert _slot(r1, AGENT) == a  # a schedule does not move agents between slots
        end0, end1 = r0.position[0, :, a, -1], r1.position[0, :, a, -1]
        old_xy, new_xy = np.array([old_goal.x, old_goal.y]), np.array([new_goal.x, new_goal.y])
        # without the change the agent ends near the old goal; with it, nearer the new goal
        assert (np.linalg.norm(end0 - old_xy, axis=-1) < np.linalg.norm(end0 - new_xy, axis=-1)).all()
        d_new = np.linalg.norm(end1 - new_xy, axis=-1)
        d_old = np.linalg.norm(end1 - old_xy, axis=-1)
        assert (d_new < d_old).all(), (d_new, d_old)
        assert (d_new < 5.0).all()
        # the changed agent is the same up to the change, then differs
        np.testing.assert_array_equal(r0.position[0, :, a, :CHANGE_STEP], r1.position[0, :, a, :CHANGE_STEP])
        assert np.abs(r0.position[0, :, a, CHANGE_STEP:] - r1.position[0, :, a, CHANGE_STEP:]).max() > 1.0
        # every other agent follows exactly the same trajectory (same noise, same policy token) up to the
        # interaction horizon: the plan made at the change, before any re-plan has observed the new motion
        others = [s for s in np.flatnonzero(r0.simulated[0]) if s != a]
        horizon = CHANGE_STEP + K
        np.testing.assert_array_equal(
            r0.position[0][:, others, :horizon], r1.position[0][:, others, :horizon]
        )
        np.testing.assert_array_equal(r0.heading[0][:, others, :horizon], r1.heading[0][:, others, :horizon])


def test_schedules_are_deterministic_and_differentiable(tiny_prompt_model, make_straight):
    scene = make_straight(CARS)
    model = tiny_prompt_model(zero_residual=False)
    sim = Simulator(model, SimConfig(replan_every=K))
    p = ScenePrompts(
        schedule=[
            ScheduledPrompts(at=2.0, agents=[AgentPrompts(agent=AGENT, goal=GoalPoint(x=60, y=5, t=3))])
        ]
    )
    a = sim.rollout([scene], [p], num_rollouts=2, seed=7)
    b = sim.rollout([scene], [p], num_rollouts=2, seed=7)
    np.testing.assert_array_equal(a.position, b.position)
    # gradients reach the goal encoder only through the re-run Generator (no goal at the start)
    batch = sim.collate([scene])
    state = sim.simulate(batch, num_rollouts=2, seed=7, scenes=[scene], prompts=[p])
    assert [e.step for e in state.prompt_events] == [20, 20] and state.prompt_events[
        0
    ].source == "schedule[0]"
    loss = state.position[:, :, -1].sum()
    model.zero_grad()
    loss.backward()
    grads = [q.grad for q in model.generator.prompts.goal.parameters()]
    assert all(g is not None for g in grads) and sum(float(g.abs().sum()) for g in grads) > 0


def test_only_the_changed_agents_policy_tokens_change(tiny_prompt_model, make_straight):
    scene = make_straight(CARS)
    model = tiny_prompt_model()
    sim = Simulator(model, SimConfig(replan_every=K))
    p = ScenePrompts(
        agents=[AgentPrompts(agent="11", actions=[ActionTag(tag="Accelerate", t_start=0, t_end=8)])],
        schedule=[
            ScheduledPrompts(
                at=3.0,
                agents=[AgentPrompts(agent=AGENT, actions=[ActionTag(tag="Stopping", t_start=0, t_end=2)])],
                mode=ScheduleMode.ADD,
            )
        ],
    )
    with torch.no_grad():
        state = sim.reset([scene], [p], num_rollouts=2, seed=3)
        pi0 = state.ctx.pi.clone()
        while state.step < 30:
            sim.step(state)
        assert torch.equal(state.ctx.pi, pi0)
        sim.step(state)  # the re-plan at step 30 applies the change
    a = int((state.batch.agent_index[0] == scene.agents.index_of(AGENT)).nonzero()[0])
    changed = (state.ctx.pi != pi0).any(-1)
    assert changed[:, a].all() and int(changed.sum()) == 2  # both rollouts, that agent only
    tags = state.ctx.prompts
    assert tags.action_mask[:, a].sum(-1).tolist() == [1, 1]
    # the tag's interval is recorded in rollout time (3 s after the start + [0, 2] s)
    j = int(tags.action_mask[0, a].nonzero()[0])
    assert tags.action_time[0, a, j].tolist() == pytest.approx([3.0, 5.0])
    # the agent prompted at the start keeps its tag (add mode touches only the entry's agents)
    b = int((state.batch.agent_index[0] == scene.agents.index_of("11")).nonzero()[0])
    assert tags.action_mask[:, b].sum(-1).tolist() == [1, 1]


@pytest.mark.parametrize("mode", [ScheduleMode.ADD, ScheduleMode.REPLACE])
def test_a_reprompted_agent_keeps_its_interaction_prompt(tiny_prompt_model, make_straight, mode):
    """Interaction prompts are scene-level (like the text): a change of an agent's goal keeps the
    interaction it takes part in in its policy token. The zero-residual model drives both rollouts alike
    up to the change, so the tokens differ only by the interaction."""
    scene = make_straight(CARS)
    model = tiny_prompt_model(interaction_prompts=True)
    sim = Simulator(model, SimConfig(replan_every=K))
    change = ScheduledPrompts(
        at=2.0, agents=[AgentPrompts(agent=AGENT, goal=GoalPoint(x=90, y=0, t=3))], mode=mode
    )
    follow = InteractionTag(tag="Following", agents=("11", AGENT), t_start=0.0, t_end=8.0)
    tokens = {}
    for name, interactions in (("with", [follow]), ("without", [])):
        p = ScenePrompts(interactions=interactions, schedule=[change])
        with torch.no_grad():
            state = sim.reset([scene], [p], num_rollouts=2, seed=3)
            while state.step <= 20:
                sim.step(state)
        a = int((state.batch.agent_index[0] == scene.agents.index_of(AGENT)).nonzero()[0])
        tokens[name] = (state.ctx.pi[:, a].clone(), state.position.clone())
    np.testing.assert_array_equal(tokens["with"][1].numpy(), tokens["without"][1].numpy())
    assert (tokens["with"][0] - tokens["without"][0]).abs().amax() > 1e-4


def test_bad_schedules_are_refused_with_the_field(tiny_prompt_model, make_straight):
    scene = make_straight(CARS, gaps={3: [10]})  # car "13" is not valid at the current step (10)
    model = tiny_prompt_model()
    sim = Simulator(model, SimConfig(replan_every=K))

    def entry(at: float, agent: str = AGENT) -> ScenePrompts:
        return ScenePrompts(
            schedule=[
                ScheduledPrompts(at=at, agents=[AgentPrompts(agent=agent, goal=GoalPoint(x=1, y=0, t=1))])
            ]
        )

    with pytest.raises(PromptValidationError) as err:
        sim.rollout([scene], [entry(2.5)])
    assert err.value.field == "schedule[0].at" and "re-plan time" in str(err.value)
    with pytest.raises(PromptValidationError) as err:
        sim.rollout([scene], [entry(4.0, "13")])
    msg = str(err.value)
    assert err.value.field == "schedule[0].agents[0].agent" and "'13'" in msg and "step 40" in msg
    with pytest.raises(PromptValidationError) as err:
        entry(4.0, "99").validate_for(scene)
    assert err.value.field == "schedule[0].agents[0].agent"
    with pytest.raises(PromptValidationError) as err:  # 7.5 s + 1 s is past the 8 s horizon
        ScenePrompts(
            schedule=[
                ScheduledPrompts(at=7.5, agents=[AgentPrompts(agent=AGENT, goal=GoalPoint(x=1, y=0, t=1))])
            ]
        ).validate_for(scene)
    assert err.value.field == "schedule[0].agents[0].goal.t"


def test_the_prompt_file_records_the_schedule(tmp_path):
    p = ScenePrompts(
        agents=[AgentPrompts(agent="12", goal=GoalPoint(x=1, y=2, t=3))],
        schedule=[ScheduledPrompts(at=4.0, agents=[AgentPrompts(agent="12", goal=GoalPoint(x=5, y=6, t=2))])],
    )
    for suffix in (".json", ".yaml"):
        path = save_prompts(p, tmp_path / f"p{suffix}")
        assert load_prompts(path) == p
    text = (tmp_path / "p.json").read_text()
    assert '"schedule"' in text and '"at": 4.0' in text
    (tmp_path / "bad.json").write_text('{"schedule": [{"at": -1, "agents": [{"agent": "12"}]}]}')
    with pytest.raises(PromptValidationError) as err:
        load_prompts(tmp_path / "bad.json")
    assert err.value.field == "schedule[0].at" and "bad.json" in str(err.value)
    # files without a schedule are written as before (no new keys)
    save_prompts(ScenePrompts(agents=[AgentPrompts(agent="1")]), tmp_path / "plain.json")
    assert "schedule" not in (tmp_path / "plain.json").read_text()
