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
    the module's limits: ``max_text_tokens``, or ``max_sentence_tokens`` / ``max_prefix_tokens`` with
    ``CACHED_PREFIX``), ``truncated_scenes``; plus ``max_text_tokens`` (the per-scene limit, ``max_prefix_tokens``
    with ``CACHED_PREFIX``) and ``fusion``. None when the policy has no text
    module."""
    module = getattr(getattr(policy, "generator", None), "text", None)
    if module is None:
        return None
    from prosim.eval.controllability import PromptType

    limit = int(module.token_limit)
    out: dict[str, Any] = {"max_text_tokens": limit, "fusion": str(module.config.fusion.value)}
    for r in ratios:
        counts, read, sentences = [], [], []
        for pool in pools:
            text = pool.sample((PromptType.TEXT,), float(r)).text
            if text:
                n, k = module.tokens_read(text)
                counts.append(n)
                read.append(k)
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
            "read_mean": float(np.mean(read)),
            "truncated_scenes": int((np.asarray(read) < arr).sum()),
        }
    return out


def token_line(name: str, stats: dict[str, Any]) -> str:
    """One summary line: tokens per scene and truncation at each ratio."""
    parts = []
    for key, v in stats.items():
        if key in ("max_text_tokens", "fusion") or not v.get("scenes"):
            continue
        parts.append(
            f"{key} %: {v['tokens_mean']:.0f} tokens/scene (max {v['tokens_max']}, "
            f"{v['read_mean']:.0f} read), "
            f"{v['truncated_scenes']}/{v['scenes']} truncated"
        )
    return f"{name}: text tokens per scene (limit {stats['max_text_tokens']}): " + "; ".join(parts)


__all__ = ["text_token_stats", "token_line"]
