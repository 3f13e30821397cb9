"""Controllability: ADE, % Gain, the paper's table layouts, prompt quantity, writers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from prosim.errors import ProsimError
from prosim.eval import controllability as C


def test_ade_over_valid_agents_and_steps() -> None:
    gt = np.zeros((1, 1, 2, 3, 2))  # [B, 1, A, T, 2]
    pred = np.zeros((1, 2, 2, 3, 2))  # [B, M, A, T, 2]
    pred[0, 0, 0, :, 0] = 3.0  # rollout 0, agent 0: 3 m off at every step
    pred[0, 1, 1, 2, 1] = 4.0  # rollout 1, agent 1, last step: 4 m off, but invalid
    valid = np.ones((1, 1, 2, 3), bool)
    valid[0, 0, 1, 2] = False
    # 2 rollouts x (3 + 2) valid agent-steps = 10; errors sum to 9
    assert C.ade(pred, gt, valid) == pytest.approx(9 / 10)
    pv = np.ones((1, 2, 2, 3), bool)
    pv[0, 0, 0, 0] = False  # the rollout lost that agent at step 0
    assert C.ade(pred, gt, valid, pv) == pytest.approx(6 / 9)
    assert np.isnan(C.ade(pred, gt, np.zeros_like(valid)))
    with pytest.raises(ProsimError, match="broadcast"):
        C.ade(pred, np.zeros((1, 1, 3, 3, 2)), valid)


def test_accumulator_pools_over_batches() -> None:
    acc = C.ADEAccumulator()
    acc.add("none", np.ones((4, 2)), np.zeros((4, 2)), np.ones(4, bool))  # 4 x sqrt(2)
    acc.add([], np.zeros((2, 2)), np.zeros((2, 2)), np.ones(2, bool))  # 2 x 0
    acc.add("goal", np.full((1, 2), 0.5), np.zeros((1, 2)), np.ones(1, bool))
    assert acc.ade("none") == pytest.approx(4 * np.sqrt(2) / 6)
    assert acc.result().keys() == {"none", "goal"}


def test_percent_gain_and_conditions() -> None:
    assert C.percent_gain(1.0, 0.4) == pytest.approx(60.0)
    assert C.percent_gain(0.5, 0.6) == pytest.approx(-20.0)  # worse than unconditional: negative gain
    with pytest.raises(ProsimError):
        C.percent_gain(0.0, 0.1)
    assert C.condition_key("text+goal") == "goal+text"
    assert C.condition_key(["action", C.PromptType.SKETCH]) == "sketch+action"
    assert C.condition_key("all") == "goal+sketch+action+text"
    assert C.condition_key("none") == "none" and C.condition_key([]) == "none"
    with pytest.raises(ProsimError, match="unknown prompt type"):
        C.parse_condition("goal+speed")


def _paper_ades() -> dict[str, float]:
    # back out the paper's unconditional ADE from Table 1's goal column: 0.3882 / (1 - 0.5912)
    uncond = 0.3882 / (1 - 0.5912)
    return {"none": uncond, **{k: v[0] for k, v in C.PAPER_RESULTS.items()}}


def test_tables_reproduce_the_paper_layout_and_gains() -> None:
    ades = _paper_ades()
    t1 = C.build_table(ades, C.TABLE1)
    assert [r.label for r in t1] == [
        "Goal Point",
        "Route Sketch",
        "Action Tag",
        "Text",
        "All w/o Text",
        "All Types",
    ]
    for r in t1:
        assert r.gain_percent == pytest.approx(r.paper_gain_percent, abs=0.05), r.label
    ta1 = C.build_table(ades, C.TABLE_A1)
    assert len(ta1) == 8 and ta1[4].condition == "goal+sketch+action"
    for r in ta1:
        assert r.gain_percent == pytest.approx(r.paper_gain_percent, abs=0.1), r.label
    # a missing condition is reported as missing, not invented
    partial = C.build_table({"none": 1.0, "goal": 0.5}, C.TABLE1)
    assert partial[0].gain_percent == pytest.approx(50.0) and partial[1].ade is None
    md = C.table_markdown(partial, "t")
    assert "| % Gain ↑ | 50.00% | – |" in md
    with pytest.raises(ProsimError, match="unconditional"):
        C.build_table({"goal": 0.5})
    combos = C.all_combinations_table({"none": 1.0, "text+goal": 0.8, "sketch": 0.7})
    assert [r.condition for r in combos] == ["sketch", "goal+text"]


def test_prompt_quantity_table() -> None:
    q = C.prompt_quantity_table({1.0: {"goal": 0.2}, 0.25: {"goal": 0.8, "text": 0.9}}, ade_uncond=1.0)
    assert list(q["goal"]) == ["25%", "100%"]
    assert q["goal"]["25%"] == pytest.approx(20.0) and q["goal"]["100%"] == pytest.approx(80.0)
    assert q["text"] == {"25%": pytest.approx(10.0)}
    with pytest.raises(ProsimError, match="outside"):
        C.prompt_quantity_table({1.5: {"goal": 0.2}}, ade_uncond=1.0)
    with pytest.raises(ProsimError, match="no unconditional"):
        C.prompt_quantity_table({0.5: {"goal": 0.2}})
    assert "| goal | 20.00% | 80.00% |" in C.quantity_markdown(q)


def test_report_writers_are_atomic_and_json_clean(tmp_path: Path) -> None:
    ades = _paper_ades()
    quantity = {r: {k: v * (1.2 - 0.2 * r) for k, v in ades.items() if k != "none"} for r in C.PROMPT_RATIOS}
    report = C.controllability_report(ades, quantity, data_label="paper (WOMD)")
    report["extra"] = float("nan")
    out = C.write_json(tmp_path / "sub" / "controllability.json", report)
    back = json.loads(out.read_text())
    assert back["extra"] is None
    assert back["table1"][0]["label"] == "Goal Point"
    assert set(back["prompt_quantity"]["goal"]) == {"25%", "50%", "75%", "100%"}
    md = C.write_markdown(tmp_path / "controllability.md", C.report_markdown(report))
    text = md.read_text()
    assert "Table 1" in text and "Table A1" in text and "Prompt quantity" in text
    assert not list(tmp_path.glob("**/.*.tmp"))
