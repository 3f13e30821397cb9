"""Position-aware multi-head attention (paper Appendix A.1, eq. ``rel_mhsa``).

For query token i and neighbour j with relative pose ``r_ij = (Rot(p_j - p_i, -h_i), h_j - h_i)``:

* ``Q_i = [f_i, PE(r_ii)] W_q``: ``r_ii = 0``, so ``PE(r_ii) W_q2`` is a constant, the bias of ``W_q``.
* ``K_ij = [f_j, PE(r_ij)] W_k = f_j W_k1 + PE(r_ij) W_k2``.
* ``V_ij = (f_j + PE(r_ij)) W_v``.

Nothing of size ``[pairs, D] x [D, D]`` is ever multiplied per layer: the per-pair key term enters
the logits as ``PE(r_ij) . (W_k2 q_i)`` and the per-pair value term as ``(sum_j a_ij PE(r_ij)) W_v``,
so each layer costs ``O(pairs * heads * D)`` on top of per-token projections, and ``PE(r_ij)`` is
computed once per neighbour set and shared by all layers that use it.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from prosim.model.knn import gather_tokens
from prosim.scene import frames


def relative_pose(pos_q: torch.Tensor, head_q: torch.Tensor, pos_k: torch.Tensor, head_k: torch.Tensor,
                  idx: torch.Tensor) -> torch.Tensor:
    """``r_ij`` of the gathered neighbours.

    Args:
        pos_q: ``[B, Q, 2]`` query positions, head_q ``[B, Q]`` radians (scene frame).
        pos_k: ``[B, N, 2]`` key positions, head_k ``[B, N]``.
        idx: ``[B, Q, K]`` neighbour indices into N.

    Returns:
        ``[B, Q, K, 3]``: neighbour position in the query's frame (metres) and heading difference.
    """
    kp = gather_tokens(pos_k, idx)  # [B,Q,K,2]
    kh = gather_tokens(head_k.unsqueeze(-1), idx)[..., 0]
    return frames.relative_pose(pos_q.unsqueeze(2), head_q.unsqueeze(2), kp, kh)


class RelPoseEncoder(nn.Module):
    """PE(r): Fourier features of (x, y) at geometric wavelengths plus (cos dh, sin dh), then an MLP.

    Input ``[..., 3]`` (metres, metres, radians) -> ``[..., D]``.
    """

    def __init__(self, dim: int, frequencies: int = 8, scale: float = 1.0) -> None:
        super().__init__()
        # wavelengths 2*scale, 4*scale, ... metres
        wavelengths = scale * (2.0 ** torch.arange(1, frequencies + 1, dtype=torch.float64))
        self.register_buffer("omega", (2 * math.pi / wavelengths).float(), persistent=False)
        in_dim = 4 * frequencies + 2
        self.mlp = nn.Sequential(nn.Linear(in_dim, dim), nn.ReLU(), nn.Linear(dim, dim))

    def forward(self, rel: torch.Tensor) -> torch.Tensor:
        xy = rel[..., :2].unsqueeze(-1) * self.omega.to(rel.dtype)  # [..., 2, F]
        xy = xy.flatten(-2)
        feats = torch.cat([torch.sin(xy), torch.cos(xy), torch.cos(rel[..., 2:3]), torch.sin(rel[..., 2:3])], -1)
        return self.mlp(feats)


class PositionAwareAttention(nn.Module):
    """MHSA'/MHCA' over the K nearest tokens (keys and values shared by self and cross use)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.dim, self.heads, self.head_dim = dim, heads, dim // heads
        self.q_proj = nn.Linear(dim, dim)
        self.k_proj = nn.Linear(dim, dim, bias=False)  # a key bias cancels in the softmax
        self.k_pe = nn.Parameter(torch.empty(dim, dim))  # W_k2, [D_pe, D]
        self.v_proj = nn.Linear(dim, dim)
        self.out_proj = nn.Linear(dim, dim)
        nn.init.xavier_uniform_(self.k_pe)

    def project_kv(self, feat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-token key and value projections ``[B, N, D]`` each (cacheable for static tokens)."""
        return self.k_proj(feat), self.v_proj(feat)

    def forward(self, x: torch.Tensor, key: torch.Tensor, value: torch.Tensor, idx: torch.Tensor,
                valid: torch.Tensor, pe: torch.Tensor) -> torch.Tensor:
        """Attend from queries to their neighbours.

        Args:
            x: ``[B, Q, D]`` (normalised) query features.
            key, value: ``[B, N, D]`` from :meth:`project_kv`.
            idx, valid: ``[B, Q, K]`` neighbour indices and validity (see :func:`prosim.model.knn.knn`).
            pe: ``[B, Q, K, D]`` PE(r_ij) of those neighbours.

        Returns:
            ``[B, Q, D]``.
        """
        b, q, _ = x.shape
        k = idx.shape[-1]
        h, dh, d = self.heads, self.head_dim, self.dim
        query = self.q_proj(x).view(b, q, h, dh) * (1.0 / math.sqrt(dh))
        kg = gather_tokens(key, idx).view(b * q, k, h, dh)
        vg = gather_tokens(value, idx).view(b * q, k, h, dh)
        query = query.view(b * q, h, dh)
        pe = pe.reshape(b * q, k, d)
        # logits: feature term + position term PE . (W_k2 q)
        logits = torch.einsum("nhd,nkhd->nhk", query, kg)
        q_pe = torch.einsum("nhd,ehd->nhe", query, self.k_pe.view(d, h, dh))  # [n, H, D_pe]
        logits = logits + torch.bmm(q_pe, pe.transpose(1, 2))
        mask = ~valid.reshape(b * q, 1, k)
        logits = logits.masked_fill(mask, torch.finfo(logits.dtype).min)
        attn = torch.softmax(logits, dim=-1)
        out = torch.einsum("nhk,nkhd->nhd", attn, vg)
        a_pe = torch.bmm(attn, pe)  # [n, H, D_pe]
        w_v = self.v_proj.weight.t().reshape(d, h, dh)  # [D_in, H, dh]
        out = out + torch.einsum("nhe,ehd->nhd", a_pe, w_v)
        return self.out_proj(out.reshape(b, q, d))


class FeedForward(nn.Module):
    def __init__(self, dim: int, mult: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim * mult), nn.ReLU(),
                                 nn.Linear(dim * mult, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.net(x)


class PositionAwareBlock(nn.Module):
    """Pre-norm residual block: ``x + Attn'(LN(x), LN_kv(tokens))`` then a residual FFN.

    For self-attention pass ``tokens=None``: keys/values come from ``LN(x)`` itself.
    """

    def __init__(self, dim: int, heads: int, ffn_mult: int, cross: bool) -> None:
        super().__init__()
        self.norm_q = nn.LayerNorm(dim)
        self.norm_kv = nn.LayerNorm(dim) if cross else None
        self.attn = PositionAwareAttention(dim, heads)
        self.ffn = FeedForward(dim, ffn_mult)

    def kv(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Cacheable keys/values of cross-attention tokens ``[B, N, D]``."""
        assert self.norm_kv is not None
        return self.attn.project_kv(self.norm_kv(tokens))

    def forward(self, x: torch.Tensor, idx: torch.Tensor, valid: torch.Tensor, pe: torch.Tensor,
                kv: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        xn = self.norm_q(x)
        key, value = self.attn.project_kv(xn) if kv is None else kv
        x = x + self.attn(xn, key, value, idx, valid, pe)
        return self.ffn(x)
