"""Tokens read per scene (prosim.eval.text_tokens): what `prosim eval` reports so truncation is visible."""

from __future__ import annotations

import pytest

from prosim.eval.runner import build_prompt_pools
from prosim.eval.text_tokens import text_token_stats, token_line
from prosim.synth.embedded import embedded_scenes


@pytest.mark.slow
def test_token_counts_and_truncation_per_ratio(single_torch_thread) -> None:
    pytest.importorskip("peft")
    from prosim.model import ProSimModel
    from prosim.model.synthetic import tiny_model_config
    from prosim.sim import IDM

    scenes = [embedded_scenes().load(i) for i in (0, 2)]
    pools = build_prompt_pools(scenes, seed=0)
    assert text_token_stats(IDM(), pools, (0.5,)) is None  # no text module: nothing to report
    model = ProSimModel(
        tiny_model_config(text={"lm_path": "builtin:tiny", "max_agents": 64, "max_text_tokens": 64})
    )
    stats = text_token_stats(model, pools, (0.25, 0.5, 1.0))
    assert stats["max_text_tokens"] == 64
    text = model.generator.text
    for r, key in ((0.25, "25"), (0.5, "50"), (1.0, "100")):
        counts = [len(text.tokenize(p.sample(("text",), r).text)) for p in pools]
        s = stats[key]
        assert s["scenes"] == 2 and s["tokens_max"] == max(counts)
        assert s["truncated_scenes"] == sum(c > 64 for c in counts)
        assert s["read_mean"] == pytest.approx(sum(min(c, 64) for c in counts) / 2)
    # more sentences, more tokens: 100 % of the labelled text does not fit 64 tokens
    assert stats["25"]["tokens_mean"] < stats["50"]["tokens_mean"] < stats["100"]["tokens_mean"]
    assert stats["100"]["truncated_scenes"] == 2
    assert "100 %" in token_line("m", stats) and "2/2 truncated" in token_line("m", stats)


@pytest.mark.slow
def test_token_counts_with_cached_prefix(single_torch_thread) -> None:
    """With fusion=cached_prefix the report counts tokens per sentence (each with its begin token) and what is
    read after max_sentence_tokens / max_prefix_tokens; 100 % of the labelled text is read in full."""
    pytest.importorskip("peft")
    from prosim.model import ProSimModel
    from prosim.model.synthetic import tiny_model_config

    scenes = [embedded_scenes().load(i) for i in (0, 2)]
    pools = build_prompt_pools(scenes, seed=0)

    def model(**text):
        return ProSimModel(
            tiny_model_config(text={"lm_path": "builtin:tiny", "fusion": "cached_prefix", **text})
        )

    stats = text_token_stats(model(), pools, (0.5, 1.0))
    assert stats["fusion"] == "cached_prefix" and stats["max_text_tokens"] == 2048
    assert stats["100"]["truncated_scenes"] == 0 and stats["100"]["read_mean"] == stats["100"]["tokens_mean"]
    assert stats["100"]["tokens_mean"] > 64  # more than the 64 the in-sequence test above cuts to
    cut = model(max_sentence_tokens=6)
    text = cut.generator.text
    stats = text_token_stats(cut, pools, (1.0,))
    sentences = [text.sentences(p.sample(("text",), 1.0).text) for p in pools]
    read = [sum(min(len(text.tokenize(s)), 6) for s in ss) for ss in sentences]
    assert stats["100"]["read_mean"] == pytest.approx(sum(read) / 2) and stats["100"]["truncated_scenes"] == 2
    assert "read" in token_line("m", stats)


@pytest.mark.slow
def test_a_grammar_reading_model_reports_the_sentences_read_as_tags(single_torch_thread) -> None:
    pytest.importorskip("peft")
    from prosim.labels.text import interpret_text
    from prosim.model import ProSimModel
    from prosim.model.synthetic import tiny_model_config

    scenes = [embedded_scenes().load(i) for i in (0, 2)]
    pools = build_prompt_pools(scenes, seed=0)
    text = {"lm_path": "builtin:tiny", "fusion": "cached_prefix"}
    plain = text_token_stats(ProSimModel(tiny_model_config(text=text)), pools, (1.0,), scenes)
    assert "parsed_mean" not in plain["100"]  # the paper's design: nothing is parsed
    model = ProSimModel(tiny_model_config(text={**text, "interpret": "grammar"}))
    assert "parsed_mean" not in text_token_stats(model, pools, (1.0,))["100"]  # no scenes, no parse
    stats = text_token_stats(model, pools, (1.0,), scenes)
    want = [interpret_text(p.sample(("text",), 1.0), s)[1].parsed for p, s in zip(pools, scenes)]
    assert stats["100"]["parsed_mean"] == pytest.approx(sum(want) / 2) and sum(want) > 0
    assert "read as tags by the grammar" in token_line("m", stats)
