"""Interaction prompts (the fifth prompt type): batch tensors, the pair encoder and its wiring."""

from __future__ import annotations

import math

import pytest
import torch

from prosim.batch import INTERACTION_TAGS, collate
from prosim.model import ModelConfig, ProSimModel
from prosim.model.interaction_encoder import InteractionEncoder
from prosim.prompts import InteractionTag, InteractionType, ScenePrompts

TINY = dict(hidden_dim=32, heads=4, encoder_layers=1, generator_layers=1, policy_layers=1, knn=8, pe_dim=16)


@pytest.fixture(scope="module")
def scene():
    import prosim.api as ps

    return ps.load_scene("embedded#2")


def _prompts(scene, tag=InteractionType.CUTS_IN, pair=(1, 2)):
    a, b = (scene.agents.ids[i] for i in pair)
    return ScenePrompts(interactions=[InteractionTag(tag=tag, agents=(a, b), t_start=0.5, t_end=3.0)])


def test_the_vocabulary_is_the_schema_order():
    assert INTERACTION_TAGS == tuple(t.value for t in InteractionType)


def test_collate_puts_interactions_on_agent_slots(scene):
    p = _prompts(scene)
    batch = collate([scene, scene], [p, None])
    batch.validate()
    assert batch.interaction.shape == (2, 1) and batch.interaction_mask.tolist() == [[True], [False]]
    assert INTERACTION_TAGS[int(batch.interaction[0, 0])] == "CutsIn"
    slots = batch.interaction_slots[0, 0].tolist()
    ids = [scene.agents.ids[int(batch.agent_index[0, s])] for s in slots]
    assert tuple(ids) == p.interactions[0].agents
    assert batch.interaction_time[0, 0].tolist() == pytest.approx([0.5, 3.0])
    assert collate([scene]).interaction.shape == (1, 0)


def test_off_by_default_and_the_batch_interactions_are_ignored(scene):
    torch.manual_seed(0)
    model = ProSimModel(ModelConfig(**TINY)).eval()
    assert model.generator.interactions is None
    assert not any("interactions" in k for k in model.state_dict())
    with torch.no_grad():
        plain = collate([scene], [ScenePrompts(interactions=())])
        tagged = collate([scene], [_prompts(scene)])
        # same slots either way (both agents are valid at the current step)
        assert torch.equal(plain.agent_index, tagged.agent_index)
        assert torch.equal(
            model.generate(plain, model.encode(plain)), model.generate(tagged, model.encode(tagged))
        )


def test_the_pair_encoder_joins_both_agents_prompt_sets_only(scene):
    torch.manual_seed(0)
    model = ProSimModel(ModelConfig(**TINY, interaction_prompts=True)).eval()
    plain = collate([scene], [ScenePrompts()])
    tagged = collate([scene], [_prompts(scene)])
    assert torch.equal(plain.agent_index, tagged.agent_index)
    with torch.no_grad():
        pi0 = model.generate(plain, model.encode(plain))
        pi1 = model.generate(tagged, model.encode(tagged))
    changed = (pi0 != pi1).any(-1)[0]
    slots = set(tagged.interaction_slots[0, 0].tolist())
    assert set(changed.nonzero().flatten().tolist()) == slots
    # gradients reach the encoder
    pi = model.generate(tagged, model.encode(tagged))
    pi[0, list(slots)].sum().backward()
    g = [p.grad for p in model.generator.interactions.parameters()]
    assert all(x is not None for x in g) and sum(float(x.abs().sum()) for x in g) > 0


def test_the_pair_encoding_is_frame_invariant_and_knows_the_roles():
    torch.manual_seed(0)
    enc = InteractionEncoder(ModelConfig(**TINY, interaction_prompts=True)).eval()
    pos = torch.tensor([[[0.0, 0.0], [12.0, 3.0], [-5.0, 8.0]]])
    head = torch.tensor([[0.1, -0.4, 2.0]])
    tag = torch.tensor([[int(INTERACTION_TAGS.index("Overtakes"))]])
    slots = torch.tensor([[[0, 1]]])
    time = torch.tensor([[[0.0, 4.0]]])
    mask = torch.ones(1, 1, dtype=torch.bool)
    e, m = enc(pos, head, tag, slots, time, mask)
    assert e.shape == (1, 3, 2, 32) and m[0].tolist() == [[True, False], [False, True], [False, False]]
    # a rigid motion of the whole scene changes nothing
    c, s = math.cos(0.7), math.sin(0.7)
    rot = torch.tensor([[c, -s], [s, c]])
    e2, _ = enc(pos @ rot.T + torch.tensor([100.0, -40.0]), head + 0.7, tag, slots, time, mask)
    torch.testing.assert_close(e2[m], e[m], atol=1e-4, rtol=1e-4)
    # "a overtakes b" is not "b overtakes a"
    e3, m3 = enc(pos, head, tag, slots.flip(-1), time, mask)
    assert not torch.allclose(e3[0, 0, 1], e[0, 0, 0])
