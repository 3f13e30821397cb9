"""Tokens a model's text module reads per scene, so truncation can never go unnoticed in ``prosim eval``.

For every prompt ratio, the text condition's sampled sentences of each scene (the ones ``prosim eval`` gives
the model, :meth:`prosim.eval.sampling.PromptPool.sample`) are tokenized by the policy's text module
(agent references are one token each, as in the model) and compared with its ``max_text_tokens``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

#: the keys of the stats (and counts) that are not a ratio
_META = ("max_text_tokens", "fusion")


def text_token_stats(
    policy: Any, pools: Sequence[Any], ratios: Sequence[float], scenes: Sequence[Any] | None = None
) -> dict[str, Any] | None:
    """Per ratio (key: percent, e.g. ``"50"``): ``scenes`` with text, ``sentences_mean``, ``tokens_mean`` /
    ``tokens_max`` (the whole sampled text), ``read_mean`` (tokens actually read, after truncation to
    the module's limits: ``max_text_tokens``, or ``max_sentence_tokens`` / ``max_prefix_tokens`` with
    ``CACHED_PREFIX``), ``truncated_scenes``; plus ``max_text_tokens`` (the per-scene limit, ``max_prefix_tokens``
    with ``CACHED_PREFIX``) and ``fusion``; with ``scenes`` (one per pool) and a policy that reads its text
    through the sentence grammar (``text.interpret: grammar``) also ``parsed_mean``, the sentences per scene
    the grammar turned into tags. None when the policy has no text module."""
    counts = text_token_counts(policy, pools, ratios, scenes)
    return None if counts is None else token_stats_from_counts(counts)


def text_token_counts(
    policy: Any, pools: Sequence[Any], ratios: Sequence[float], scenes: Sequence[Any] | None = None
) -> dict[str, Any] | None:
    """The raw, mergeable counts behind :func:`text_token_stats`: ``max_text_tokens`` and, per ratio key,
    ``[tokens, tokens read, sentences]`` of each scene with text (in pool order; concatenate to merge), plus
    the sentences the grammar parsed into tags where ``scenes`` are given and the policy reads its text
    through the grammar. None when the policy has no text module."""
    module = getattr(getattr(policy, "generator", None), "text", None)
    if module is None:
        return None
    from prosim.eval.controllability import PromptType

    out: dict[str, Any] = {
        "max_text_tokens": int(module.token_limit),
        "fusion": str(module.config.fusion.value),
    }
    from prosim.sim import text_interpretation_of

    mode = text_interpretation_of(policy) if scenes is not None else "none"
    for r in ratios:
        per_scene = []
        for i, pool in enumerate(pools):
            prompts = pool.sample((PromptType.TEXT,), float(r))
            text = prompts.text
            if text:
                n, k = module.tokens_read(text)
                entry = [n, k, len(text.splitlines())]
                if mode != "none":
                    from prosim.labels.text import interpret_text

                    reading = interpret_text(prompts, scenes[i], free=mode == "free")[1]  # type: ignore[index]
                    entry.append(reading.parsed)
                per_scene.append(entry)
        out[f"{100 * float(r):g}"] = per_scene
    return out


def token_stats_from_counts(counts: dict[str, Any]) -> dict[str, Any]:
    """:func:`text_token_stats` from :func:`text_token_counts` (of one process, or merged)."""
    out: dict[str, Any] = {"max_text_tokens": int(counts["max_text_tokens"]), "fusion": counts["fusion"]}
    for key, per_scene in counts.items():
        if key in _META:
            continue
        if not per_scene:
            out[key] = {"scenes": 0}
            continue
        arr = np.asarray([e[0] for e in per_scene])
        read = np.asarray([e[1] for e in per_scene])
        out[key] = {
            "scenes": len(per_scene),
            "sentences_mean": float(np.mean([e[2] for e in per_scene])),
            "tokens_mean": float(arr.mean()),
            "tokens_max": int(arr.max()),
            "read_mean": float(np.mean(read)),
            "truncated_scenes": int((read < arr).sum()),
        }
        if all(len(e) > 3 for e in per_scene):
            out[key]["parsed_mean"] = float(np.mean([e[3] for e in per_scene]))
    return out


def token_line(name: str, stats: dict[str, Any]) -> str:
    """One summary line: tokens per scene and truncation at each ratio."""
    parts = []
    for key, v in stats.items():
        if key in _META or not v.get("scenes"):
            continue
        parts.append(
            f"{key} %: {v['tokens_mean']:.0f} tokens/scene (max {v['tokens_max']}, "
            f"{v['read_mean']:.0f} read), "
            f"{v['truncated_scenes']}/{v['scenes']} truncated"
            + (
                f", {v['parsed_mean']:.1f} of {v['sentences_mean']:.1f} sentences read as tags by the grammar"
                if "parsed_mean" in v
                else ""
            )
        )
    return f"{name}: text tokens per scene (limit {stats['max_text_tokens']}): " + "; ".join(parts)


__all__ = ["text_token_counts", "text_token_stats", "token_line", "token_stats_from_counts"]
