"""The CACHED_PREFIX text fusion (late fusion over frozen, cached, sentence-level key/value caches)."""

from __future__ import annotations

import logging

import pytest
import torch

from prosim.errors import ConfigError
from prosim.model.lm_loading import make_tiny_lm
from prosim.model.text import TextConditioner, TextConfig, TextFusion
from prosim.model.text_prefix import PrefixCache, run_layers, slot_codes
from prosim.utils.logonce import counted_warnings, log_counted_summary

D = 16
TEXT = "let <A1> stop\nthe car <A_2> go left\n<ego> yield to <A3>"


def _module(seed: int = 0, **options) -> TextConditioner:
    model, tokenizer = make_tiny_lm()
    torch.manual_seed(seed)
    options.setdefault("fusion", TextFusion.CACHED_PREFIX)
    return TextConditioner(TextConfig(policy_dim=D, **options), model, tokenizer)


def _inputs(a: int = 5, b: int = 1, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    q = torch.randn(b, a, D, generator=torch.Generator().manual_seed(seed))
    return q, torch.ones(b, a, dtype=torch.bool)


def test_config_option_and_default():
    assert TextConfig().fusion is TextFusion.IN_SEQUENCE  # the paper's design stays the default
    assert TextConfig(fusion="cached_prefix").fusion is TextFusion.CACHED_PREFIX
    with pytest.raises(ConfigError, match="cached_prefix"):
        TextConfig(fusion="late")
    with pytest.raises(ConfigError):
        TextConfig(max_sentence_tokens=0)
    # IN_SEQUENCE builds exactly the old module: no new parameters, so old checkpoints load unchanged
    model, tok = make_tiny_lm()
    old = TextConditioner(TextConfig(policy_dim=D), model, tok)
    assert not hasattr(old, "slot_proj") and not any("slot_proj" in k for k in old.state_dict())
    assert any(k.startswith("slot_proj") for k in _module().state_dict())


def test_prefix_cache_lru_and_bound():
    c = PrefixCache(max_bytes=100)
    c.put("a", 1, 40)
    c.put("b", 2, 40)
    assert c.get("a") == 1  # a is now the most recent
    c.put("c", 3, 40)  # over the bound: b (least recent) goes
    assert "b" not in c and c.get("b") is None and c.get("c") == 3 and c.nbytes == 80
    c.put("huge", 4, 101)  # larger than the bound: not stored, nothing evicted
    assert "huge" not in c and len(c) == 2
    c.put("a", 5, 10)  # replacing an entry updates its size
    assert c.get("a") == 5 and c.nbytes == 50
    assert (c.hits, c.misses) == (3, 1)


def test_each_sentence_is_encoded_once_and_reused():
    tc = _module()
    q, mask = _inputs()
    tc(q, mask, [TEXT])
    assert (tc.prefix_cache.misses, tc.prefix_cache.hits, len(tc.prefix_cache)) == (3, 0, 3)
    tc(q, mask, [TEXT])  # a re-run (or a new rollout of the scene) reads every sentence from the cache
    assert (tc.prefix_cache.misses, tc.prefix_cache.hits) == (3, 3)
    # a random subset of the scene's sentences (a training step, a prompt ratio) reuses them; a new one misses
    tc(q, mask, ["<ego> yield to <A3>\nlet <A1> stop\nlet <A4> go"])
    assert (tc.prefix_cache.misses, tc.prefix_cache.hits) == (4, 5)
    # the cached tensors are constants: no graph, no gradient
    kv = tc.prefix_cache.get(tc._sentence_key("let <A1> stop"))
    assert kv is not None and len(kv) == 2 and all(not k.requires_grad and not v.requires_grad for k, v in kv)
    # a bounded cache evicts and still gives the same output
    small = _module(prefix_cache_mb=1)
    small.prefix_cache.max_bytes = 2 * small.prefix_cache.nbytes + 5000  # about one sentence
    torch.testing.assert_close(small(q, mask, [TEXT]), tc(q, mask, [TEXT]))
    assert len(small.prefix_cache) < 3


def test_output_does_not_depend_on_the_cache_or_the_batch():
    """Cache purity: a scene's q_L is the same whatever was encoded before and whatever it is batched with."""
    q, mask = _inputs(b=2)
    fresh = _module()
    alone = fresh(q[:1], mask[:1], [TEXT])
    used = _module()
    used(q, mask, ["let <A1> go left\nthe car <A2> stop", "<A3> yield to <ego>\nlet <A1> stop"])
    used(q[1:], mask[1:], ["slow down <A4>"])
    torch.testing.assert_close(used(q[:1], mask[:1], [TEXT]), alone, rtol=0, atol=1e-6)
    both = used(q, mask, [TEXT, "let <A4> overtake <A0>"])
    torch.testing.assert_close(both[:1], alone, rtol=0, atol=1e-6)
    used.prefix_cache.clear()
    torch.testing.assert_close(used(q[:1], mask[:1], [TEXT]), alone, rtol=0, atol=1e-6)
    # and it does depend on the text
    assert not torch.allclose(used(q[:1], mask[:1], ["let <A1> go"]), alone)


def test_hand_run_layers_match_the_hugging_face_decoder():
    tc = _module()
    dec = tc._decoder
    ids = torch.tensor([[2, 5, 6, 7, 8, 9]])
    x = tc._embed(ids)
    pos = torch.arange(6)[None]
    with torch.no_grad():
        ref = dec(inputs_embeds=x, position_ids=pos).last_hidden_state
        h, kv = run_layers(dec, x, pos, causal=True, keep_kv=True)
        torch.testing.assert_close(h, ref)
        # an agent token over a cached prefix = the same token appended to the sequence (one agent: causal
        # attention and "prefix + itself" coincide), at position P
        prefix = [(k[:, :, :5], v[:, :, :5]) for k, v in kv]
        agent = torch.randn(1, 1, x.shape[-1])
        full = dec(
            inputs_embeds=torch.cat([x[:, :5], agent], 1), position_ids=torch.tensor([[0, 1, 2, 3, 4, 40]])
        ).last_hidden_state[:, -1:]
        got, _ = run_layers(dec, agent, torch.tensor([[40]]), prefix, torch.ones(1, 5, dtype=torch.bool))
        torch.testing.assert_close(got, full)


def test_agent_tokens_attend_to_the_prefix_and_themselves_only():
    """Each agent's q_L depends on its own q_rho and the text, not on the other agents' queries."""
    tc = _module()
    q, mask = _inputs(a=5)
    base = tc(q, mask, [TEXT])
    q2 = q.clone()
    q2[0, 4] += 1.0
    other = tc(q2, mask, [TEXT])
    torch.testing.assert_close(other[0, :4], base[0, :4], rtol=0, atol=1e-6)
    assert not torch.allclose(other[0, 4], base[0, 4])
    # padded (masked) agent slots get q_L = 0; scenes without text too
    mask2 = mask.clone()
    mask2[0, 4] = False
    out = tc(torch.cat([q, q]), torch.cat([mask2, mask]), ["let <A1> stop", None])
    assert (out[0, 4] == 0).all() and (out[1] == 0).all() and out[0, 1].abs().sum() > 0
    # only the real slots run; the others' q_L is as when every slot runs
    torch.testing.assert_close(out[0, :4], tc(q, mask, ["let <A1> stop"])[0, :4], rtol=0, atol=1e-6)


def test_slot_codes_are_fixed_per_slot():
    a = slot_codes(torch.tensor([0, 3, 3]), torch.tensor([False, False, True]), 8, 1.0)
    b = slot_codes(torch.tensor([3]), torch.tensor([False]), 8, 1.0)
    torch.testing.assert_close(a[1], b[0])  # deterministic, independent of the call
    assert not torch.allclose(a[0], a[1]) and not torch.allclose(a[1], a[2])  # ego has its own code


def _named_agent_accuracy(ablate: bool) -> int:
    """Train a tiny module for 60 steps to put q_L on the agent a sentence names (random q_rho every step,
    so the agents differ only by their slot), then count on 30 fresh scenes how often the named agent has
    the largest q_L (3 agents: chance is 10 / 30). ``ablate``: no slot embedding on the agent tokens."""
    tc = _module()
    if ablate:
        with torch.no_grad():
            tc.slot_proj.weight.zero_()
        tc.slot_proj.weight.requires_grad_(False)
    a, b = 3, 4
    g = torch.Generator().manual_seed(0)
    opt = torch.optim.Adam(tc.trainable_parameters(), lr=1e-2)
    for step in range(60):
        named = [(step + j) % a for j in range(b)]
        target = torch.zeros(b, a, D)
        target[torch.arange(b), named] = 1.0
        out = tc(
            torch.randn(b, a, D, generator=g),
            torch.ones(b, a, dtype=torch.bool),
            [f"let <A{k}> stop" for k in named],
        )
        opt.zero_grad()
        (out - target).pow(2).mean().backward()
        opt.step()
    named = [i % a for i in range(30)]
    with torch.no_grad():
        out = tc(
            torch.randn(30, a, D, generator=g),
            torch.ones(30, a, dtype=torch.bool),
            [f"let <A_{k}> stop" for k in named],
        )
    return int((out.norm(dim=-1).argmax(1) == torch.tensor(named)).sum())


@pytest.mark.slow
def test_slot_embedding_connects_the_named_agent():
    """A sentence naming <A_k> reaches agent k: the agent tokens differ only by their slot embedding, so the
    named agent can be found only through it (the ablated module stays near chance)."""
    assert _named_agent_accuracy(ablate=False) >= 27
    assert _named_agent_accuracy(ablate=True) <= 20


def test_gradients_reach_slot_embedding_adaptors_and_agent_lora_only():
    tc = _module()
    q, mask = _inputs()
    opt = torch.optim.SGD(tc.trainable_parameters(), lr=0.1)
    for _ in range(2):  # LoRA B starts at zero: A gets gradient once B has moved
        opt.zero_grad()
        tc(q, mask, [TEXT]).pow(2).sum().backward()
        opt.step()
    named = dict(tc.named_parameters())
    trainable = {n for n, p in named.items() if p.requires_grad}
    assert "slot_proj.weight" in trainable
    assert all(("lora_" in n) or n.startswith(("adaptor_", "slot_proj")) for n in trainable)
    assert all(named[n].grad is not None and named[n].grad.abs().sum() > 0 for n in trainable)
    assert all(p.grad is None for n, p in named.items() if not p.requires_grad)
    # LoRA has moved, but a sentence's cache is still the frozen LM's: the same as an untrained module's
    assert any(p.abs().sum() > 0 for n, p in named.items() if "lora_B" in n)
    fresh = _module()
    for (k1, v1), (k2, v2) in zip(
        tc._sentence_kv(["slow down <A4>"])[0], fresh._sentence_kv(["slow down <A4>"])[0]
    ):
        torch.testing.assert_close(k1, k2, rtol=0, atol=0)
        torch.testing.assert_close(v1, v2, rtol=0, atol=0)


def test_truncation_is_logged_once_with_a_count(caplog):
    log_counted_summary()  # start from no counts
    q, mask = _inputs(b=3)
    with caplog.at_level(logging.WARNING, logger="prosim"):
        tc = _module(max_sentence_tokens=3)
        tc(q, mask, ["let the car <A1> stop and go", "let <A2> turn left now", "slow down"])
        tc(q, mask, ["let the car <A1> stop and go", "let <A2> turn left and", "stop"])  # 1 new long one
        first = [r for r in caplog.records if "max_sentence_tokens" in r.getMessage()]
        assert len(first) == 1 and "logged once" in first[0].getMessage()
        assert counted_warnings()["text.sentence_truncated"] == 3  # once per built (distinct) sentence
        old = _module(fusion=TextFusion.IN_SEQUENCE, max_text_tokens=4)
        old(q, mask, ["let the car <A1> stop", "let <A2> turn left now", "slow down"])
        assert len([r for r in caplog.records if "truncated to 4" in r.getMessage()]) == 1
        assert log_counted_summary() == {"text.sentence_truncated": 3, "text.truncated": 2}
    summary = [r.getMessage() for r in caplog.records][-2:]
    assert "3 sentences were truncated" in summary[0] and "2 scene texts were truncated" in summary[1]
    assert counted_warnings() == {}


def test_prefix_limit_and_tokens_read():
    tc = _module(max_sentence_tokens=4, max_prefix_tokens=7)
    lengths = [len(tc.tokenize(s)) for s in TEXT.splitlines()]
    assert tc.tokens_read(TEXT) == (sum(lengths), min(7, sum(min(n, 4) for n in lengths)))
    assert tc.token_limit == 7
    log_counted_summary()
    q, mask = _inputs()
    assert tc(q, mask, [TEXT]).shape == (1, 5, D)
    assert counted_warnings().get("text.prefix_truncated") == 1
    log_counted_summary()
    old = _module(fusion=TextFusion.IN_SEQUENCE, max_text_tokens=5)
    assert old.tokens_read(TEXT) == (len(old.tokenize(TEXT)), 5) and old.token_limit == 5


def test_model_with_cached_prefix_runs_once_per_scene_and_trains_from_in_sequence_weights(
    tmp_path, text_model_config
):
    """ProSimModel with fusion=cached_prefix: generate runs the text once per scene (prepare), and weights of
    a model without the cached-prefix parameters load into it with those starting fresh."""
    from safetensors.torch import save_file

    from prosim.model import ProSimModel
    from prosim.model.synthetic import synthetic_batch
    from prosim.train.module import load_model_weights

    config = text_model_config
    torch.manual_seed(0)
    old = ProSimModel(config("in_sequence"))
    new = ProSimModel(config("cached_prefix"))
    path = tmp_path / "old.safetensors"
    save_file({k: v.contiguous() for k, v in old.state_dict().items()}, str(path))
    load_model_weights(new, str(path))
    for k, v in old.state_dict().items():
        torch.testing.assert_close(new.state_dict()[k], v)
    batch = synthetic_batch(batch_size=1, num_agents=4, seed=0)
    import dataclasses

    batch = dataclasses.replace(batch, text=["let <A1> stop\n<ego> go"])
    text = new.generator.text
    new.prepare(batch, num_rollouts=2)
    assert text.prefix_cache.misses == 2
    new.prepare(batch, num_rollouts=2)
    assert (text.prefix_cache.misses, text.prefix_cache.hits) == (2, 2)
    # the other way round (new parameters a file lacks) is only forgiven for the fresh ones
    bad = tmp_path / "bad.safetensors"
    save_file({k: v.contiguous() for k, v in old.state_dict().items() if "adaptor_in" not in k}, str(bad))
    from prosim.errors import FormatError

    with pytest.raises(FormatError, match="adaptor_in"):
        load_model_weights(new, str(bad))


def test_named_agent_tokens_only():
    """agent_tokens=named: only the agents the text names (and the SDC for <ego>) get q_L, and theirs is the
    same as with every agent's token (the tokens do not see each other)."""
    from prosim.model.text_config import TextAgents

    assert TextConfig(agent_tokens="named").agent_tokens is TextAgents.NAMED
    with pytest.raises(ConfigError):
        TextConfig(agent_tokens="some")
    tc = _module(agent_tokens=TextAgents.NAMED)
    every = _module()
    every.load_state_dict(tc.state_dict())
    q, mask = _inputs(a=6, b=2)
    texts = [TEXT, "let <A5> stop"]
    out = tc(q, mask, texts, sdc_slot=torch.tensor([4, 0]))
    ref = every(q, mask, texts, sdc_slot=torch.tensor([4, 0]))
    named = [[1, 2, 3, 4], [5]]  # scene 0: <A1> <A_2> <A3> and <ego> = slot 4
    for b, slots in enumerate(named):
        others = [i for i in range(6) if i not in slots]
        torch.testing.assert_close(out[b, slots], ref[b, slots], rtol=0, atol=1e-6)
        assert (out[b, others] == 0).all() and (ref[b, others] != 0).any()
