"""Neighbour selection: the nearest tokens, and map tokens and agent tokens picked separately."""

from __future__ import annotations

import torch

from prosim.model.knn import knn, knn_map_agents


def _points(n: int, scale: float, seed: int) -> torch.Tensor:
    return torch.randn(1, n, 2, generator=torch.Generator().manual_seed(seed)) * scale


def test_knn_is_nearest_first_and_skips_masked_keys() -> None:
    keys = torch.tensor([[[5.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.5, 0.0]]])
    mask = torch.tensor([[True, True, True, False]])
    idx, valid = knn(torch.zeros(1, 1, 2), keys, mask, 4)
    assert idx[0, 0, :3].tolist() == [1, 2, 0]
    assert valid[0, 0].tolist() == [True, True, True, False]


def test_split_neighbours_without_agents_is_plain_knn() -> None:
    q, m, a = _points(6, 10, 0), _points(40, 10, 1), _points(7, 10, 2)
    mm, am = torch.rand(1, 40) > 0.2, torch.rand(1, 7) > 0.3
    i0, v0 = knn(q, torch.cat([m, a], 1), torch.cat([mm, am], 1), 8)
    i1, v1 = knn_map_agents(q, torch.cat([m, a], 1), torch.cat([mm, am], 1), 40, 8, 0)
    assert torch.equal(i0, i1) and torch.equal(v0, v1)


def test_split_neighbours_see_agents_behind_a_dense_map() -> None:
    # 30 map tokens within 3 m of the query, agents at 10, 20 and 40 m: one shared K = 16 sees no agent
    m = _points(30, 1.0, 3)
    a = torch.tensor([[[10.0, 0.0], [0.0, 20.0], [40.0, 0.0]]])
    q = torch.zeros(1, 1, 2)
    ones_m, ones_a = torch.ones(1, 30, dtype=torch.bool), torch.ones(1, 3, dtype=torch.bool)
    keys, ones = torch.cat([m, a], 1), torch.cat([ones_m, ones_a], 1)
    idx, valid = knn_map_agents(q, keys, ones, 30, 16, 0)
    assert not (idx >= 30).any()
    idx, valid = knn_map_agents(q, keys, ones, 30, 16, 2)
    assert idx.shape[-1] == 18 and bool(valid.all())
    assert (idx[0, 0, :16] < 30).all() and idx[0, 0, 16:].tolist() == [30, 31]
