"""Position-aware multi-head attention (paper Appendix A.1, eq. ``rel_mhsa``).

For query token i and neighbour j with relative pose ``r_ij = (Rot(p_j - p_i, -h_i), h_j - h_i)``:

* ``Q_i = [f_i, PE(r_ii)] W_q``: ``r_ii = 0``, so ``PE(r_ii) W_q2`` is a constant, the bias of ``W_q``.
* ``K_ij = [f_j, PE(r_ij)] W_k = f_j W_k1 + PE(r_ij) W_k2``.
* ``V_ij = (f_j + PE(r_ij)) W_v``.

Nothing of size ``[pairs, D] x [D, D]`` is ever multiplied per layer: the per-pair key term enters
the logits as ``PE(r_ij) . (W_k2 q_i)`` and the per-pair value term as ``(sum_j a_ij PE(r_ij)) W_v``,
so each layer costs ``O(pairs * heads * D)`` on top of per-token projections, and ``PE(r_ij)`` is
computed once per neighbour set and shared by all layers that use it (see :class:`RelPoseEncoder`
for how the PE MLP's output layer is folded into ``W_k2`` and ``W_v``).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from prosim.model.knn import gather_tokens
from prosim.scene import frames


def relative_pose(
    pos_q: torch.Tensor, head_q: torch.Tensor, pos_k: torch.Tensor, head_k: torch.Tensor, idx: torch.Tensor
) -> torch.Tensor:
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
    omega: torch.Tensor  # buffer
    """PE(r): Fourier features of (x, y) at geometric wavelengths plus (cos dh, sin dh), then an MLP.

    ``forward`` returns the MLP's hidden layer ``h = ReLU(Fourier(r) W_1 + b_1)`` ``[..., D_pe]``: the
    MLP's output layer ``PE = h W_2 + b_2`` is linear, so it is folded into the attention weights that
    consume PE (``PE W_k2 = h (W_2 W_k2) + const``, ``PE W_v = h (W_2 W_v) + b_2 W_v``); those products
    are learned directly as :attr:`PositionAwareAttention.k_pe` / ``v_pe`` (same function class).
    """

    def __init__(self, dim: int, frequencies: int = 8, scale: float = 1.0) -> None:
        super().__init__()
        # wavelengths 2*scale, 4*scale, ... metres
        wavelengths = scale * (2.0 ** torch.arange(1, frequencies + 1, dtype=torch.float64))
        self.register_buffer("omega", (2 * math.pi / wavelengths).float(), persistent=False)
        self.linear = nn.Linear(4 * frequencies + 2, dim)
        self.dim = dim

    def forward(self, rel: torch.Tensor) -> RelPE:
        """``rel [B, Q, K, 3]`` -> :class:`RelPE` with ``h [B*Q, K, D_pe]``."""
        xy = (rel[..., :2].unsqueeze(-1) * self.omega.to(rel.dtype)).flatten(-2)
        feats = torch.cat(
            [torch.sin(xy), torch.cos(xy), torch.cos(rel[..., 2:3]), torch.sin(rel[..., 2:3])], -1
        )
        h = torch.relu(self.linear(feats))
        return RelPE(h.reshape(-1, h.shape[-2], self.dim))


class RelPE:
    """Pair encodings of one neighbour set, shared by every layer that uses it.

    ``h [n, K, D_pe]`` (n = B*Q) and its transpose ``hT [n, D_pe, K]`` (both contiguous, for bmm).
    """

    def __init__(self, h: torch.Tensor) -> None:
        self.h = h.contiguous()
        self.hT = h.transpose(1, 2).contiguous()


class PositionAwareAttention(nn.Module):
    head_block: torch.Tensor  # buffer
    """MHSA'/MHCA' over the K nearest tokens.

    ``logit_ij = q_i . (f_j W_k1) + (W_k2 q_i) . h_ij``; ``out_i = sum_j a_ij (f_j W_v + b_v)
    + (sum_j a_ij h_ij) V_pe``: no ``[pairs, D] x [D, D]`` product per layer.
    """

    def __init__(self, dim: int, heads: int, pe_dim: int | None = None) -> None:
        super().__init__()
        pe_dim = pe_dim or dim
        self.dim, self.heads, self.head_dim, self.pe_dim = dim, heads, dim // heads, pe_dim
        self.q_proj = nn.Linear(dim, dim)  # its bias holds [., PE(r_ii)] W_q2 (r_ii = 0)
        self.kv_proj = nn.Linear(dim, 2 * dim)  # [W_k1 | W_v]; the key bias cancels in the softmax
        self.k_pe = nn.Parameter(torch.empty(pe_dim, dim))
        self.v_pe = nn.Parameter(torch.empty(pe_dim, dim))
        self.out_proj = nn.Linear(dim, dim)
        nn.init.xavier_uniform_(self.k_pe)
        nn.init.xavier_uniform_(self.v_pe)
        block = torch.eye(heads).repeat_interleave(self.head_dim, 1)  # [H, D]: head h owns its dims
        self.register_buffer("head_block", block, persistent=False)

    def project_kv(self, feat: torch.Tensor) -> torch.Tensor:
        """Per-token ``[key | value]`` projections ``[B, N, 2D]`` (cacheable for static tokens)."""
        return self.kv_proj(feat)

    def forward(
        self, x: torch.Tensor, kv: torch.Tensor, idx: torch.Tensor, valid: torch.Tensor, pe: RelPE
    ) -> torch.Tensor:
        """Attend from queries to their neighbours.

        Args:
            x: ``[B, Q, D]`` (normalised) query features.
            kv: ``[B, N, 2D]`` from :meth:`project_kv`.
            idx, valid: ``[B, Q, K]`` neighbour indices and validity (see :func:`prosim.model.knn.knn`).
            pe: the neighbours' :class:`RelPE`.

        Returns:
            ``[B, Q, D]``.
        """
        b, q, _ = x.shape
        k = idx.shape[-1]
        h, dh, d, e = self.heads, self.head_dim, self.dim, self.pe_dim
        n = b * q
        query = self.q_proj(x).view(n, h, dh) * (1.0 / math.sqrt(dh))
        # keys and values gathered separately: two [pairs, D] blocks (cheaper than one [pairs, 2D])
        key = gather_tokens(kv[..., :d], idx).view(n, k, d)
        value = gather_tokens(kv[..., d:], idx).view(n, k, d)
        # per-head dot products as one bmm with a block-diagonal query [n, H, D]
        block = self.head_block.to(query.dtype)
        q_block = query.reshape(n, 1, d) * block
        q_pe = torch.einsum("nhd,ehd->nhe", query, self.k_pe.view(e, h, dh))  # [n, H, E]
        logits = torch.baddbmm(torch.bmm(q_pe, pe.hT), q_block, key.transpose(1, 2))  # [n, H, K]
        logits = logits.masked_fill(~valid.reshape(n, 1, k), torch.finfo(logits.dtype).min)
        attn = torch.softmax(logits, dim=-1)
        out = (torch.bmm(attn, value) * block).view(n, h, h, dh).sum(2)  # head h's block of head h
        a_pe = torch.bmm(attn, pe.h)  # [n, H, E]
        out = out + torch.einsum("nhe,ehd->nhd", a_pe, self.v_pe.view(e, h, dh))
        return self.out_proj(out.reshape(b, q, d))


class FeedForward(nn.Module):
    def __init__(self, dim: int, mult: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.LayerNorm(dim), nn.Linear(dim, dim * mult), nn.ReLU(), nn.Linear(dim * mult, dim)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.net(x)


class PositionAwareBlock(nn.Module):
    """Pre-norm residual block: ``x + Attn'(LN(x), LN_kv(tokens))`` then a residual FFN.

    For self-attention pass ``tokens=None``: keys/values come from ``LN(x)`` itself.
    """

    def __init__(self, dim: int, heads: int, ffn_mult: int, cross: bool, pe_dim: int | None = None) -> None:
        super().__init__()
        self.norm_q = nn.LayerNorm(dim)
        self.norm_kv = nn.LayerNorm(dim) if cross else None
        self.attn = PositionAwareAttention(dim, heads, pe_dim)
        self.ffn = FeedForward(dim, ffn_mult)

    def kv(self, tokens: torch.Tensor) -> torch.Tensor:
        """Cacheable ``[key | value]`` ``[B, N, 2D]`` of cross-attention tokens ``[B, N, D]``."""
        assert self.norm_kv is not None
        return self.attn.project_kv(self.norm_kv(tokens))

    def forward(
        self,
        x: torch.Tensor,
        idx: torch.Tensor,
        valid: torch.Tensor,
        pe: RelPE,
        kv: torch.Tensor | None = None,
    ) -> torch.Tensor:
        xn = self.norm_q(x)
        x = x + self.attn(xn, self.attn.project_kv(xn) if kv is None else kv, idx, valid, pe)
        return self.ffn(x)
