"""Scene Encoder (paper Section 4.1, Appendix A.1).

Map polylines and agent histories are each normalised to their own local frame (polyline centre and
tangent; agent last valid pose) with :mod:`prosim.scene.frames`, encoded PointNet-style (per-point
MLP, masked max-pool) into symmetric tokens, then refined by L position-aware self-attention layers
over the K nearest tokens.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from prosim.model.attention import PositionAwareBlock, RelPoseEncoder, relative_pose
from prosim.model.config import ModelConfig
from prosim.model.knn import knn_map_agents
from prosim.scene import frames

#: metres; local coordinates are divided by this before the point MLPs
POS_SCALE = 10.0

#: on CPU, the Encoder runs over chunks of scenes with at most this many (token, neighbour) pairs
CPU_CHUNK_PAIRS = 1 << 16


def masked_max(x: torch.Tensor, mask: torch.Tensor, dim: int = -2) -> torch.Tensor:
    """Max over the set axis of ``x [..., N, C]`` where ``mask [..., N]``; 0 where nothing is valid."""
    if dim != -2:
        raise ValueError("masked_max pools over dim -2")
    neg = torch.finfo(x.dtype).min
    out = x.masked_fill(~mask.unsqueeze(-1), neg).amax(-2)
    return torch.where(mask.any(-1).unsqueeze(-1), out, torch.zeros_like(out))


class PointNet(nn.Module):
    """Per-point MLP (narrow hidden layer: it runs on every vertex), masked max-pool, output MLP: ``[..., N, C_in]`` + mask ``[..., N]`` -> ``[..., D]``."""

    def __init__(self, in_dim: int, dim: int) -> None:
        super().__init__()
        hidden = max(32, dim // 2)
        self.point = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, dim))
        self.out = nn.Sequential(nn.ReLU(), nn.Linear(dim, dim), nn.ReLU(), nn.Linear(dim, dim))

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.out(masked_max(self.point(x), mask, dim=-2))


@dataclass
class SceneTokens:
    """Encoder output (Section 4.1): map tokens F_m and agent tokens F_a with their poses.

    Attributes:
        map_feat: ``[B, S, D]``; map_pos ``[B, S, 2]`` metres (scene frame); map_heading ``[B, S]``
            radians; map_mask ``[B, S]`` bool.
        agent_feat: ``[B, A, D]``; agent_pos ``[B, A, 2]``; agent_heading ``[B, A]``; agent_mask
            ``[B, A]`` (True where the agent exists and has a valid history step).
    """

    map_feat: torch.Tensor
    map_pos: torch.Tensor
    map_heading: torch.Tensor
    map_mask: torch.Tensor
    agent_feat: torch.Tensor
    agent_pos: torch.Tensor
    agent_heading: torch.Tensor
    agent_mask: torch.Tensor

    def repeat(self, m: int) -> SceneTokens:
        """Each scene repeated ``m`` times along the batch (row ``b*m + j``)."""
        if m == 1:
            return self
        return SceneTokens(**{k: v.repeat_interleave(m, 0) for k, v in self.__dict__.items()})


class MapEncoder(nn.Module):
    """Map polylines ``[B, S, P, 2]`` -> tokens ``[B, S, D]`` in each polyline's local frame."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.pointnet = PointNet(4, cfg.hidden_dim)
        self.type_emb = nn.Embedding(cfg.num_map_types, cfg.hidden_dim)
        self.num_types = cfg.num_map_types

    def forward(
        self, points: torch.Tensor, point_mask: torch.Tensor, map_type: torch.Tensor, map_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Returns ``feat [B,S,D]``, centre ``[B,S,2]``, heading ``[B,S]``, mask ``[B,S]``."""
        point_mask = point_mask & map_mask.unsqueeze(-1)
        centre, heading = frames.polyline_pose(points, point_mask)
        local = frames.to_local(points, centre.unsqueeze(-2), heading.unsqueeze(-1))
        # direction to the next vertex (the last valid vertex repeats its predecessor's direction)
        nxt = torch.cat([local[..., 1:, :] - local[..., :-1, :], torch.zeros_like(local[..., :1, :])], -2)
        nxt_ok = torch.cat(
            [point_mask[..., 1:] & point_mask[..., :-1], torch.zeros_like(point_mask[..., :1])], -1
        )
        prev = torch.cat([torch.zeros_like(nxt[..., :1, :]), nxt[..., :-1, :]], -2)
        direction = torch.where(nxt_ok.unsqueeze(-1), nxt, prev)
        x = torch.cat([local / POS_SCALE, direction], -1)
        mask = map_mask & point_mask.any(-1)
        feat = self.pointnet(x, point_mask) + self.type_emb(map_type.clamp(0, self.num_types - 1))
        return feat, centre, heading, mask


def last_valid_pose(
    pos: torch.Tensor, heading: torch.Tensor, valid: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pose at the last valid step of ``pos [..., W, 2]``/``heading [..., W]``/``valid [..., W]``.

    Returns position ``[..., 2]``, heading ``[...]`` and ``any valid [...]`` (zeros where none).
    """
    w = valid.shape[-1]
    steps = torch.arange(w, device=valid.device)
    last = torch.where(valid, steps, -1).amax(-1)
    any_valid = last >= 0
    last = last.clamp_min(0)
    p = torch.take_along_dim(pos, last[..., None, None].expand(*last.shape, 1, 2), dim=-2)[..., 0, :]
    h = torch.take_along_dim(heading, last[..., None], dim=-1)[..., 0]
    return p, h, any_valid


class AgentEncoder(nn.Module):
    """Agent history window -> token ``[B, A, D]`` in the agent's last valid pose frame.

    Per step features: local (x, y) / 10 m, (cos, sin) of the relative heading, local velocity
    (m/s / 10), and the step's time before the window end (s). Type and size are added after pooling.
    Used both by the Encoder (t = 0) and by the Policy's dynamic observation update.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.hidden_dim
        self.pointnet = PointNet(7, d)
        self.type_emb = nn.Embedding(cfg.num_agent_types, d)
        self.size_mlp = nn.Sequential(nn.Linear(3, d), nn.ReLU(), nn.Linear(d, d))
        self.num_types = cfg.num_agent_types
        self.dt = cfg.dt

    def static(self, agent_type: torch.Tensor, size: torch.Tensor) -> torch.Tensor:
        """Embedding of static properties: ``agent_type [B, A]`` long, ``size [B, A, 3]`` m -> ``[B, A, D]``."""
        return self.type_emb(agent_type.clamp(0, self.num_types - 1)) + self.size_mlp(size)

    def forward(
        self,
        pos: torch.Tensor,
        heading: torch.Tensor,
        vel: torch.Tensor,
        valid: torch.Tensor,
        static: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Encode ``pos [B,A,W,2]``, ``heading [B,A,W]``, ``vel [B,A,W,2]``, ``valid [B,A,W]``.

        Returns ``feat [B,A,D]``, pose position ``[B,A,2]``, heading ``[B,A]``, ``has_valid [B,A]``.
        """
        p0, h0, ok = last_valid_pose(pos, heading, valid)
        local = frames.to_local(pos, p0.unsqueeze(-2), h0.unsqueeze(-1))
        dh = heading - h0.unsqueeze(-1)
        lvel = frames.rotate(vel, -h0.unsqueeze(-1))
        w = valid.shape[-1]
        t = (torch.arange(w, device=pos.device, dtype=pos.dtype) - (w - 1)) * self.dt
        x = torch.cat(
            [
                local / POS_SCALE,
                torch.cos(dh).unsqueeze(-1),
                torch.sin(dh).unsqueeze(-1),
                lvel / POS_SCALE,
                t.expand_as(dh).unsqueeze(-1),
            ],
            -1,
        )
        feat = self.pointnet(x, valid) + static
        return feat, p0, h0, ok


class SceneEncoder(nn.Module):
    """The Encoder: symmetric map + agent tokens and L position-aware self-attention layers."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.map_encoder = MapEncoder(cfg)
        self.agent_encoder = AgentEncoder(cfg)
        self.pe = RelPoseEncoder(cfg.pe_dim, cfg.pe_frequencies, cfg.pe_scale)
        self.layers = nn.ModuleList(
            PositionAwareBlock(cfg.hidden_dim, cfg.heads, cfg.ffn_mult, cross=False, pe_dim=cfg.pe_dim)
            for _ in range(cfg.encoder_layers)
        )
        self.norm = nn.LayerNorm(cfg.hidden_dim)

    def forward(
        self,
        map_points: torch.Tensor,
        map_point_mask: torch.Tensor,
        map_type: torch.Tensor,
        map_mask: torch.Tensor,
        agent_pos: torch.Tensor,
        agent_heading: torch.Tensor,
        agent_vel: torch.Tensor,
        agent_valid: torch.Tensor,
        agent_mask: torch.Tensor,
        agent_static: torch.Tensor,
    ) -> SceneTokens:
        """Shapes: map ``[B,S,P,2]``/``[B,S,P]``/``[B,S]``/``[B,S]``; agent history window
        ``[B,A,W,2]``/``[B,A,W]``/``[B,A,W,2]``/``[B,A,W]``, ``agent_mask [B,A]``, static ``[B,A,D]``.

        On CPU the batch is processed in chunks of scenes of at most :data:`CPU_CHUNK_PAIRS` token
        pairs: the per-pair temporaries then stay small (cache- and allocator-friendly; large fresh
        allocations cost page faults). Results are identical to one pass.
        """
        args = (
            map_points,
            map_point_mask,
            map_type,
            map_mask,
            agent_pos,
            agent_heading,
            agent_vel,
            agent_valid,
            agent_mask,
            agent_static,
        )
        b = map_points.shape[0]
        pairs = (map_points.shape[1] + agent_pos.shape[1]) * (self.cfg.knn + self.cfg.knn_agents)
        chunk = max(1, CPU_CHUNK_PAIRS // max(1, pairs))
        if map_points.device.type != "cpu" or b <= chunk:
            return self._forward(*args)
        parts = [self._forward(*(x[i : i + chunk] for x in args)) for i in range(0, b, chunk)]
        return SceneTokens(**{k: torch.cat([getattr(t, k) for t in parts], 0) for k in parts[0].__dict__})

    def _forward(
        self,
        map_points: torch.Tensor,
        map_point_mask: torch.Tensor,
        map_type: torch.Tensor,
        map_mask: torch.Tensor,
        agent_pos: torch.Tensor,
        agent_heading: torch.Tensor,
        agent_vel: torch.Tensor,
        agent_valid: torch.Tensor,
        agent_mask: torch.Tensor,
        agent_static: torch.Tensor,
    ) -> SceneTokens:
        mfeat, mpos, mhead, mmask = self.map_encoder(map_points, map_point_mask, map_type, map_mask)
        valid = agent_valid & agent_mask.unsqueeze(-1)
        afeat, apos, ahead, amask = self.agent_encoder(
            agent_pos, agent_heading, agent_vel, valid, agent_static
        )
        s = mfeat.shape[1]
        feat = torch.cat([mfeat, afeat], 1)
        pos = torch.cat([mpos, apos], 1)
        head = torch.cat([mhead, ahead], 1)
        mask = torch.cat([mmask, amask], 1)
        if self.layers:
            idx, nvalid = knn_map_agents(pos, pos, mask, s, self.cfg.knn, self.cfg.knn_agents)
            pe = self.pe(relative_pose(pos, head, pos, head, idx))  # once, shared by all layers
            for layer in self.layers:
                feat = layer(feat, idx, nvalid, pe)
        feat = self.norm(feat) * mask.unsqueeze(-1)
        return SceneTokens(feat[:, :s], mpos, mhead, mmask, feat[:, s:], apos, ahead, amask)
