"""The pieces of the ``CACHED_PREFIX`` text fusion (:class:`prosim.model.text_config.TextFusion`).

* :class:`PrefixCache`: a bounded in-memory LRU of per-sentence key/value caches.
* :func:`slot_codes`: the fixed vectors an agent reference ``<A_i>`` / ``<ego>`` is embedded as in a
  sentence (deterministic in ``i``, independent of the scene, so a sentence's cache is too).
* :func:`run_layers`: the decoder layers of a Llama-style Hugging Face LM run by hand, so that a batch of
  agent tokens can attend to a padded, concatenated prefix of key/value caches and to themselves only
  (each agent token's output then depends on the text and on that agent alone, not on the other agents
  or their order). It calls the LM's own modules (norms, projections with their LoRA adapters, rotary
  embedding, MLP), so a Hugging Face Llama directory, the SmolLM2 GGUF and the tiny test Llama all go
  through the same code.

Shapes: ``H`` LM hidden size, ``h`` attention heads, ``g`` key/value heads, ``d`` head size,
``P`` prefix tokens, ``A`` agent tokens.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from prosim.errors import ConfigError

#: Version of the slot codes; part of every cache key (a change must never reuse an old cache).
SLOT_CODE_VERSION = 1
_CODE_SEED = 0x5A07


class PrefixCache:
    """Bounded LRU of per-sentence key/value caches (``list`` over layers of ``(k [g, L, d], v [g, L, d])``).

    Args:
        max_bytes: bound of the stored tensors' bytes; the least recently used entries are dropped to fit
            (an entry larger than the bound is not stored).

    ``hits`` / ``misses`` count :meth:`get` calls. Thread-safe.
    """

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = int(max_bytes)
        self.hits = 0
        self.misses = 0
        self.nbytes = 0
        self._entries: OrderedDict[Hashable, tuple[Any, int]] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._entries

    def get(self, key: Hashable) -> Any | None:
        """The entry of ``key`` (now the most recently used), or None."""
        with self._lock:
            hit = self._entries.get(key)
            if hit is None:
                self.misses += 1
                return None
            self._entries.move_to_end(key)
            self.hits += 1
            return hit[0]

    def put(self, key: Hashable, value: Any, nbytes: int) -> None:
        """Store ``value`` (``nbytes`` large), dropping least recently used entries to stay in the bound."""
        with self._lock:
            old = self._entries.pop(key, None)
            if old is not None:
                self.nbytes -= old[1]
            if nbytes > self.max_bytes:
                return
            while self._entries and self.nbytes + nbytes > self.max_bytes:
                _, (_, n) = self._entries.popitem(last=False)
                self.nbytes -= n
            self._entries[key] = (value, int(nbytes))
            self.nbytes += int(nbytes)

    def clear(self) -> None:
        """Drop every entry (the hit / miss counts stay)."""
        with self._lock:
            self._entries.clear()
            self.nbytes = 0


def slot_codes(slots: Tensor, ego: Tensor, width: int, scale: float) -> Tensor:
    """Fixed reference codes ``[..., width]`` (float32): one seeded Gaussian vector per agent slot, scaled
    to ``scale`` per element (the LM's token-embedding scale); where ``ego`` is True the ``<ego>`` code.

    Args:
        slots: integer tensor of agent slots (any shape; ignored where ``ego``).
        ego: bool tensor of the same shape.
    """
    flat = torch.where(ego, -1, slots).reshape(-1).tolist()
    table = {s: _code(int(s), width) for s in set(flat)}
    out = torch.stack([table[s] for s in flat]) if flat else torch.zeros(0, width)
    return (out * scale).reshape(*slots.shape, width)


def _code(slot: int, width: int) -> Tensor:
    g = torch.Generator().manual_seed(_CODE_SEED * 1_000_003 + SLOT_CODE_VERSION * 7919 + slot + 1)
    return torch.randn(width, generator=g)


def check_llama_like(decoder: Any) -> None:
    """Raise :class:`ConfigError` unless ``decoder`` has the Llama-style modules :func:`run_layers` uses."""
    layers = getattr(decoder, "layers", None)
    ok = (
        layers is not None and len(layers) > 0 and hasattr(decoder, "rotary_emb") and hasattr(decoder, "norm")
    )
    if ok and layers is not None:
        for layer in layers:
            attn = getattr(layer, "self_attn", None)
            need = ("q_proj", "k_proj", "v_proj", "o_proj", "head_dim")
            if attn is None or not all(hasattr(attn, n) for n in need):
                ok = False
            if not all(hasattr(layer, n) for n in ("input_layernorm", "post_attention_layernorm", "mlp")):
                ok = False
            elif not all(hasattr(layer.mlp, n) for n in ("gate_proj", "up_proj", "down_proj", "act_fn")):
                ok = False
    if not ok:
        raise ConfigError(
            "fusion=cached_prefix needs a Llama-style LM (decoder layers with self_attn.q/k/v/o_proj, "
            "input/post-attention norms, an MLP and a rotary embedding); use fusion=in_sequence for this LM",
            field="fusion",
        )


def _rotate_half(x: Tensor) -> Tensor:
    x1, x2 = x.chunk(2, dim=-1)
    return torch.cat((-x2, x1), dim=-1)


def _rope(x: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
    """``x [n, heads, L, d]`` rotated by ``cos`` / ``sin [n, L, d]`` (Llama's rotary embedding)."""
    return x * cos[:, None] + _rotate_half(x) * sin[:, None]


def _heads(x: Tensor, n_heads: int, d: int) -> Tensor:
    n, length, _ = x.shape
    return x.view(n, length, n_heads, d).transpose(1, 2)


def _lin(module: Any, base_only: bool) -> Any:
    return getattr(module, "base_layer", module) if base_only else module


def _mlp(mlp: Any, base_only: bool) -> Any:
    """Llama's gated MLP, its linear layers without LoRA when ``base_only``."""
    if not base_only:
        return mlp

    def run(x: Tensor) -> Tensor:
        gate, up, down = (_lin(getattr(mlp, n), True) for n in ("gate_proj", "up_proj", "down_proj"))
        return down(mlp.act_fn(gate(x)) * up(x))

    return run


def run_layers(
    decoder: Any,
    x: Tensor,
    position_ids: Tensor,
    prefix: list[tuple[Tensor, Tensor]] | None = None,
    prefix_mask: Tensor | None = None,
    causal: bool = False,
    self_mask: Tensor | None = None,
    keep_kv: bool = False,
    final_norm: bool = True,
    base_only: bool = False,
) -> tuple[Tensor | None, list[tuple[Tensor, Tensor]]]:
    """Run ``decoder``'s layers over ``x`` by hand.

    Args:
        decoder: a Llama-style decoder (``LlamaModel``; see :func:`check_llama_like`).
        x: ``[n, L, H]`` input embeddings (the LM's dtype).
        position_ids: ``[n, L]`` positions of ``x`` (for the rotary embedding).
        prefix: per layer ``(k, v)`` of shape ``[n, g, P, d]`` (keys already rotated): the tokens of
            ``x`` attend to these and to themselves. None = no prefix.
        prefix_mask: ``[n, P]`` bool, True for real prefix tokens.
        causal: the tokens of ``x`` attend causally to each other (a sentence); else each attends only to
            the prefix and to itself (agent tokens).
        self_mask: ``[L, L]`` bool, which tokens of ``x`` each token attends to (overrides ``causal``; e.g.
            block-diagonal causal for several sentences packed into one row).
        keep_kv: return each layer's ``(k, v)`` of ``x`` (``[n, g, L, d]``, keys rotated).
        final_norm: apply the final norm and return the hidden states; False skips the last layer's MLP
            and returns None for them (what a prefix build needs is only the key/value caches).
        base_only: bypass LoRA adapters (peft's ``base_layer`` of each adapted linear layer): the frozen
            LM, without toggling the adapters (so a concurrent call is never affected).

    Returns:
        ``(hidden [n, L, H] or None, kv)``.
    """
    n, length, _ = x.shape
    cos, sin = decoder.rotary_emb(x, position_ids)
    layers = list(decoder.layers)
    kv_out: list[tuple[Tensor, Tensor]] = []
    eye = torch.eye(length, dtype=torch.bool, device=x.device)
    own = self_mask if self_mask is not None else torch.tril(torch.ones_like(eye)) if causal else eye
    if prefix is not None:
        pm = (
            prefix_mask if prefix_mask is not None else torch.ones(n, prefix[0][0].shape[2], dtype=torch.bool)
        )
        mask = torch.cat([pm[:, None, :].expand(n, length, -1), own[None].expand(n, -1, -1)], dim=2)[:, None]
    else:
        mask = own[None, None]
    for li, layer in enumerate(layers):
        attn = layer.self_attn
        d = int(attn.head_dim)
        h = layer.input_layernorm(x)
        q, k, v = (
            _lin(attn.q_proj, base_only)(h),
            _lin(attn.k_proj, base_only)(h),
            _lin(attn.v_proj, base_only)(h),
        )
        g = k.shape[-1] // d  # key/value heads (grouped-query attention when fewer than q's heads)
        q, k, v = _heads(q, q.shape[-1] // d, d), _heads(k, g, d), _heads(v, g, d)
        q, k = _rope(q, cos, sin), _rope(k, cos, sin)
        if keep_kv:
            kv_out.append((k, v))
        if prefix is not None:
            k = torch.cat([prefix[li][0], k], dim=2)
            v = torch.cat([prefix[li][1], v], dim=2)
        rep = q.shape[1] // g
        if rep > 1:
            k, v = k.repeat_interleave(rep, dim=1), v.repeat_interleave(rep, dim=1)
        o = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, scale=float(attn.scaling))
        x = x + _lin(attn.o_proj, base_only)(o.transpose(1, 2).reshape(n, length, -1))
        if not final_norm and li == len(layers) - 1:
            return None, kv_out
        x = x + _mlp(layer.mlp, base_only)(layer.post_attention_layernorm(x))
    return decoder.norm(x), kv_out


__all__ = ["SLOT_CODE_VERSION", "PrefixCache", "check_llama_like", "run_layers", "slot_codes"]
