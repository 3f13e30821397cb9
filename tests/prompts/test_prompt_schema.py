"""Prompt schema: construction, validation errors naming fields, JSON/YAML round trips."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from prosim.errors import PromptValidationError
from prosim.prompts import (
    SCHEMA_VERSION,
    ActionTag,
    ActionType,
    AgentPrompts,
    GoalPoint,
    InteractionTag,
    InteractionType,
    RouteSketch,
    ScenePrompts,
    agent_ref,
    load_prompts,
    resolve_agent_ref,
    save_prompts,
)
from prosim.scene import SceneSource, make_scene


def _scene(n: int = 3):
    t = 91
    pos = np.zeros((n, t, 2))
    pos[:, :, 0] = np.arange(t) * 1.0
    pos[:, :, 1] = np.arange(n)[:, None] * 4.0
    return make_scene(
        scenario_id="s1",
        agent_ids=[f"a{i}" for i in range(n)],
        agent_types=np.ones(n),
        position=pos,
        heading=np.zeros((n, t)),
        velocity=np.zeros((n, t, 2)),
        size=np.tile([4.5, 2.0, 1.5], (n, 1)),
        valid=np.ones((n, t), bool),
        current_index=10,
        sdc_index=1,
        source=SceneSource("test", "mem"),
        frame_name="test",
    )


def _prompts() -> ScenePrompts:
    return ScenePrompts(
        scenario_id="s1",
        agents=[
            AgentPrompts(
                agent="a0",
                goal=GoalPoint(3.0, 4.0, 8.0),
                sketch=RouteSketch([(0, 0), (5, 0.5), (9, 1)]),
                actions=[ActionTag("Accelerate", 0.0, 2.5), ActionTag(ActionType.STRAIGHT, 0.0, 8.0)],
            ),
            AgentPrompts(agent="a2", actions=[ActionTag(type="Parked", t_start=0, t_end=8)]),
        ],
        interactions=[InteractionTag("Following", ("a0", "a2"), 1.0, 6.0)],
        text="Let <A0> accelerate for the first 2.5 seconds.\n<ego> follows <A_2> from 1.0 s to 6.0 s.",
    )


def test_version_and_defaults() -> None:
    p = _prompts()
    assert p.version == SCHEMA_VERSION == "1.0"
    assert p.for_agent("a2").actions[0].tag is ActionType.PARKED
    assert p.for_agent("zz") is None
    assert p.text_agent_indices() == [0, None, 2]
    assert len(p.sentences()) == 2
    assert ActionType.LEFT_TURN.group == "turn" and ActionType.KEEP_LANE.group == "lane"


@pytest.mark.parametrize("suffix", [".json", ".yaml", ".yml"])
def test_round_trip(tmp_path: Path, suffix: str) -> None:
    p = _prompts()
    path = save_prompts(p, tmp_path / f"p{suffix}")
    assert load_prompts(path) == p
    if suffix == ".json":
        data = json.loads(path.read_text())
        assert data["agents"][0]["actions"][0] == {"tag": "Accelerate", "t_start": 0.0, "t_end": 2.5}


def test_overtaking_reads_as_bypassing() -> None:
    assert InteractionTag("Overtaking", ("a", "b"), 0, 1).tag is InteractionType.BYPASSING


@pytest.mark.parametrize(
    "build,field,words",
    [
        (lambda: ActionTag("Fly", 0, 1), "tag", "unknown tag 'Fly'"),
        (lambda: ActionTag("Parked", 3, 1), "t_end", "before t_start"),
        (lambda: RouteSketch([]), "points", "empty"),
        (lambda: RouteSketch([(1, 1)]), "points", "1 point"),
        (lambda: RouteSketch([(1, 1), (1, 1), (1.001, 1)]), "points", "degenerate"),
        (lambda: GoalPoint(1, 2, 0.0), "t", "after the current step"),
        (lambda: GoalPoint(float("nan"), 2, 1.0), "x", "finite"),
        (lambda: InteractionTag("Following", ("a", "a"), 0, 1), "agents", "twice"),
        (
            lambda: ScenePrompts.model_validate(
                {"agents": [{"agent": "a", "actions": [{"tag": "X", "t_start": 0, "t_end": 1}]}]}
            ),
            "agents[0].actions[0].tag",
            "unknown tag",
        ),
        (
            lambda: ScenePrompts.model_validate({"agents": [{"agent": "a", "sketch": {"points": []}}]}),
            "agents[0].sketch.points",
            "empty",
        ),
        (lambda: ScenePrompts(agents=[AgentPrompts("a"), AgentPrompts("a")]), "agents[1].agent", "twice"),
        (lambda: ScenePrompts(version="2.0"), "version", "unsupported"),
        (lambda: ScenePrompts.model_validate({"agents": [], "bogus": 1}), "bogus", "xtra"),
    ],
)
def test_errors_name_the_field(build, field: str, words: str) -> None:
    with pytest.raises(PromptValidationError) as info:
        build()
    assert info.value.field == field
    assert words in str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    "prompts,field,words",
    [
        (ScenePrompts(agents=[AgentPrompts("nobody")]), "agents[0].agent", "unknown agent 'nobody'"),
        (ScenePrompts(agents=[AgentPrompts("a0", goal=GoalPoint(0, 0, 9.0))]), "agents[0].goal.t", "horizon"),
        (
            ScenePrompts(agents=[AgentPrompts("a1", actions=[ActionTag("Straight", 0, 8.5)])]),
            "agents[0].actions[0].t_end",
            "horizon",
        ),
        (
            ScenePrompts(interactions=[InteractionTag("Yielding", ("a0", "ghost"), 0, 1)]),
            "interactions[0].agents[1]",
            "unknown agent",
        ),
        (ScenePrompts(text="Let <A7> stop."), "text", "<A7>"),
        (ScenePrompts(scenario_id="other"), "scenario_id", "scenario"),
    ],
)
def test_validate_for_scene(prompts: ScenePrompts, field: str, words: str) -> None:
    sc = _scene()
    with pytest.raises(PromptValidationError) as info:
        prompts.validate_for(sc)
    assert info.value.field == field and words in str(info.value)


def test_validate_for_accepts_good_prompts() -> None:
    sc = _scene()
    p = _prompts()
    assert p.validate_for(sc) is p
    assert p.validate_for(sc, horizon=9.0) is p
    with pytest.raises(PromptValidationError):
        p.validate_for(sc, horizon=5.0)


def test_agent_references() -> None:
    sc = _scene()
    assert agent_ref(0, sc.sdc_index) == "<A0>" and agent_ref(1, sc.sdc_index) == "<ego>"
    assert resolve_agent_ref("<ego>", sc) == "a1"
    assert resolve_agent_ref("<A_2>", sc) == "a2" and resolve_agent_ref("<A0>", sc) == "a0"
    with pytest.raises(PromptValidationError):
        resolve_agent_ref("<A9>", sc)


def test_load_errors_name_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "p.yaml"
    bad.write_text("agents:\n  - agent: a\n    actions:\n      - {tag: Zoom, t_start: 0, t_end: 1}\n")
    with pytest.raises(PromptValidationError) as info:
        load_prompts(bad)
    assert str(bad) in str(info.value) and info.value.field == "agents[0].actions[0].tag"
    broken = tmp_path / "p.json"
    broken.write_text("{not json")
    with pytest.raises(PromptValidationError, match="not valid JSON"):
        load_prompts(broken)
    with pytest.raises(PromptValidationError, match="suffix"):
        load_prompts(tmp_path / "p.txt")
    with pytest.raises(PromptValidationError, match="cannot read"):
        load_prompts(tmp_path / "missing.json")


def test_models_are_frozen() -> None:
    g = GoalPoint(1, 2, 3)
    with pytest.raises(ValidationError):
        g.x = 5  # type: ignore[misc]
