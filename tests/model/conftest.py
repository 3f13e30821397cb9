"""Model tests run single-threaded: the tensors are tiny, and on a shared 2-core machine OpenMP's
busy-waiting with 2 threads can make them an order of magnitude slower."""

from __future__ import annotations

from typing import Iterator

import pytest
import torch


@pytest.fixture(autouse=True)
def _single_thread() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)
