"""The MENTION_POOL text fusion: each agent reads the sentences that name it, by the frozen LM, cached."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from prosim.model.lm_loading import make_tiny_lm
from prosim.model.text import EGO_SLOT, TextConditioner, TextConfig, TextFusion

D = 16
TEXT = "let <A1> stop\nthe car <A_2> go left\n<ego> yield to <A3>\nthe scene is busy"


def _module(seed: int = 0, **options) -> TextConditioner:
    model, tokenizer = make_tiny_lm()
    torch.manual_seed(seed)
    return TextConditioner(
        TextConfig(policy_dim=D, fusion=TextFusion.MENTION_POOL, **options), model, tokenizer
    )


def _inputs(a: int = 5, b: int = 1, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    q = torch.randn(b, a, D, generator=torch.Generator().manual_seed(seed))
    return q, torch.ones(b, a, dtype=torch.bool)


def test_mentions_name_each_agent_in_turn() -> None:
    slots, reads = TextConditioner.mentions("<A4> follows <A_3> behind <ego>.")
    assert slots == [4, 3, EGO_SLOT]
    assert reads == [
        "the agent follows another agent behind another agent.",
        "another agent follows the agent behind another agent.",
        "another agent follows another agent behind the agent.",
    ]
    assert TextConditioner.mentions("nobody is named") == ([], [])
    assert TextConfig(fusion="mention_pool").fusion is TextFusion.MENTION_POOL


def test_only_named_agents_get_text_and_each_gets_its_own_reading() -> None:
    tc = _module()
    q, mask = _inputs(a=5)
    sdc = torch.tensor([0])
    out = tc(q, mask, [TEXT], sdc)
    named = {1, 2, 3, 0}  # <ego> is the SDC, slot 0
    for i in range(5):
        assert bool(out[0, i].abs().sum() > 0) == (i in named), i
    # <A1> "stop" and <A3> "yield" read different sentences: different outputs even for equal queries
    same_q = q.clone()
    same_q[0, 3] = same_q[0, 1]
    o2 = tc(same_q, mask, [TEXT], sdc)
    assert not torch.allclose(o2[0, 1], o2[0, 3])
    # the agent slots are not learned from the text: renumbering the agents permutes the outputs
    perm = [0, 3, 1, 2, 4]  # new slot of each old slot
    renamed = "let <A3> stop\nthe car <A_1> go left\n<ego> yield to <A2>\nthe scene is busy"
    q_p = torch.zeros_like(q)
    for old, new in enumerate(perm):
        q_p[0, new] = q[0, old]
    out_p = tc(q_p, mask, [renamed], sdc)
    for old, new in enumerate(perm):
        torch.testing.assert_close(out_p[0, new], out[0, old])


def test_readings_are_cached_shared_across_agent_numbers_and_carry_no_gradient() -> None:
    tc = _module()
    q, mask = _inputs()
    tc(q, mask, [TEXT])
    misses = tc.prefix_cache.misses
    assert misses == 4  # one reading per mention: <A1>, <A_2>, <ego>, <A3>
    tc(q, mask, ["let <A4> stop"])  # the same words about another agent: the same reading, from the cache
    assert tc.prefix_cache.misses == misses and tc.prefix_cache.hits >= 1
    feat = tc.prefix_cache.get(tc._reading_key("let the agent stop"))
    assert feat is not None and not feat.requires_grad and feat.shape == (2 * tc.lm_hidden,)
    # gradients reach the projection and the adaptors, never the frozen LM
    q.requires_grad_(True)
    tc(q, mask, [TEXT]).sum().backward()
    assert tc.mention_proj.weight.grad is not None and float(tc.mention_proj.weight.grad.abs().sum()) > 0
    assert q.grad is not None and float(q.grad[0, 4].abs().sum()) == 0.0  # <A4> not named in TEXT
    assert all(p.grad is None for n, p in tc.named_parameters() if "lora_" in n)


def test_batch_of_scenes_equals_each_scene_alone_and_the_limits_hold(caplog) -> None:
    tc = _module()
    q, mask = _inputs(a=5, b=3)
    texts = [TEXT, None, "let <A2> go\nlet <A4> stop"]
    out = tc(q, mask, texts)
    for i, t in enumerate(texts):
        alone = tc(q[i : i + 1], mask[i : i + 1], [t])
        torch.testing.assert_close(out[i : i + 1], alone)
    assert float(out[1].detach().abs().sum()) == 0.0
    n, read = tc.tokens_read(TEXT)
    assert n == read > 0 and tc.token_limit == tc.config.max_prefix_tokens
    short = _module(max_prefix_tokens=8)
    got = short(q[:1], mask[:1], [TEXT])
    assert float(got[0, 3].abs().sum()) == 0.0  # the last sentence, past the limit, is dropped
    with pytest.raises(Exception, match="A9"):
        tc(q[:1], mask[:1], ["let <A9> stop"])


def test_model_with_mention_pool_text_loads_weights_of_another_fusion(tmp_path, text_model_config) -> None:
    """A text stage switching the fusion starts from the earlier stage's weights: mention_proj starts fresh
    and the earlier fusion's slot projection is left out."""
    from safetensors.torch import save_file

    from prosim.model import ProSimModel
    from prosim.model.synthetic import synthetic_batch
    from prosim.train.module import load_model_weights

    config = text_model_config
    torch.manual_seed(0)
    old = ProSimModel(config("cached_prefix"))
    new = ProSimModel(config("mention_pool"))
    path = tmp_path / "old.safetensors"
    save_file({k: v.contiguous() for k, v in old.state_dict().items()}, str(path))
    load_model_weights(new, str(path))
    for k, v in new.state_dict().items():
        if "mention_proj" not in k:
            torch.testing.assert_close(v, old.state_dict()[k])
    batch = dataclasses.replace(synthetic_batch(batch_size=1, num_agents=4, seed=0), text=["let <A1> stop"])
    with torch.no_grad():
        ro = new.rollout(batch, 1, temperature=0.0)
    assert torch.isfinite(ro.position).all()
