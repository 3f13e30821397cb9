"""Prompt files are parsed with limits (issue 13): size, nesting depth, YAML alias expansion; every
failure is one short line naming the file (never the input repeated)."""

from __future__ import annotations

import resource
from pathlib import Path

import pytest

from prosim.errors import PromptValidationError
from prosim.prompts import load_prompts


def _alias_bomb(levels: int) -> str:
    lines = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, levels + 1):
        lines.append(f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]")
    return "\n".join(lines) + "\n"


CASES = {
    "bomb9.yaml": (_alias_bomb(9), "expands to more than"),
    "bomb8.yaml": (_alias_bomb(8), "expands to more than"),
    "bomb_in_agents.yaml": (_alias_bomb(7) + "agents: *a7\n", "expands to more than"),
    "cycle.yaml": ("a: &x [1, *x]\n", "cycle"),
    "deep.json": ("[" * 50_000 + "]" * 50_000, "nested"),
    "deep.yaml": ("[" * 50_000 + "]" * 50_000, "nested"),
    "deep_ok_for_json.json": ('{"agents": ' + "[" * 100 + "]" * 100 + "}", "nested deeper than"),
    "intkey.yaml": ("1: 2\n", "mapping key of type int"),
    "intkey_agents.yaml": ("agents:\n  - {1: x}\n", "mapping key of type int"),
    "longref.json": ('{"text": "<A' + "9" * 5000 + '> goes"}', "more than 9 digits"),
    "bigint.json": ('{"agents": [{"agent": ' + "9" * 5000 + "}]}", "too many digits"),
    "bigstr.json": ('{"agents": [{"agent": "x", "goal": "' + "y" * 2_000_000 + '"}]}', "GoalPoint"),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_hostile_prompt_files_give_one_short_line(tmp_path: Path, name: str) -> None:
    text, words = CASES[name]
    path = tmp_path / name
    path.write_text(text)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(PromptValidationError) as info:
        load_prompts(path)
    msg = str(info.value)
    assert msg.startswith(str(path)) and "\n" not in msg and words in msg, msg
    assert len(msg) < 500, len(msg)
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert grown_mb < 200, grown_mb


def test_non_utf8_and_oversized_files(tmp_path: Path) -> None:
    bad = tmp_path / "p.json"
    bad.write_bytes(b'{"text": "\xff\xfe"}')
    with pytest.raises(PromptValidationError, match="not UTF-8"):
        load_prompts(bad)
    big = tmp_path / "big.json"
    big.write_text('{"text": "' + "x" * (5 << 20) + '"}')
    with pytest.raises(PromptValidationError, match="larger than"):
        load_prompts(big)


def test_plain_yaml_anchors_still_load(tmp_path: Path) -> None:
    path = tmp_path / "p.yaml"
    path.write_text(
        "agents:\n  - &a {agent: '1', actions: [{tag: Accelerate, t_start: 0, t_end: 2}]}\n  - {agent: '2'}\n"
        "text: <A1> speeds up\n"
    )
    prompts = load_prompts(path)
    assert [a.agent for a in prompts.agents] == ["1", "2"] and prompts.text == "<A1> speeds up"
