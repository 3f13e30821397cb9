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


def test_model_latency_times_the_shipped_model_through_the_simulator(monkeypatch: pytest.MonkeyPatch) -> None:
    import prosim.model.road_guard as road_guard
    from prosim.eval.bench import MODEL_LATENCY_SETTINGS, run_model_latency

    builds = []
    real = road_guard.signed_distance_field
    monkeypatch.setattr(
        road_guard, "signed_distance_field", lambda *a, **k: builds.append(1) or real(*a, **k)
    )
    road_guard.clear_road_field_cache()
    result = run_model_latency("default", "embedded#3", repeats=2, warmup=1, threads=1)
    assert tuple(result["settings"]) == MODEL_LATENCY_SETTINGS and result["agents"] > 20
    for name, cell in result["settings"].items():
        assert cell["latency_s"] > 0 and len(cell["runs_s"]) == 2, name
    assert result["ratios"]["no guards"] == 1.0 and result["target_ratio"] == 2.0
    # the shipped config guards the road: built once for "as configured" (then cached), and again before
    # every run of "first rollout" (3 rounds); "no guards" and "collision guard" never build it
    assert len(builds) == 1 + 3
    with pytest.raises(ConfigError, match="repeats"):
        run_model_latency("default", repeats=0)


def test_bench_model_cli_prints_one_json_object(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from prosim.cli import main

    monkeypatch.setenv("OMP_WAIT_POLICY", "PASSIVE")  # no re-exec: run in this process
    assert main(["bench", "--model", "default", "--json", "--repeats", "1", "--warmup", "0"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["scene"] == "embedded#3" and result["threads"] == 1
    assert set(result["ratios"]) == {"no guards", "collision guard", "as configured", "first rollout"}
