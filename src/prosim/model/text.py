"""Text prompting with a language model (paper Section 4.2 "Text Prompting with LLMs", Appendix A.2).

:class:`TextConditioner` turns a scene-level text prompt plus the prompt-conditioned policy queries
``q_rho`` into language-conditioned queries ``q_L`` (the Generator then forms ``pi = q_rho + q_L``):

1. A two-layer MLP adaptor maps each agent's query into the LM's embedding space:
   ``t_a[i] = MLP_in(q_rho[i])``.
2. The text is tokenized; every agent reference ``<Ai>`` / ``<A_i>`` becomes exactly one token (one
   reference token, :data:`AGENT_REF_TOKEN`, added to the tokenizer, plus ``<ego>``), and the slot ``i``
   it names is read from the text itself, so any number of agents can be referenced. The embedding of
   the reference token of ``<Ai>`` is *replaced* by ``t_a[i]`` ("Agent Token Replacement"); ``<ego>`` is
   replaced by the SDC slot's ``t_a``. No weight depends on the number of agents (the reference tokens'
   own embeddings are never used), so the module scales with the scene.
3. The agent tokens ``t_a[0..A-1]`` are appended after the text; the sequence runs through the LM
   (LoRA-adapted via peft, base weights frozen).
4. The last-layer hidden states at the ``A`` appended positions go through a second two-layer MLP
   adaptor: ``q_L[i] = MLP_out(h[O + i])``.

Batching: scenes may mix text and no text (``None`` or an empty string), different text lengths and
different agent counts. Only scenes with text run through the LM; the others get ``q_L = 0``.
Sequences are padded on the configured side with an attention mask; padded agent slots
(``agent_mask`` False) are masked out of attention and get ``q_L = 0``. Position ids follow the mask,
so left and right padding give the same result.

Agent references in the text must already name *batch slots* (the batching step rewrites the scene's
``<A_i>`` to slots). Both ``<A3>`` and ``<A_3>`` are accepted. A reference to a slot outside
``[0, A)`` or to a padded slot raises :class:`~prosim.errors.PromptValidationError`.

Fusion: the above is ``TextConfig.fusion = IN_SEQUENCE`` (the default). ``CACHED_PREFIX`` (late fusion)
encodes each sentence (line) of the text once with the frozen LM (LoRA bypassed), agent references embedded as
fixed slot codes (:func:`prosim.model.text_prefix.slot_codes`), and keeps its key/value cache in an
in-memory LRU (:attr:`TextConditioner.prefix_cache`) keyed by (sentence, LM identity, layers, dtype,
device, slot-code version, ``max_sentence_tokens``); a scene's prefix is the concatenation of its
sentences' caches. The agent tokens ``t_a[i] + W_slot c_i`` (``c_i`` the code of slot ``i``, plus the
``<ego>`` code's ``W_slot c_ego`` for the SDC; ``W_slot`` learned, identity at init) run through the
LoRA-adapted LM at position ``max_sentence_tokens``, each attending to the prefix and to itself only, and
``q_L[i] = MLP_out(h_i)``. A scene's output depends only on its own sentences and agents (never on what
was cached before), and gradients reach only ``W_slot``, LoRA (through the agent positions) and the
adaptors.

Compatibility: before references were read from the text, ``<A0>`` ... ``<A127>`` were 128 separate
added tokens (``TextConfig.max_agents``). The tokenizer splits the text around an added token the same
way whichever added token it is, so texts referencing agents below 128 give the same token sequence and
the same output as before; checkpoints written then (the shipped default) load unchanged.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from prosim.errors import ConfigError, PromptValidationError
from prosim.model.lm_loading import load_causal_lm
from prosim.model.text_config import PaddingSide, TextAgents, TextConfig, TextFusion
from prosim.model.text_prefix import SLOT_CODE_VERSION, PrefixCache, check_llama_like, run_layers, slot_codes
from prosim.utils.logonce import warn_counted

log = logging.getLogger(__name__)

_REF = re.compile(r"<A_?(\d+)>")
EGO_TOKEN = "<ego>"
_MENTION = re.compile(f"{_REF.pattern}|{re.escape(EGO_TOKEN)}")  # an agent reference or <ego>
#: the one tokenizer token every ``<Ai>`` reference is replaced by (its slot is kept aside)
AGENT_REF_TOKEN = "<|prosim_agent|>"
#: slot code of ``<ego>`` in :meth:`TextConditioner.encode` (resolved to the SDC slot in ``forward``)
EGO_SLOT = -2


def _mlp(d_in: int, d_hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, d_hidden), nn.GELU(), nn.Linear(d_hidden, d_out))


def _drop_frozen(module: TextConditioner, state_dict: dict, prefix: str, local_metadata: Any) -> None:
    for key in [k for k in state_dict if k.startswith(prefix) and k[len(prefix) :] in module._frozen]:
        del state_dict[key]


def _forgive_frozen(module: TextConditioner, incompatible: Any) -> None:
    incompatible.missing_keys[:] = [k for k in incompatible.missing_keys if not module._is_frozen_key(k)]


def _truncate_layers(model: Any, n: int) -> None:
    """Keep the first ``n`` decoder layers of a Hugging Face causal LM (Llama-style ``model.model.layers``)."""
    decoder = getattr(model, "model", None)
    layers = getattr(decoder, "layers", None)
    if decoder is None or layers is None or not 1 <= n <= len(layers):
        have = "no decoder layers" if layers is None else f"{len(layers)} layers"
        raise ConfigError(f"lm_layers={n} but the LM has {have}", field="lm_layers")
    decoder.layers = layers[:n]
    model.config.num_hidden_layers = n
    if hasattr(model.config, "layer_types") and model.config.layer_types is not None:
        model.config.layer_types = list(model.config.layer_types)[:n]


def _warn_sentence_truncated(tokens: int, limit: int, sentence: str) -> None:
    warn_counted(
        log,
        "text.sentence_truncated",
        "%d sentences were truncated to max_sentence_tokens (see the first warning)",
        "a text sentence has %d tokens; truncated to max_sentence_tokens=%d: %.60r",
        tokens,
        limit,
        sentence,
    )


def _warn_prefix_truncated(limit: int) -> None:
    warn_counted(
        log,
        "text.prefix_truncated",
        "%d scene texts were cut to max_prefix_tokens (see the first warning)",
        "a scene's text has more than max_prefix_tokens=%d tokens; the sentences after are dropped",
        limit,
    )


def agent_token(i: int) -> str:
    """How a text names batch slot ``i``: ``<Ai>``."""
    return f"<A{i}>"


class TextConditioner(nn.Module):
    """The LM text module: ``forward(q_rho, agent_mask, texts) -> q_L``.

    Args:
        config: :class:`TextConfig` (default: its defaults with ``policy_dim=128``).
        model: an already-built causal LM (e.g. from :func:`prosim.model.lm_loading.make_tiny_lm`);
            default: load ``config.lm_path``.
        tokenizer: its tokenizer (required with ``model``).

    Only the LoRA parameters and the two adaptors are trainable; the LM's own weights are frozen.
    """

    def __init__(
        self, config: TextConfig | None = None, model: Any | None = None, tokenizer: Any | None = None
    ) -> None:
        super().__init__()
        from peft import LoraConfig, get_peft_model

        config = TextConfig(policy_dim=128) if config is None else config
        if config.policy_dim is None:
            raise ConfigError(
                "the text module needs the policy width; set TextConfig.policy_dim (a ModelConfig "
                "fills it in with its hidden_dim)",
                field="policy_dim",
            )
        self.config = config
        if model is None:
            model, tokenizer = load_causal_lm(config.lm_path, config.lm_dtype, num_layers=config.lm_layers)
        elif tokenizer is None:
            raise ConfigError("a tokenizer is required together with a prebuilt model", field="tokenizer")
        tokens = [AGENT_REF_TOKEN, EGO_TOKEN]
        tokenizer.add_tokens(tokens, special_tokens=True)
        ids = tokenizer.convert_tokens_to_ids(tokens)
        if any(not isinstance(i, int) or i < 0 for i in ids):
            raise ConfigError("the tokenizer did not accept the agent reference tokens", field="tokenizer")
        self.tokenizer = tokenizer
        self._ref_id, self._ego_id = int(ids[0]), int(ids[1])
        self._pad_id = int(tokenizer.pad_token_id)

        if config.lm_layers is not None:
            _truncate_layers(model, int(config.lm_layers))
        for p in model.parameters():
            p.requires_grad_(False)
        lora = LoraConfig(
            r=config.lora_r,
            lora_alpha=config.lora_alpha,
            lora_dropout=config.lora_dropout,
            target_modules=list(config.lora_targets),
            bias="none",
        )
        self.lm = get_peft_model(model, lora)
        if config.gradient_checkpointing:
            self.lm.gradient_checkpointing_enable()
        hidden = int(self._embed.embedding_dim)
        self.lm_hidden = hidden
        width = config.adaptor_hidden or hidden
        self.adaptor_in = _mlp(config.policy_dim, width, hidden)
        self.adaptor_out = _mlp(hidden, width, config.policy_dim)
        if config.fusion in (TextFusion.CACHED_PREFIX, TextFusion.MENTION_POOL):
            check_llama_like(self._decoder)
            #: per-sentence key/value caches (CACHED_PREFIX) or per-mention readings (MENTION_POOL)
            self.prefix_cache = PrefixCache(int(config.prefix_cache_mb) * 2**20)
            weight = self._embed.weight.detach()
            base = [weight.double().sum().item()]
            base += [float(ly.self_attn.k_proj.weight.detach().double().sum()) for ly in self._decoder.layers]
            self._lm_id = (str(config.lm_path), len(self._decoder.layers), hash(tuple(base)))
        if config.fusion is TextFusion.CACHED_PREFIX:
            self._code_scale = 1.0
            self.slot_proj = nn.Linear(hidden, hidden, bias=False)  # the learned slot embedding W_slot c_i
            with torch.no_grad():
                self.slot_proj.weight.copy_(torch.eye(hidden))
        if config.fusion is TextFusion.MENTION_POOL:
            # an agent's reading of a sentence: [last-token state, mean state] (2H) -> H, added to t_a
            self.mention_proj = nn.Linear(2 * hidden, hidden)
        self._frozen = frozenset(
            k
            for k, v in self.state_dict(keep_vars=True).items()
            if not (isinstance(v, nn.Parameter) and v.requires_grad)
        )
        if not config.save_frozen_lm:
            self._register_state_dict_hook(_drop_frozen)
            self.register_load_state_dict_post_hook(_forgive_frozen)

    @property
    def _embed(self) -> nn.Embedding:
        return self.lm.get_input_embeddings()

    @property
    def _decoder(self) -> Any:
        """The decoder stack without the vocabulary head (e.g. ``LlamaModel``): only hidden states are used."""
        return self.lm.get_base_model().base_model

    def _is_frozen_key(self, key: str) -> bool:
        return any(key == f or key.endswith("." + f) for f in self._frozen)

    # ------------------------------------------------------------------ tokenization
    def encode(self, text: str) -> tuple[list[int], list[int]]:
        """Token ids of ``text`` and, per token, the batch slot it references.

        Every ``<Ai>`` / ``<A_i>`` is one token (:data:`AGENT_REF_TOKEN`) with slot ``i``; ``<ego>`` is one
        token with slot :data:`EGO_SLOT`; every other token has slot -1. Both lists have the same length.

        Raises :class:`PromptValidationError` if the text itself contains :data:`AGENT_REF_TOKEN`.
        """
        if AGENT_REF_TOKEN in text:
            raise PromptValidationError(
                f"text contains the reserved token {AGENT_REF_TOKEN!r}; name agents as <A_i>", field="text"
            )
        refs = [int(m.group(1)) for m in _REF.finditer(text)]
        ids = list(self.tokenizer(_REF.sub(AGENT_REF_TOKEN, text), add_special_tokens=True)["input_ids"])
        where = [k for k, t in enumerate(ids) if t == self._ref_id]
        if len(where) != len(refs):  # an added token is never merged or split; guard a broken tokenizer
            raise ConfigError(
                f"the tokenizer produced {len(where)} agent reference tokens for the {len(refs)} "
                "references of the text",
                field="tokenizer",
            )
        slots = [EGO_SLOT if t == self._ego_id else -1 for t in ids]
        for k, i in zip(where, refs):
            slots[k] = i
        return ids, slots

    def tokenize(self, text: str) -> list[int]:
        """Token ids of ``text``; every ``<Ai>`` / ``<A_i>`` is the same single reference token
        (see :meth:`encode` for which slot each names)."""
        return self.encode(text)[0]

    def _check_refs(self, text: str, scene: int, agent_mask: Tensor) -> None:
        num_slots = agent_mask.shape[1]
        for m in _REF.finditer(text):
            i = int(m.group(1))
            if i >= num_slots or not bool(agent_mask[scene, i]):
                why = f"the batch has {num_slots} agent slots" if i >= num_slots else "that slot is padding"
                raise PromptValidationError(
                    f"text of scene {scene} references {m.group(0)} but {why}; "
                    "expected a reference to a present agent slot",
                    field=f"text[{scene}]",
                )

    # ------------------------------------------------------------------ forward
    def forward(
        self, q_rho: Tensor, agent_mask: Tensor, texts: Sequence[str | None], sdc_slot: Tensor | None = None
    ) -> Tensor:
        """Language-conditioned policy queries.

        Args:
            q_rho: ``[B, A, D]`` prompt-conditioned policy queries (agent frame features).
            agent_mask: ``[B, A]`` bool, True for real agent slots.
            texts: ``B`` texts (None or ``""`` for scenes without text); ``<Ai>`` names batch slot ``i``.
            sdc_slot: ``[B]`` slot of the SDC that ``<ego>`` refers to (default slot 0).

        Returns:
            ``[B, A, D]`` ``q_L`` (float32 like ``q_rho``); zero for scenes without text and padded slots.
        """
        b, a, d = q_rho.shape
        if len(texts) != b:
            raise PromptValidationError(f"got {len(texts)} texts for a batch of {b} scenes", field="text")
        if d != self.config.policy_dim:
            raise ConfigError(
                f"q_rho has width {d}, the text module expects {self.config.policy_dim}", field="policy_dim"
            )
        agent_mask = agent_mask.to(torch.bool)
        q_l = q_rho.new_zeros(b, a, d)
        rows = [i for i, t in enumerate(texts) if t is not None and t.strip()]
        if not rows:
            return q_l
        device = q_rho.device
        sdc = (
            torch.zeros(b, dtype=torch.long, device=device)
            if sdc_slot is None
            else sdc_slot.to(device=device, dtype=torch.long)
        )
        if self.config.fusion is TextFusion.CACHED_PREFIX:
            return self._forward_prefix(q_rho, agent_mask, texts, sdc, rows, q_l)
        if self.config.fusion is TextFusion.MENTION_POOL:
            return self._forward_mentions(q_rho, agent_mask, texts, sdc, rows, q_l)
        toks: list[list[int]] = []
        refs: list[list[int]] = []
        for i in rows:
            self._check_refs(texts[i], i, agent_mask)  # type: ignore[arg-type]
            row_ids, row_slots = self.encode(texts[i])  # type: ignore[arg-type]
            if len(row_ids) > self.config.max_text_tokens:
                warn_counted(
                    log,
                    "text.truncated",
                    "%d scene texts were truncated to max_text_tokens (see the first warning)",
                    "text of scene %d has %d tokens; truncated to %d",
                    i,
                    len(row_ids),
                    self.config.max_text_tokens,
                )
                row_ids, row_slots = (
                    row_ids[: self.config.max_text_tokens],
                    row_slots[: self.config.max_text_tokens],
                )
            toks.append(row_ids)
            refs.append(row_slots)
        n = len(rows)
        row_idx = torch.tensor(rows, device=device)
        lengths = torch.tensor([len(t) for t in toks], device=device)
        o = int(lengths.max())
        seq = o + a
        left = self.config.padding_side is PaddingSide.LEFT
        # text ids in a padded [n, O] block, then the A agent positions, then padding to O + A
        block = torch.full((n, o), self._pad_id, dtype=torch.long)
        slot_block = torch.full((n, o), -1, dtype=torch.long)  # referenced slot
        for r, (t, sl) in enumerate(zip(toks, refs)):
            block[r, : len(t)] = torch.tensor(t, dtype=torch.long)
            slot_block[r, : len(sl)] = torch.tensor(sl, dtype=torch.long)
        ids_t = block.to(device)
        text_valid = torch.arange(o, device=device)[None, :] < lengths[:, None]  # [n, O]
        amask = agent_mask[row_idx]  # [n, A]

        t_a = self.adaptor_in(q_rho[row_idx].float())  # [n, A, H]
        slot = slot_block.to(device)
        slot = torch.where(slot == EGO_SLOT, sdc[row_idx][:, None], slot)  # [n, O]
        is_ref = (slot >= 0) & text_valid
        safe_ids = torch.where(is_ref | ~text_valid, self._pad_id, ids_t)
        emb = self._embed(safe_ids)  # [n, O, H]
        ref = torch.gather(t_a, 1, slot.clamp_min(0)[..., None].expand(-1, -1, t_a.shape[-1]))
        text_emb = torch.where(is_ref[..., None], ref.to(emb.dtype), emb)
        x = torch.cat([text_emb, t_a.to(emb.dtype)], dim=1)  # [n, O + A, H]
        valid = torch.cat([text_valid, amask], dim=1)  # [n, O + A]
        # pack the valid tokens of each row contiguously (text then agents), padding on one side
        count = valid.sum(1)  # [n]
        rank = valid.long().cumsum(1) - 1  # position among valid
        dest = torch.where(valid, rank + (seq - count)[:, None] if left else rank, seq)  # seq = dropped
        packed = x.new_zeros(n, seq + 1, x.shape[-1])
        packed.scatter_(1, dest[..., None].expand_as(x), x)
        packed = packed[:, :seq]
        pos = torch.arange(seq, device=device)[None, :]
        attn = ((pos >= (seq - count)[:, None]) if left else (pos < count[:, None])).long()
        pos_ids = (attn.cumsum(1) - 1).clamp_min(0)
        hidden = self._decoder(
            inputs_embeds=packed, attention_mask=attn, position_ids=pos_ids, use_cache=False
        ).last_hidden_state  # [n, seq, H]
        # gather the hidden state at each agent token's packed position
        agent_dest = dest[:, o:].clamp_max(seq - 1)  # [n, A]
        h_a = torch.gather(hidden, 1, agent_dest[..., None].expand(-1, -1, hidden.shape[-1]))
        out = self.adaptor_out(h_a.float()) * amask[..., None]
        return q_l.index_copy(0, row_idx, out.to(q_l.dtype))

    # ------------------------------------------------------------------ cached prefix (late fusion)
    @staticmethod
    def sentences(text: str) -> list[str]:
        """The sentences of ``text`` as ``CACHED_PREFIX`` caches them: its non-empty lines, stripped."""
        return [ln.strip() for ln in text.splitlines() if ln.strip()]

    def _sentence_key(self, sentence: str) -> tuple[Any, ...]:
        p = self._embed.weight
        return (
            sentence,
            self._lm_id,
            str(p.dtype),
            str(p.device),
            SLOT_CODE_VERSION,
            int(self.config.max_sentence_tokens),
        )

    def _sentence_kv(self, sentences: Sequence[str]) -> list[list[tuple[Tensor, Tensor]]]:
        """Per sentence, per layer ``(k [g, L, d], v [g, L, d])``: from the cache, the missing ones built in
        one batch by the frozen LM (LoRA off, no gradient) and stored."""
        return self._through_cache(
            [self._sentence_key(s) for s in sentences],
            sentences,
            self._build_sentences,
            lambda kv: sum(k.nbytes + v.nbytes for k, v in kv),
        )

    def _through_cache(
        self,
        keys: Sequence[tuple[Any, ...]],
        items: Sequence[str],
        build: Callable[[list[str]], list[Any]],
        nbytes: Callable[[Any], int],
    ) -> list[Any]:
        """The entries of ``keys`` from :attr:`prefix_cache`; the missing ones built from their ``items`` in
        one ``build`` call (each distinct key once, in order of first occurrence) and stored."""
        found: dict[tuple[Any, ...], Any] = {}
        missing: dict[tuple[Any, ...], int] = {}
        for j, key in enumerate(keys):
            if key in found or key in missing:
                continue
            hit = self.prefix_cache.get(key)
            if hit is None:
                missing[key] = j
            else:
                found[key] = hit
        if missing:
            for key, value in zip(missing, build([items[j] for j in missing.values()])):
                found[key] = value
                self.prefix_cache.put(key, value, nbytes(value))
        return [found[k] for k in keys]

    def _build_sentences(self, sentences: Sequence[str]) -> list[list[tuple[Tensor, Tensor]]]:
        limit = int(self.config.max_sentence_tokens)
        emb_w = self._embed.weight
        rows: list[Tensor] = []
        for sentence in sentences:
            ids, slots = self.encode(sentence)
            if len(ids) > limit:
                _warn_sentence_truncated(len(ids), limit, sentence)
                ids, slots = ids[:limit], slots[:limit]
            ids_t = torch.tensor(ids, dtype=torch.long, device=emb_w.device)
            slot_t = torch.tensor(slots, dtype=torch.long, device=emb_w.device)
            ego = slot_t == EGO_SLOT
            is_ref = (slot_t >= 0) | ego
            with torch.no_grad():
                emb = self._embed(torch.where(is_ref, self._pad_id, ids_t))
                codes = slot_codes(slot_t.clamp_min(0).cpu(), ego.cpu(), emb.shape[-1], self._code_scale)
                rows.append(torch.where(is_ref[:, None], codes.to(emb), emb))
        lengths = [r.shape[0] for r in rows]
        # every sentence packed into one row, each attending causally to itself only and numbered from 0:
        # the same as encoding each on its own, without padding
        x = torch.cat(rows)[None]
        seg = torch.repeat_interleave(torch.arange(len(rows)), torch.tensor(lengths)).to(x.device)
        pos = torch.cat([torch.arange(n) for n in lengths]).to(x.device)[None]
        idx = torch.arange(seg.shape[0], device=x.device)
        own = (seg[:, None] == seg[None, :]) & (idx[None, :] <= idx[:, None])
        with torch.no_grad():  # the frozen LM: LoRA bypassed
            _, kv = run_layers(
                self._decoder, x, pos, self_mask=own, keep_kv=True, final_norm=False, base_only=True
            )
        starts = [0, *torch.tensor(lengths).cumsum(0).tolist()]
        return [
            [(k[0, :, a:b].contiguous(), v[0, :, a:b].contiguous()) for k, v in kv]
            for a, b in zip(starts[:-1], starts[1:])
        ]

    def _prefix(self, text: str) -> list[list[tuple[Tensor, Tensor]]]:
        """The scene's sentence caches, in order, cut to ``max_prefix_tokens`` tokens in all."""
        kv = self._sentence_kv(self.sentences(text))
        limit, total, out = int(self.config.max_prefix_tokens), 0, []
        for entry in kv:
            n = int(entry[0][0].shape[1])
            if total + n > limit:
                _warn_prefix_truncated(limit)
                if limit > total:
                    out.append([(k[:, : limit - total], v[:, : limit - total]) for k, v in entry])
                break
            out.append(entry)
            total += n
        return out

    def _forward_prefix(
        self,
        q_rho: Tensor,
        agent_mask: Tensor,
        texts: Sequence[str | None],
        sdc: Tensor,
        rows: list[int],
        q_l: Tensor,
    ) -> Tensor:
        """``CACHED_PREFIX`` forward (see the module doc); arguments as in :meth:`forward`."""
        device = q_rho.device
        a = q_rho.shape[1]
        prefixes = []
        for i in rows:
            self._check_refs(texts[i], i, agent_mask)  # type: ignore[arg-type]
            prefixes.append(self._prefix(texts[i]))  # type: ignore[arg-type]
        n, n_layers = len(rows), len(self._decoder.layers)
        lengths = [sum(int(e[0][0].shape[1]) for e in p) for p in prefixes]
        plen = max(lengths)
        stacked: list[tuple[Tensor, Tensor]] = []
        for li in range(n_layers):
            ks, vs = [], []
            for p, length in zip(prefixes, lengths):
                k = torch.cat([e[li][0] for e in p], dim=1)
                v = torch.cat([e[li][1] for e in p], dim=1)
                ks.append(F.pad(k, (0, 0, 0, plen - length)))
                vs.append(F.pad(v, (0, 0, 0, plen - length)))
            stacked.append((torch.stack(ks), torch.stack(vs)))
        pmask = torch.arange(plen, device=device)[None] < torch.tensor(lengths, device=device)[:, None]
        row_idx = torch.tensor(rows, device=device)
        amask = agent_mask[row_idx]  # [n, A]
        if self.config.agent_tokens is TextAgents.NAMED:
            named = torch.zeros_like(amask)
            for r, i in enumerate(rows):
                slots = [int(m.group(1)) for m in _REF.finditer(texts[i])]  # type: ignore[arg-type]
                if EGO_TOKEN in texts[i]:  # type: ignore[operator]
                    slots.append(int(sdc[i]))
                named[r, slots] = True
            amask = amask & named
        # only the real agent slots run: each row's K <= A masked-in slots, packed to the front
        n_tok = max(int(amask.sum(1).max()), 1)
        order = torch.argsort((~amask).to(torch.int8), dim=1, stable=True)[
            :, :n_tok
        ]  # [n, K] slot of each token
        kmask = torch.gather(amask, 1, order)  # [n, K]
        hidden = self.lm_hidden
        q_k = torch.gather(q_rho[row_idx], 1, order[..., None].expand(-1, -1, q_rho.shape[-1]))
        t_a = self.adaptor_in(q_k.float())  # [n, K, H]
        codes = slot_codes(order.cpu(), torch.zeros(order.shape, dtype=torch.bool), hidden, self._code_scale)
        ego_code = slot_codes(torch.zeros(1, dtype=torch.long), torch.ones(1, dtype=torch.bool), hidden, 1.0)
        is_sdc = (order == sdc[row_idx][:, None]).float()  # [n, K]
        x = (
            t_a
            + self.slot_proj(codes.to(device))
            + is_sdc[..., None] * self.slot_proj(ego_code.to(device) * self._code_scale)[None]
        )
        pos = torch.full((n, n_tok), int(self.config.max_sentence_tokens), dtype=torch.long, device=device)
        h, _ = run_layers(self._decoder, x.to(self._embed.weight.dtype), pos, stacked, pmask)
        assert h is not None
        out_k = self.adaptor_out(h.float()) * kmask[..., None]  # [n, K, D]
        out = q_rho.new_zeros(n, a, q_rho.shape[-1]).scatter(1, order[..., None].expand_as(out_k), out_k)
        return q_l.index_copy(0, row_idx, out.to(q_l.dtype))

    # ------------------------------------------------------------------ mention pool
    @staticmethod
    def mentions(sentence: str) -> tuple[list[int], list[str]]:
        """The agents ``sentence`` names, in order (slot ``i`` of ``<Ai>``, :data:`EGO_SLOT` for ``<ego>``),
        and, for each, the sentence as ``MENTION_POOL`` reads it for that agent: that reference written as
        "the agent", every other one as "another agent"."""
        found = list(_MENTION.finditer(sentence))
        slots = [EGO_SLOT if m.group(0) == EGO_TOKEN else int(m.group(1)) for m in found]
        readings = []
        for k in range(len(found)):
            parts, last = [], 0
            for j, m in enumerate(found):
                parts += [sentence[last : m.start()], "the agent" if j == k else "another agent"]
                last = m.end()
            readings.append("".join(parts) + sentence[last:])
        return slots, readings

    def _reading_key(self, reading: str) -> tuple[Any, ...]:
        p = self._embed.weight
        return (
            reading,
            self._lm_id,
            str(p.dtype),
            str(p.device),
            "mention",
            int(self.config.max_sentence_tokens),
        )

    def _readings(self, readings: Sequence[str]) -> Tensor:
        """``[n, 2H]`` float32: per reading, the frozen LM's last-token and mean final hidden states (from the
        cache; the missing ones built in one padded batch, no gradient, and stored)."""
        keys = [self._reading_key(r) for r in readings]
        return torch.stack(self._through_cache(keys, readings, self._build_readings, lambda f: f.nbytes))

    def _build_readings(self, readings: Sequence[str]) -> list[Tensor]:
        limit = int(self.config.max_sentence_tokens)
        ids: list[list[int]] = []
        for r in readings:
            row = list(self.tokenizer(r, add_special_tokens=True)["input_ids"])
            if len(row) > limit:
                _warn_sentence_truncated(len(row), limit, r)
                row = row[:limit]
            ids.append(row)
        dev = self._embed.weight.device
        lengths = torch.tensor([len(r) for r in ids], device=dev)
        block = torch.full((len(ids), int(lengths.max())), self._pad_id, dtype=torch.long, device=dev)
        for k, row in enumerate(ids):
            block[k, : len(row)] = torch.tensor(row, dtype=torch.long)
        pos = torch.arange(block.shape[1], device=dev)[None].expand_as(block)
        valid = pos < lengths[:, None]
        with torch.no_grad():  # the frozen LM, LoRA bypassed; right padding is never attended causally
            h, _ = run_layers(self._decoder, self._embed(block), pos, causal=True, base_only=True)
            assert h is not None
            h = h.float()
            last = h[torch.arange(len(ids), device=dev), lengths - 1]
            mean = (h * valid[..., None]).sum(1) / lengths[:, None]
        feats = torch.cat([last, mean], -1)
        return [f.clone() for f in feats]

    def _forward_mentions(
        self,
        q_rho: Tensor,
        agent_mask: Tensor,
        texts: Sequence[str | None],
        sdc: Tensor,
        rows: list[int],
        q_l: Tensor,
    ) -> Tensor:
        """``MENTION_POOL`` forward (see :class:`TextFusion`); arguments as in :meth:`forward`."""
        b, a, _ = q_rho.shape
        flat: list[int] = []  # scene * A + slot of each reading
        readings: list[str] = []
        limit = int(self.config.max_prefix_tokens)
        for i in rows:
            self._check_refs(texts[i], i, agent_mask)  # type: ignore[arg-type]
            total = 0
            for sentence in self.sentences(texts[i]):  # type: ignore[arg-type]
                total += min(len(self.tokenize(sentence)), int(self.config.max_sentence_tokens))
                if total > limit:
                    _warn_prefix_truncated(limit)
                    break
                slots, reads = self.mentions(sentence)
                for slot, r in zip(slots, reads):
                    flat.append(i * a + (int(sdc[i]) if slot == EGO_SLOT else slot))
                    readings.append(r)
        if not readings:
            return q_l
        feats = self._readings(readings).to(q_rho.device)  # [n, 2H]
        idx = torch.tensor(flat, device=q_rho.device)
        t_a = self.adaptor_in(q_rho.reshape(b * a, -1)[idx].float())  # [n, H]
        z = F.gelu(self.mention_proj(feats) + t_a)
        pooled = z.new_zeros(b * a, z.shape[-1]).scatter_reduce(
            0, idx[:, None].expand_as(z), z, "amax", include_self=False
        )
        named = torch.zeros(b * a, dtype=torch.bool, device=q_rho.device)
        named[idx] = True
        named &= agent_mask.reshape(-1).to(q_rho.device)
        out = self.adaptor_out(pooled) * named[:, None]
        return out.view(b, a, -1).to(q_l.dtype)

    def tokens_read(self, text: str) -> tuple[int, int]:
        """``(tokens, read)``: the tokens of ``text`` as the module counts them (agent references one token
        each; with ``CACHED_PREFIX`` each sentence has its own begin token) and how many it reads after
        its limits (``max_text_tokens``; ``max_sentence_tokens`` and ``max_prefix_tokens``)."""
        if self.config.fusion in (TextFusion.CACHED_PREFIX, TextFusion.MENTION_POOL):
            lengths = [len(self.tokenize(s)) for s in self.sentences(text)]
            read = sum(min(n, int(self.config.max_sentence_tokens)) for n in lengths)
            return sum(lengths), min(read, int(self.config.max_prefix_tokens))
        n = len(self.tokenize(text))
        return n, min(n, int(self.config.max_text_tokens))

    @property
    def token_limit(self) -> int:
        """The most text tokens a scene is read to (``max_text_tokens``, or ``max_prefix_tokens``)."""
        if self.config.fusion in (TextFusion.CACHED_PREFIX, TextFusion.MENTION_POOL):
            return int(self.config.max_prefix_tokens)
        return int(self.config.max_text_tokens)

    def trainable_parameters(self) -> list[nn.Parameter]:
        """The parameters that train: LoRA weights and both adaptors."""
        return [p for p in self.parameters() if p.requires_grad]
