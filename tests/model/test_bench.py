"""``prosim bench``: the quick grid runs on CPU and prints one JSON object in the Tables A2-A4 layout."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from prosim.errors import ConfigError
from prosim.eval.bench import BenchSettings, run_benchmark


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_bench_quick_json_cli() -> None:
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
    out = subprocess.run(
        [sys.executable, "-m", "prosim", "bench", "--quick", "--json", "--no-text"],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    result = json.loads(out.stdout)  # exactly one JSON object
    assert set(result["tables"]) == {"batch_size", "num_agents", "prompt_quantity"}
    rows = result["tables"]["batch_size"]
    assert {r["batch"] for r in rows} == {1, 4}
    for table in result["tables"].values():
        for r in table:
            assert r["latency_s"] > 0 and len(r["runs_s"]) == 5 and r["flops"] > 0
            assert abs(r["per_scene_s"] * r["batch"] - r["latency_s"]) < 1e-3
    assert result["parameters"]["total"] > 1_000_000  # paper-sized
    assert result["config"]["hidden_dim"] == 128 and result["config"]["encoder_layers"] == 6
    assert result["target"]["target_s"] == 0.6
    assert "agents_16_to_64_growth" in result["checks"]


def test_bench_rejects_too_few_repeats() -> None:
    with pytest.raises(ConfigError, match="repeats"):
        run_benchmark(BenchSettings(repeats=3))


def test_bench_table_selection_is_checked() -> None:
    with pytest.raises(ConfigError, match="unknown bench table 'agents'"):
        BenchSettings(tables=("agents",))
    assert BenchSettings(tables=["num_agents"]).tables == ("num_agents",)
