"""The unconditional / all-types ADE by agent class (:class:`prosim.eval.control_pass.AgentClassADE`)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from prosim.eval.control_pass import AgentClassADE, agent_classes
from prosim.eval.report import class_markdown
from prosim.scene import AgentType
from prosim.synth.embedded import embedded_scenes


def test_classes_name_each_slots_type_and_speed_at_the_current_step() -> None:
    scene = embedded_scenes()[0]
    ag, ci = scene.agents, scene.current_index
    vel = ag.velocity.copy()
    vel[0, ci, :2] = (0.1, 0.0)
    vel[1, ci, :2] = (3.0, 4.0)  # 5 m/s: fast (the slow class ends below 5)
    types = ag.types.copy()
    types[1] = int(AgentType.CYCLIST)
    scene = dataclasses.replace(scene, agents=dataclasses.replace(ag, velocity=vel, types=types))
    got = agent_classes(scene, np.array([1, -1, 0]))
    assert got == ["cyclist/fast", "", f"{AgentType(int(types[0])).name.lower()}/still"]


def test_parts_sum_to_the_pooled_ade_and_merge_exactly() -> None:
    gt = np.zeros((3, 4, 2))
    gv = np.ones((3, 4), bool)
    pred = np.zeros((1, 3, 4, 2))
    pred[0, 0, :, 0], pred[0, 1, :, 0], pred[0, 2, :, 0] = 1.0, 3.0, 5.0
    pv = np.ones((1, 3, 4), bool)
    pv[0, 2, 2:] = False  # the rollout's invalid steps are not counted
    classes = ["vehicle/fast", "vehicle/fast", "pedestrian/slow"]
    acc = AgentClassADE()
    acc.add("none", classes, pred, pv, gt, gv)
    r = acc.result()["none"]
    assert r["vehicle/fast"]["ade"] == pytest.approx(2.0) and r["pedestrian/slow"]["ade"] == pytest.approx(
        5.0
    )
    assert r["vehicle/fast"]["share"] == pytest.approx(0.8)
    pooled = (4 * 1.0 + 4 * 3.0 + 2 * 5.0) / 10
    assert sum(v["contribution_m"] for v in r.values()) == pytest.approx(pooled)
    a, b = AgentClassADE(), AgentClassADE()
    a.add("none", classes, pred, pv, gt, gv)
    b.add("none", classes[:2] + ["vehicle/still"], pred, pv, gt, gv)
    both = AgentClassADE()
    both.add("none", classes, pred, pv, gt, gv)
    both.add("none", classes[:2] + ["vehicle/still"], pred, pv, gt, gv)
    a.merge(AgentClassADE.from_state(b.state()))
    assert a.result() == both.result()
    table = class_markdown(a.result(), "ADE by agent class (m)")
    assert "| pedestrian/slow | 5.000 / 10.0 % / 0.500 |" in table
