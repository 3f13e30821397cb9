"""Prompt-following scores on analytic scenes."""

from __future__ import annotations

from types import SimpleNamespace

import labels_synth as S
import numpy as np
import pytest

from prosim.errors import PromptValidationError
from prosim.labels import LabelConfig, PromptKind, ScoreConfig, label_scene, score_rollout, score_rollouts
from prosim.prompts import AgentPrompts, GoalPoint, RouteSketch, ScenePrompts


def _scene():
    return S.scene(
        [
            S.straight(10.0, x0=15.0),
            S.straight(10.0),
            S.turn(1, v=8.0),
            S.lane_change(1, y0=0.0),
            S.from_speed(np.clip(10 - 2.5 * np.clip(S.times(), 0, None), 0, None), x0=-80.0),
        ],
        S.two_lane_map(),
    )


def _replay(sc):
    c = sc.current_index
    ag = sc.agents
    return ag.position[:, c + 1 :, :2], ag.heading[:, c + 1 :], ag.valid[:, c + 1 :]


def _const_vel(sc):
    c = sc.current_index
    ag = sc.agents
    t = np.arange(1, sc.num_steps - c) * sc.dt
    return ag.position[:, c, None, :2] + ag.velocity[:, c, None, :] * t[None, :, None], np.repeat(
        ag.heading[:, c : c + 1], t.size, 1
    )


def test_replay_passes_everything_and_const_vel_fails_the_manoeuvres() -> None:
    sc = _scene()
    p = label_scene(sc, LabelConfig(seed=2))
    rep = score_rollout(sc, p, *_replay(sc))
    assert rep.pass_rate() == 1.0
    assert {s.kind for s in rep.scores} == set(PromptKind)
    cv = score_rollout(sc, p, *_const_vel(sc))
    assert cv.pass_rate() < 0.85
    failed = {(s.agents[0], s.tag) for s in cv.scores if s.kind == PromptKind.ACTION and not s.passed}
    assert (
        ("102", "LeftTurn") in failed
        and ("103", "LeftLaneChange") in failed
        and ("104", "Stopping") in failed
    )
    summary = cv.summary()
    assert summary["goal"]["pass_rate"] < 1.0 and summary["all"]["n"] == len(cv.scores)


def test_goal_radius_and_sketch_order() -> None:
    sc = S.scene([S.straight(10.0)])
    pos, head, val = _replay(sc)
    p = ScenePrompts(
        agents=[
            AgentPrompts(
                "100", goal=GoalPoint(81.5, 0.0, 8.0), sketch=RouteSketch([(10, 0.2), (20, 0.2), (30, 0.2)])
            )
        ]
    )
    r = score_rollout(sc, p, pos, head, val, config=ScoreConfig(goal_radius_m=2.0))
    goal, sketch = r.scores
    assert goal.kind == PromptKind.GOAL and goal.passed and goal.value == pytest.approx(1.5, abs=1e-3)
    assert sketch.passed and sketch.value == pytest.approx(0.2, abs=1e-3)
    assert not score_rollout(sc, p, pos, head, val, config=ScoreConfig(goal_radius_m=1.0)).scores[0].passed
    # the same points in reverse order cannot be matched monotonically along the path
    rev = ScenePrompts(agents=[AgentPrompts("100", sketch=RouteSketch([(30, 0.2), (20, 0.2), (10, 0.2)]))])
    assert not score_rollout(sc, rev, pos, head, val).scores[0].passed


def test_missing_agents_are_skipped_and_bad_shapes_raise() -> None:
    sc = _scene()
    p = label_scene(sc)
    pos, head, val = _replay(sc)
    r = score_rollout(sc, p, pos[:2], head[:2], val[:2], agent_ids=["100", "101"])
    assert r.skipped > 0 and all(set(s.agents) <= {"100", "101"} for s in r.scores)
    with pytest.raises(PromptValidationError):
        score_rollout(sc, p, pos[:, :, 0], head, val)
    with pytest.raises(PromptValidationError):
        score_rollout(sc, p, pos, head, val, agent_ids=["100"])


def test_batched_rollout_object() -> None:
    sc = _scene()
    p = label_scene(sc)
    pos, head, val = _replay(sc)
    cpos, chead = _const_vel(sc)
    ro = SimpleNamespace(
        position=np.stack([pos, cpos])[None],
        heading=np.stack([head, chead])[None],
        valid=np.stack([val, val])[None],
        agent_ids=[list(sc.agents.ids)],
    )
    reports = score_rollouts(ro, [sc], [p])
    assert len(reports) == 1 and len(reports[0]) == 2
    assert reports[0][0].pass_rate() == 1.0 and reports[0][1].pass_rate() < 1.0
