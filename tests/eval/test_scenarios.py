"""The triggered-scenario benchmark (``prosim.eval.scenarios``, ``prosim eval --scenarios``)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from prosim.errors import ConfigError
from prosim.eval.scenarios import ScenarioBenchConfig, _summary, evaluate_scenarios, scenarios_markdown

SCENARIOS = Path(__file__).resolve().parents[2] / "examples" / "scenarios"
TWO = [SCENARIOS / "hard_brake_lead.json", SCENARIOS / "pedestrian_crossing.json"]


def test_a_goal_following_policy_passes_every_triggered_goal_in_every_episode(tiny_prompt_model):
    policy = tiny_prompt_model(goal_seeking=True)
    rep = evaluate_scenarios(TWO, policy, ScenarioBenchConfig(seeds=3), name="goal-seeker")
    assert rep["model"] == "goal-seeker" and rep["seeds"] == 3
    assert [sc["name"] for sc in rep["scenarios"]] == ["hard_brake_lead", "pedestrian_crossing"]
    for sc in rep["scenarios"]:
        assert sc["fired"] == 1.0 and len(sc["episodes"]) == 3
        goals = [p for p in sc["prompts"] if p["kind"] == "goal"]
        assert goals and all(p["pass_rate"] == 1.0 and p["n"] == 3 for p in goals)
        assert all(p["mean_value"] < 2.0 for p in goals)  # metres from the goal at its time
    # episodes differ by seed (the Policy samples), and the same seeds give the same episodes
    values = [s["value"] for e in rep["scenarios"][0]["episodes"] for s in e["scores"]]
    assert len(set(np.round(values, 6))) > 1
    again = evaluate_scenarios(TWO[:1], policy, ScenarioBenchConfig(seeds=3))
    assert again["scenarios"][0]["episodes"] == rep["scenarios"][0]["episodes"]
    md = scenarios_markdown(rep)
    assert "| hard_brake_lead | 100 % |" in md and "goal veh_16: 100 %" in md


def test_the_summary_counts_episodes_and_prompts():
    ep = [
        {
            "seed": 0,
            "fired": [["a", 10]],
            "scores": [{"kind": "goal", "tag": None, "agents": ["x"], "passed": True, "value": 1.0}],
        },
        {
            "seed": 1,
            "fired": [],
            "scores": [{"kind": "goal", "tag": None, "agents": ["x"], "passed": False, "value": 3.0}],
        },
        {
            "seed": 2,
            "fired": [["a", 20]],
            "scores": [],
        },  # the trigger fired but nothing was scored: not passed
    ]
    sc = _summary(Path("s.json"), "embedded#1", ["a"], ep)
    assert sc["fired"] == pytest.approx(2 / 3) and sc["all_passed"] == pytest.approx(1 / 3)
    assert sc["prompts"] == [
        {"kind": "goal", "tag": None, "agents": ["x"], "n": 2, "pass_rate": 0.5, "mean_value": 2.0}
    ]


def test_bad_settings_and_files_are_refused(tmp_path, tiny_prompt_model):
    with pytest.raises(ConfigError) as err:
        ScenarioBenchConfig(seeds=0)
    assert err.value.field == "scenarios.seeds"
    with pytest.raises(ConfigError) as err:
        ScenarioBenchConfig(episode_steps=81)
    assert err.value.field == "scenarios.episode_steps"
    plain = tmp_path / "plain.json"
    plain.write_text(json.dumps({"scene": "embedded#2", "agents": []}))
    with pytest.raises(ConfigError) as err:
        evaluate_scenarios([plain], tiny_prompt_model(), ScenarioBenchConfig(seeds=1))
    assert err.value.field == "triggers" and "plain.json" in str(err.value)


def test_cli_runs_the_benchmark_without_data(tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "prosim", "eval", "--model", "const-velocity", "--scenarios", str(TWO[0])]
    r = subprocess.run(
        [*cmd, "--scenario-seeds", "2", "--out", str(out), "--json"],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)["scenarios"]["const-velocity"]
    assert summary["seeds"] == 2 and summary["scenarios"][0]["fired"] == 1.0
    assert "episodes" not in summary["scenarios"][0]
    full = json.loads((out / "scenarios.json").read_text())
    assert len(full["models"]["const-velocity"]["scenarios"][0]["episodes"]) == 2
    assert "Triggered scenarios" in (out / "scenarios.md").read_text()
    r = subprocess.run(
        [*cmd, "--scenario-seeds", "0", "--out", str(out)],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 2 and "--scenario-seeds" in r.stderr and "Traceback" not in r.stderr
