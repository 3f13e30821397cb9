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


def test_replan_interactions_need_the_pair_encoder():
    from prosim.errors import ConfigError

    with pytest.raises(ConfigError, match="interaction_prompts") as err:
        ModelConfig(**TINY, replan_interactions=True)
    assert err.value.field == "replan_interactions"


def test_replan_interactions_start_as_the_checkpoint_they_are_loaded_from(scene, tmp_path):
    """A stage that adds the re-plan encoding loads weights without it (the module starts fresh) and, its
    output layer starting at zero, rolls out exactly as those weights do until it trains."""
    from safetensors.torch import save_file

    from prosim.train.module import load_model_weights

    torch.manual_seed(0)
    old = ProSimModel(ModelConfig(**TINY, interaction_prompts=True)).eval()
    torch.manual_seed(1)
    new = ProSimModel(ModelConfig(**TINY, interaction_prompts=True, replan_interactions=True)).eval()
    path = tmp_path / "old.safetensors"
    save_file({k: v.contiguous() for k, v in old.state_dict().items()}, str(path))
    load_model_weights(new, str(path))
    batch = collate([scene], [_prompts(scene, InteractionType.FOLLOWING)])
    with torch.no_grad():
        r_old = old.rollout(batch, num_rollouts=2, generator=torch.Generator().manual_seed(3))
        r_new = new.rollout(batch, num_rollouts=2, generator=torch.Generator().manual_seed(3))
    assert torch.equal(r_old.position, r_new.position)


def test_the_replan_interaction_term_reads_the_pair_as_it_is_now():
    from prosim.model.interaction_encoder import InteractionTensors, ReplanInteractionEncoder

    torch.manual_seed(0)
    enc = ReplanInteractionEncoder(ModelConfig(**TINY, interaction_prompts=True)).eval()
    pos = torch.tensor([[[0.0, 0.0], [12.0, 3.0], [-5.0, 8.0]]])
    head = torch.tensor([[0.1, -0.4, 2.0]])
    inter = InteractionTensors(
        torch.tensor([[int(INTERACTION_TAGS.index("Following"))]]),
        torch.tensor([[[0, 1]]]),
        torch.tensor([[[0.0, 4.0]]]),
        torch.ones(1, 1, dtype=torch.bool),
    )
    now = torch.zeros(1)
    assert torch.equal(enc(pos, head, now, inter), torch.zeros(1, 3, 32))  # starts at zero
    with torch.no_grad():
        torch.nn.init.normal_(enc.proj.weight)
        torch.nn.init.normal_(enc.proj.bias)
    out = enc(pos, head, now, inter)
    assert out[0, 2].abs().sum() == 0 and out[0, :2].abs().sum(-1).gt(0).all()  # only the pair's agents
    # the leader 5 m further on changes the follower's term; so does time passing (the time left)
    moved = pos.clone()
    moved[0, 1] += torch.tensor([5.0 * math.cos(-0.4), 5.0 * math.sin(-0.4)])
    assert not torch.allclose(enc(moved, head, now, inter)[0, 0], out[0, 0])
    assert not torch.allclose(enc(pos, head, torch.full((1,), 2.0), inter)[0, 0], out[0, 0])
    # a rigid motion of the whole scene changes nothing
    c, s = math.cos(0.7), math.sin(0.7)
    rot = torch.tensor([[c, -s], [s, c]])
    out2 = enc(pos @ rot.T + torch.tensor([100.0, -40.0]), head + 0.7, now, inter)
    torch.testing.assert_close(out2, out, atol=1e-4, rtol=1e-4)
    # no interaction: no term, whatever the bias
    empty = InteractionTensors(inter.tag, inter.slots, inter.interval, torch.zeros(1, 1, dtype=torch.bool))
    assert torch.equal(enc(pos, head, now, empty), torch.zeros(1, 3, 32))
