"""K-nearest-neighbour search and neighbour gathering in plain torch (CPU and CUDA, no extensions)."""

from __future__ import annotations

import torch

#: query rows per chunk are chosen so one distance block holds at most this many elements
_MAX_BLOCK = 1 << 24


@torch.no_grad()
def knn(
    query_pos: torch.Tensor, key_pos: torch.Tensor, key_mask: torch.Tensor, k: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices of the ``k`` nearest valid keys of every query (Euclidean, metres).

    Args:
        query_pos: ``[B, Q, 2]`` query positions (any common frame).
        key_pos: ``[B, N, 2]`` key positions, same frame.
        key_mask: ``[B, N]`` bool, True for real keys.
        k: neighbours wanted; clipped to ``N``.

    Returns:
        ``idx [B, Q, K]`` (int64 indices into N, nearest first) and ``valid [B, Q, K]`` (bool; False
        where fewer than K valid keys exist). Self-matches are included. No gradient flows.
    """
    bsz, nq, _ = query_pos.shape
    n = key_pos.shape[1]
    k = min(k, n)
    # centre on the keys' mean: better conditioned squared distances, translation independent
    count = key_mask.sum(1, keepdim=True).clamp_min(1).to(key_pos.dtype)
    centre = (key_pos * key_mask.unsqueeze(-1)).sum(1, keepdim=True) / count.unsqueeze(-1)
    kp = key_pos - centre
    qp = query_pos - centre
    k2 = (kp * kp).sum(-1)  # [B, N]
    k2 = k2.masked_fill(~key_mask, float("inf"))
    rows = max(1, _MAX_BLOCK // max(1, bsz * n))
    idx_parts, dist_parts = [], []
    for start in range(0, nq, rows):
        q = qp[:, start : start + rows]
        d = torch.baddbmm(k2.unsqueeze(1), q, kp.transpose(1, 2), alpha=-2.0)  # |k|^2 - 2 q.k
        dist, idx = torch.topk(d, k, dim=-1, largest=False, sorted=True)
        idx_parts.append(idx)
        dist_parts.append(dist)
    idx = torch.cat(idx_parts, 1) if len(idx_parts) > 1 else idx_parts[0]
    dist = torch.cat(dist_parts, 1) if len(dist_parts) > 1 else dist_parts[0]
    valid = torch.isfinite(dist)
    return idx, valid


def knn_map_agents(
    query_pos: torch.Tensor,
    key_pos: torch.Tensor,
    key_mask: torch.Tensor,
    num_map: int,
    k: int,
    k_agents: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Neighbours among the tokens ``[map (S), agents (A)]`` of every query.

    With ``k_agents == 0``: the ``k`` nearest of all tokens (:func:`knn`). With ``k_agents > 0``: the ``k``
    nearest map tokens plus the ``k_agents`` nearest agent tokens, so that nearby agents are seen however
    dense the map is around the query.

    Args:
        query_pos: ``[B, Q, 2]`` metres. key_pos ``[B, S + A, 2]``, key_mask ``[B, S + A]``: the map tokens
            then the agent tokens, same frame. num_map: ``S``.

    Returns:
        ``idx [B, Q, K']`` into the tokens (agent ``j`` is ``S + j``) and ``valid [B, Q, K']``.
    """
    if k_agents <= 0:
        return knn(query_pos, key_pos, key_mask, k)
    idx_m, val_m = knn(query_pos, key_pos[:, :num_map], key_mask[:, :num_map], k)
    idx_a, val_a = knn(query_pos, key_pos[:, num_map:], key_mask[:, num_map:], k_agents)
    return torch.cat([idx_m, idx_a + num_map], -1), torch.cat([val_m, val_a], -1)


def gather_tokens(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Gather per-query neighbours: ``x [B, N, C]``, ``idx [B, Q, K]`` -> ``[B, Q, K, C]``."""
    bsz, n, c = x.shape
    _, q, k = idx.shape
    offset = (torch.arange(bsz, device=idx.device) * n).view(bsz, 1, 1)
    flat = (idx + offset).reshape(-1)
    return x.reshape(bsz * n, c).index_select(0, flat).view(bsz, q, k, c)
