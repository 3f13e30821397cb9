"""The conflicting-prompt benchmark, checked with a scripted policy that follows goals only."""

from __future__ import annotations

import numpy as np
import pytest

from prosim.errors import ConfigError
from prosim.eval.conflicts import ConflictConfig, choose_conflicts, conflict_benchmark, prompts_of_future


@pytest.fixture(scope="module")
def scene():
    import prosim.api as ps

    return ps.load_scene("embedded#2")


def test_alternatives_start_at_the_agent_and_end_elsewhere(scene):
    cfg = ConflictConfig(agents_per_scene=3)
    chosen = choose_conflicts(scene, cfg, np.random.default_rng(0))
    assert len(chosen) == 3
    for i, lp, lh, ap, ah in chosen:
        assert np.allclose(ap[0], lp[0]) and np.isclose(ah[0], lh[0])
        assert np.linalg.norm(ap[-1] - lp[-1]) >= cfg.min_separation_m
        p = prompts_of_future(scene, i, lp, lh, np.random.default_rng(0))
        assert (p["goal"].x, p["goal"].y) == pytest.approx(tuple(lp[-1])) and p["goal"].t == pytest.approx(
            8.0
        )
        assert len(p["sketch"].points) == 8 and p["action"] and p["text"]


def test_a_goal_follower_follows_the_goal_in_every_conflict(scene, tiny_prompt_model):
    cfg = ConflictConfig(
        agents_per_scene=3, pairs=(("goal", "sketch"), ("sketch", "goal")), types=("goal", "sketch")
    )
    report = conflict_benchmark(tiny_prompt_model(goal_seeking=True), [scene], cfg, supports_text=False)
    rows = {(r.first, r.second): r for r in report.rows}
    assert rows[("goal", "sketch")].follow_first == 1.0 and rows[("goal", "sketch")].n == 6
    assert rows[("sketch", "goal")].follow_first == 0.0
    assert rows[("goal", None)].follow_first == 1.0  # the goal alone moves it to the alternative
    assert rows[("sketch", None)].follow_first < 1.0  # this scripted policy ignores sketches
    md = report.markdown()
    assert "| goal vs sketch | 100 % | 6 |" in md and "3 agents in 1 scenes" in md


def test_bad_types_are_refused():
    with pytest.raises(ConfigError, match="unknown prompt type 'speed'"):
        ConflictConfig(pairs=(("goal", "speed"),))
