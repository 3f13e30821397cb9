"""Tokens a model's text module reads per scene, so truncation can never go unnoticed in ``prosim eval``.

For every prompt ratio, the text condition's sampled sentences of each scene (the ones ``prosim eval`` gives
the model, :meth:`prosim.eval.sampling.PromptPool.sample`) are tokenized by the policy's text module
(agent references are one token each, as in the model) and compared with its ``max_text_tokens``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def text_token_stats(policy: Any, pools: Sequence[Any], ratios: Sequence[float]) -> dict[str, Any] | None:
    """Per ratio (key: percent, e.g. ``"50"``): ``scenes`` with text, ``sentences_mean``, ``tokens_mean`` /
    ``tokens_max`` (the whole sampled text), ``read_mean`` (tokens actually read, after truncation to
    ``max_text_tokens``), ``truncated_scenes``; plus ``max_text_tokens``. None when the policy has no text
    module."""
    module = getattr(getattr(policy, "generator", None), "text", None)
    if module is None:
        return None
    from prosim.eval.controllability import PromptType

    limit = int(module.config.max_text_tokens)
    out: dict[str, Any] = {"max_text_tokens": limit}
    for r in ratios:
        counts, sentences = [], []
        for pool in pools:
            text = pool.sample((PromptType.TEXT,), float(r)).text
            if text:
                counts.append(len(module.tokenize(text)))
                sentences.append(len(text.splitlines()))
        key = f"{100 * float(r):g}"
        if not counts:
            out[key] = {"scenes": 0}
            continue
        arr = np.asarray(counts)
        out[key] = {
            "scenes": len(counts),
            "sentences_mean": float(np.mean(sentences)),
            "tokens_mean": float(arr.mean()),
            "tokens_max": int(arr.max()),
            "read_mean": float(np.minimum(arr, limit).mean()),
            "truncated_scenes": int((arr > limit).sum()),
        }
    return out


def token_line(name: str, stats: dict[str, Any]) -> str:
    """One summary line: tokens per scene and truncation at each ratio."""
    parts = []
    for key, v in stats.items():
        if key == "max_text_tokens" or not v.get("scenes"):
            continue
        parts.append(
            f"{key} %: {v['tokens_mean']:.0f} tokens/scene (max {v['tokens_max']}), "
            f"{v['truncated_scenes']}/{v['scenes']} truncated"
        )
    return f"{name}: text tokens per scene (limit {stats['max_text_tokens']}): " + "; ".join(parts)


__all__ = ["text_token_stats", "token_line"]
