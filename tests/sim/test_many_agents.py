"""Scenes of any size: 300 agents valid at the current step, the default model, prompts of every type naming
agents past 128 (``<A_250>``): every agent is simulated by the model, none dropped."""

from __future__ import annotations

import numpy as np
import pytest

import prosim.api as ps
from prosim.batch import BatchConfig
from prosim.errors import ConfigError, PromptValidationError
from prosim.sim import Controller, SimConfig, Simulator

N = 300


@pytest.fixture(scope="module")
def model_sim():
    import torch

    torch.set_num_threads(1)
    return ps.simulator("default")


def _prompts(scene, text: str, list_all: bool = False):
    """A goal, a route sketch, an action tag and a text; ``list_all`` also names every other agent (empty
    prompts, as ``prosim eval`` does), so the agents keep their by-distance slots and <A_250> is a slot past 128."""
    from prosim.prompts import AgentPrompts, ScenePrompts

    p = ps.prompts(
        scene,
        goals={"A_250": (60.0, 24.5)},
        sketches={"A_140": [(-90.0, 14.0), (-20.0, 14.0)]},
        actions={"A_200": [("Decelerate", 0.0, 4.0)]},
        text=text,
    )
    if not list_all:
        return p
    named = {a.agent for a in p.agents}
    rest = tuple(AgentPrompts(agent=a) for a in scene.agents.ids[:N] if a not in named)
    return ScenePrompts(scenario_id=p.scenario_id, agents=p.agents + rest, text=p.text).validate_for(scene)


def test_300_agents_all_simulated_by_the_default_model(model_sim, make_many_agents_scene):
    scene = make_many_agents_scene(N, context_agents=20)
    assert int(scene.agents.valid[:, scene.current_index].sum()) == N
    text = "<A_250> yields to <ego> , then <A_131> overtakes <A_299> ."
    ro = model_sim.rollout([scene], [_prompts(scene, text)], num_rollouts=2, seed=0)
    idx = ro.agent_index[0]
    simulated = np.flatnonzero(idx >= 0)
    # every agent valid at the current step has a slot (the 20 log-only context agents fill the default
    # 128-slot cap only if room is left: here none is)
    assert sorted(idx[simulated].tolist()) == list(range(N))
    assert ro.position.shape[2] == N
    assert (ro.controller[0] == int(Controller.POLICY)).all()
    assert ro.valid[0].all(), "every simulated agent is valid at every future step"
    # every agent moves under the model: it leaves its current pose and does not replay the log
    c = scene.current_index
    now = scene.agents.position[idx, c, :2] - scene.frame.origin[:2]
    moved = np.linalg.norm(ro.position[0, :, :, -1] - now[None], axis=-1)
    assert (moved > 1.0).all(), f"agents that did not move: {np.flatnonzero((moved <= 1.0).any(0))}"
    log = scene.agents.position[idx, c + 1 : c + 81, :2] - scene.frame.origin[:2]
    assert (np.abs(ro.position[0] - log[None]).max(axis=(2, 3)) > 1e-3).all()
    # the reference <A_250> reaches agent 250: naming another agent instead changes the rollout
    other = model_sim.rollout(
        [scene], [_prompts(scene, text.replace("<A_250>", "<A_249>"))], num_rollouts=2, seed=0
    )
    assert not np.allclose(other.position, ro.position)


def test_text_reference_to_a_slot_past_128(model_sim, make_many_agents_scene):
    """With every agent named (as in prosim eval), agents keep by-distance slots: <A_269> (291 m from the SDC)
    is a batch slot past 128 and still resolves."""
    scene = make_many_agents_scene(N)
    text = "<A_269> yields to <ego> , <A_250> slows down ."
    prompts = _prompts(scene, text, list_all=True)
    batch = model_sim.collate([scene], [prompts])
    slot = batch.agent_index[0].tolist().index(269)
    s250 = batch.agent_index[0].tolist().index(250)
    assert slot >= 128 and batch.text == [f"<A_{slot}> yields to <ego> , <A_{s250}> slows down ."]
    ro = model_sim.rollout([scene], [prompts], seed=0)
    assert sorted(ro.agent_index[0].tolist()) == list(range(N)) and ro.valid[0].all()
    other = model_sim.rollout(
        [scene], [_prompts(scene, text.replace("<A_269>", "<A_268>"), list_all=True)], seed=0
    )
    assert not np.allclose(other.position, ro.position)


def test_references_past_the_scene_and_the_memory_guard(model_sim, make_many_agents_scene):
    scene = make_many_agents_scene(N)
    with pytest.raises(PromptValidationError, match="<A_300>.*300 agents"):
        _prompts(scene, "<A_300> stops")
    # the memory guard is an error naming the scene and both numbers, raised before the model runs
    guarded = Simulator(model_sim.policy, SimConfig(batch=BatchConfig(max_sim_agents=256)))
    with pytest.raises(ConfigError, match=r"'many-agents' has 300 agents to simulate.*max_sim_agents is 256"):
        guarded.rollout([scene])
