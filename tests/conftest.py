"""Shared fixtures. Real scenes are read from ``PROSIM_TEST_DATA`` (default ``../shared/data``).

Tests that need them use the ``data_root`` fixture: they skip with a reason when the data is absent,
except under CI (``CI=true``), where missing data is an error.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from prosim.utils.data import test_data_root


def _require(path: Path) -> Path:
    if not path.exists():
        reason = f"real test data not found at {path} (set PROSIM_TEST_DATA)"
        if os.environ.get("CI"):
            pytest.fail(reason + " -- CI must not skip data tests")
        pytest.skip(reason)
    return path


@pytest.fixture(scope="session")
def data_root() -> Path:
    return _require(test_data_root())


@pytest.fixture(scope="session")
def womd_dir(data_root: Path) -> Path:
    return _require(data_root / "womd")


@pytest.fixture(scope="session")
def demo_cache_dir(data_root: Path) -> Path:
    return _require(data_root / "prosim_demo" / "trajdata_cache")


@pytest.fixture
def single_torch_thread():
    """Run a test with one torch thread: tiny tensors, and OpenMP busy-waiting with 2 threads on a
    shared 2-core machine can make them an order of magnitude slower."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)
