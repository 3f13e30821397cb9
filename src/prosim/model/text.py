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

Compatibility: before references were read from the text, ``<A0>`` ... ``<A127>`` were 128 separate
added tokens (``TextConfig.max_agents``). The tokenizer splits the text around an added token the same
way whichever added token it is, so texts referencing agents below 128 give the same token sequence and
the same output as before; checkpoints written then (the shipped default) load unchanged.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from prosim.errors import ConfigError, PromptValidationError
from prosim.model.lm_loading import load_causal_lm
from prosim.model.text_config import PaddingSide, TextConfig

log = logging.getLogger(__name__)

_REF = re.compile(r"<A_?(\d+)>")
EGO_TOKEN = "<ego>"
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
            model, tokenizer = load_causal_lm(config.lm_path, config.lm_dtype)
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
    def _decoder(self) -> nn.Module:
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
        toks: list[list[int]] = []
        refs: list[list[int]] = []
        for i in rows:
            self._check_refs(texts[i], i, agent_mask)  # type: ignore[arg-type]
            row_ids, row_slots = self.encode(texts[i])  # type: ignore[arg-type]
            if len(row_ids) > self.config.max_text_tokens:
                log.warning(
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

    def trainable_parameters(self) -> list[nn.Parameter]:
        """The parameters that train: LoRA weights and both adaptors."""
        return [p for p in self.parameters() if p.requires_grad]
