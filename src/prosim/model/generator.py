"""Policy-token Generator (paper Section 4.2).

1. Agent policy queries from static properties (type embedding + size MLP, then an MLP), refined by
   ``generator_layers`` x (MHSA' among agents, MHCA' to the scene tokens), position-aware.
2. Agent-centric prompts (goal, route sketch, action tags, and with ``ModelConfig.interaction_prompts``
   the interactions of both agents of a pair) encoded in the agent's frame and pooled:
   ``q_rho = q_a + phi'(prompts)``.
3. Optional scene text: ``pi = q_rho + q_L`` with ``q_L`` from :mod:`prosim.model.text` (imported
   lazily, run only when a batch carries text).
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from typing import cast

import torch
from torch import nn

from prosim.errors import ConfigError
from prosim.model.attention import PositionAwareBlock, RelPoseEncoder, relative_pose
from prosim.model.config import ModelConfig
from prosim.model.encoder import SceneTokens
from prosim.model.knn import knn, knn_map_agents
from prosim.model.prompt_encoders import PromptEncoder


class PolicyTokenGenerator(nn.Module):
    def __init__(self, cfg: ModelConfig, text_module: nn.Module | None = None) -> None:
        super().__init__()
        d = cfg.hidden_dim
        self.cfg = cfg
        self.query_mlp = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, d))
        self.pe = RelPoseEncoder(cfg.pe_dim, cfg.pe_frequencies, cfg.pe_scale)
        self.self_layers = nn.ModuleList(
            PositionAwareBlock(d, cfg.heads, cfg.ffn_mult, cross=False, pe_dim=cfg.pe_dim)
            for _ in range(cfg.generator_layers)
        )
        self.cross_layers = nn.ModuleList(
            PositionAwareBlock(d, cfg.heads, cfg.ffn_mult, cross=True, pe_dim=cfg.pe_dim)
            for _ in range(cfg.generator_layers)
        )
        self.prompts = PromptEncoder(cfg)
        self.interactions: nn.Module | None = None
        if cfg.interaction_prompts:  # the fifth prompt type (off by default)
            from prosim.model.interaction_encoder import InteractionEncoder

            self.interactions = InteractionEncoder(cfg)
        self.text: nn.Module | None = text_module
        if text_module is None and cfg.text is not None:  # lazy: transformers/peft only when used
            module = importlib.import_module("prosim.model.text")
            self.text = module.TextConditioner(cfg.text)  # its policy_dim is cfg.hidden_dim

    def queries(
        self,
        static: torch.Tensor,
        tokens: SceneTokens,
        pos: torch.Tensor,
        heading: torch.Tensor,
        mask: torch.Tensor,
    ) -> torch.Tensor:
        """Agent policy queries ``q_a [B, A, D]`` from static embeddings ``[B, A, D]`` and scene tokens.

        ``pos [B, A, 2]``/``heading [B, A]`` are the agents' current poses, ``mask [B, A]`` the driven agents.
        """
        q = self.query_mlp(static)
        if not self.self_layers:
            return q * mask.unsqueeze(-1)
        k = self.cfg.knn
        idx_s, val_s = knn(pos, pos, mask, k)
        pe_s = self.pe(relative_pose(pos, heading, pos, heading, idx_s))
        tpos = torch.cat([tokens.map_pos, tokens.agent_pos], 1)
        thead = torch.cat([tokens.map_heading, tokens.agent_heading], 1)
        tmask = torch.cat([tokens.map_mask, tokens.agent_mask], 1)
        tfeat = torch.cat([tokens.map_feat, tokens.agent_feat], 1)
        idx_c, val_c = knn_map_agents(pos, tpos, tmask, tokens.map_pos.shape[1], k, self.cfg.knn_agents)
        pe_c = self.pe(relative_pose(pos, heading, tpos, thead, idx_c))
        for sa, ca in zip(self.self_layers, self.cross_layers):
            q = sa(q, idx_s, val_s, pe_s)
            q = ca(q, idx_c, val_c, pe_c, kv=cast(PositionAwareBlock, ca).kv(tfeat))
        return q * mask.unsqueeze(-1)

    def text_condition(
        self,
        q_rho: torch.Tensor,
        texts: Sequence[str | None] | None,
        mask: torch.Tensor,
        sdc_slot: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``q_L [B, A, D]`` (zeros, and the LM is not run, when no scene has text)."""
        if not texts or all(t is None or not str(t).strip() for t in texts):
            return torch.zeros_like(q_rho)
        if self.text is None:
            raise ConfigError(
                "the batch has text prompts but the model was built without a text module; "
                "set ModelConfig.text (e.g. text={}) or drop the text",
                field="text",
            )
        return self.text(q_rho, mask, list(texts), sdc_slot)
