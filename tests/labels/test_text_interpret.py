"""Text read through the sentence grammar: :func:`prosim.labels.text.interpret_text` and the Simulator hook."""

from __future__ import annotations

import numpy as np
import pytest

from prosim.labels import LabelConfig, label_scene
from prosim.labels.text import interpret_text, parse_text
from prosim.prompts import ScenePrompts
from prosim.sim import ConstantVelocity, Simulator
from prosim.synth.embedded import embedded_scenes


@pytest.fixture(scope="module")
def labelled():
    scene = embedded_scenes().load(3)
    return scene, label_scene(scene, LabelConfig(seed=0))


def _tags(p: ScenePrompts) -> set[tuple]:
    acts = {
        (str(a.agent), x.tag.value, round(x.t_start, 1), round(x.t_end, 1))
        for a in p.agents
        for x in a.actions
    }
    its = {(x.tag.value, tuple(x.agents), round(x.t_start, 1), round(x.t_end, 1)) for x in p.interactions}
    return acts | its


def test_template_text_becomes_the_tags_it_states(labelled) -> None:
    scene, full = labelled
    text_only = ScenePrompts(scenario_id=full.scenario_id, text=full.text)
    out, reading = interpret_text(text_only, scene)
    assert out.text == full.text  # the text module still reads every sentence
    lines = parse_text(full.text, scene)
    assert reading.sentences == len(lines)
    stated = {
        (t.agents[0], t.tag, round(t.t_start, 1), round(t.t_end, 1))
        if s.kind == "action"
        else (t.tag, t.agents, round(t.t_start, 1), round(t.t_end, 1))
        for _, s in lines
        if s is not None and s.kind != "scene"
        for t in s.tags
    }
    assert stated and _tags(out) == stated and reading.tags_added == len(stated)
    # every tag the template text states is one the labeler found in the log
    assert _tags(out) <= _tags(full)
    # scene sentences are parsed but state no tag
    assert reading.parsed == sum(1 for _, s in lines if s is not None and s.kind != "scene")


def test_interpretation_adds_no_duplicates_and_keeps_other_prompts(labelled) -> None:
    scene, full = labelled
    once, _ = interpret_text(full, scene)  # the labels already hold every stated tag
    assert _tags(once) == _tags(full)
    assert [a.goal for a in once.agents] == [a.goal for a in full.agents]
    again, reading = interpret_text(once, scene)
    assert again is once and reading.tags_added == 0
    # unparsed wording and no text add nothing
    odd = ScenePrompts(scenario_id=full.scenario_id, text="please make <A3> do something unusual")
    assert interpret_text(odd, scene) == (odd, interpret_text(odd, scene)[1])
    assert interpret_text(odd, scene)[1].parsed == 0
    assert interpret_text(ScenePrompts(scenario_id="x"), scene)[1].sentences == 0


def test_an_agent_keeps_at_most_max_actions_tags(labelled) -> None:
    scene, full = labelled
    lines = [ln for ln in full.text.splitlines() if ln.strip()]
    out, _ = interpret_text(
        ScenePrompts(scenario_id=full.scenario_id, text="\n".join(lines)), scene, max_actions=1
    )
    assert all(len(a.actions) <= 1 for a in out.agents)


class _GrammarReader(ConstantVelocity):
    text_interpretation = "grammar"


def test_the_simulator_hands_a_grammar_reading_policy_the_stated_tags(labelled) -> None:
    scene, full = labelled
    text_only = [ScenePrompts(scenario_id=full.scenario_id, text=full.text)]
    plain_sim, reader = Simulator(ConstantVelocity()), Simulator(_GrammarReader())
    plain, read = plain_sim.collate([scene], text_only), reader.collate([scene], text_only)
    assert not plain.action_mask.any() and plain_sim.last_text_readings == []
    # the simulator keeps what the grammar read, sentence by sentence, for the callers that report it
    assert reader.last_text_readings == [interpret_text(text_only[0], scene)[1]]
    assert reader.last_text_readings[0].sentences == len(parse_text(full.text, scene))
    n_actions = sum(len(a.actions) for a in interpret_text(text_only[0], scene)[0].agents)
    assert int(read.action_mask.sum()) == n_actions > 0
    assert np.array_equal(np.asarray(read.text), np.asarray(plain.text))


def test_the_model_config_option_reaches_the_policy_attribute() -> None:
    from prosim.errors import ConfigError
    from prosim.model import ModelConfig, ProSimModel
    from prosim.model.text_config import TextConfig, TextInterpretation

    assert TextConfig().interpret is TextInterpretation.NONE  # the paper's design stays the default
    assert TextConfig(interpret="grammar").interpret is TextInterpretation.GRAMMAR
    with pytest.raises(ConfigError, match="grammar"):
        TextConfig(interpret="regex")
    assert (
        ProSimModel(ModelConfig(hidden_dim=32, encoder_layers=1)).text_interpretation
        is TextInterpretation.NONE
    )


def test_tags_the_simulation_cannot_take_are_not_added() -> None:
    """An agent not valid at the current step is not simulated, and an agent cannot interact with itself:
    their sentences stay for the text module, and the rollout runs."""
    scene = embedded_scenes().load(13)
    gone = int(np.flatnonzero(~scene.agents.valid[:, scene.current_index])[0])
    text = f"<A{gone}> keeps its lane during the whole scene.\n<A1> follows <A1> during the whole scene."
    prompts = ScenePrompts(scenario_id=scene.scenario_id, text=text)
    out, reading = interpret_text(prompts, scene)
    assert out is prompts and reading.parsed == 2 and reading.tags_added == 0
    batch = Simulator(_GrammarReader()).collate([scene], [prompts])
    assert not batch.action_mask.any()
    # a tag entirely past the horizon is not added either (here: a 3 s horizon)
    late = ScenePrompts(scenario_id=scene.scenario_id, text="Let <A1> accelerate from 5.0 s to 7.0 s.")
    assert interpret_text(late, scene, horizon=8.0)[1].tags_added == 1
    assert interpret_text(late, scene, horizon=3.0)[1].tags_added == 0
