"""The ADE split into prompted and unprompted agents (:class:`prosim.eval.control_pass.PromptedSplit`)."""

from __future__ import annotations

import numpy as np
import pytest

from prosim.eval.control_pass import PromptedSplit, prompted_slots
from prosim.prompts import AgentPrompts, GoalPoint, ScenePrompts


def _prompts() -> ScenePrompts:
    return ScenePrompts(
        scenario_id="s",
        agents=(
            AgentPrompts(agent="a", goal=GoalPoint(x=1.0, y=2.0, t=8.0)),
            AgentPrompts(agent="b"),
        ),
        interactions=(),
    )


def test_prompted_slots_follow_the_condition_types_and_padding() -> None:
    p = _prompts()
    assert prompted_slots(p, ["a", "b", ""], "goal").tolist() == [True, False, False]
    assert prompted_slots(p, ["b", "a"], "sketch").tolist() == [False, False]  # a has no sketch
    assert prompted_slots(p, ["a", "b"], "goal+sketch+action").tolist() == [True, False]
    assert prompted_slots(p, ["a", "b"], "goal+sketch+action+text") is None  # text names are not attributed


def _one_scene(err_prompted: float, err_other: float, uncond_prompted: float, uncond_other: float):
    gt = np.zeros((2, 4, 2))
    gv = np.ones((2, 4), bool)
    pred = np.zeros((1, 2, 4, 2))
    pred[0, 0, :, 0], pred[0, 1, :, 0] = err_prompted, err_other
    unc = np.zeros((1, 2, 4, 2))
    unc[0, 0, :, 0], unc[0, 1, :, 0] = uncond_prompted, uncond_other
    return pred, unc, gt, gv


def test_split_ades_and_the_gain_ceiling() -> None:
    split = PromptedSplit()
    pred, unc, gt, gv = _one_scene(0.5, 1.0, 3.0, 1.0)
    pv = np.ones((1, 2, 4), bool)
    split.add("goal", np.array([True, False]), pred, pv, unc, pv, gt, gv)
    r = split.result()["goal"]
    assert r["prompted_share"] == pytest.approx(0.5)
    assert (r["ade_prompted"], r["ade_unprompted"]) == pytest.approx((0.5, 1.0))
    assert (r["uncond_ade_prompted"], r["uncond_ade_unprompted"]) == pytest.approx((3.0, 1.0))
    # a perfect prompted agent and an unchanged other agent: (2.0 - 0.5) / 2.0 = 75 % of the pooled ADE
    assert r["gain_ceiling_percent"] == pytest.approx(75.0)
    # the prompted rollout's invalid steps are not counted
    pv2 = pv.copy()
    pv2[0, 0, 2:] = False
    other = PromptedSplit()
    other.add("goal", np.array([True, False]), pred, pv2, unc, pv, gt, gv)
    assert other.parts["prompted"].count("goal") == 2 and other.parts["uncond_prompted"].count("goal") == 4


def test_split_merges_and_round_trips_exactly() -> None:
    a, b, both = PromptedSplit(), PromptedSplit(), PromptedSplit()
    pv = np.ones((1, 2, 4), bool)
    m = np.array([True, False])
    for target, args in ((a, _one_scene(0.5, 1.0, 3.0, 1.0)), (b, _one_scene(0.1, 2.0, 1.0, 2.5))):
        pred, unc, gt, gv = args
        target.add("sketch", m, pred, pv, unc, pv, gt, gv)
        both.add("sketch", m, pred, pv, unc, pv, gt, gv)
    a.merge(b)
    assert a.result() == both.result()
    assert PromptedSplit.from_state(a.state()).result() == both.result()
