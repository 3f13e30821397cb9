"""prosim.train.evaluate: the Table 1 protocol on a (tiny, freshly built) model."""

from __future__ import annotations

import math

import pytest
import torch

from prosim.synth.embedded import embedded_scenes_dir
from prosim.train.config import PromptSource, load_train_config
from prosim.train.data import Collator, SceneDataset
from prosim.train.evaluate import agent_subset, condition_batch, evaluate, load_trained_model
from prosim.train.run import export_model

EMBEDDED = str(embedded_scenes_dir())


def test_condition_batch_keeps_only_the_condition_on_the_subset() -> None:
    cfg = load_train_config("smoke")
    ds = SceneDataset(EMBEDDED, [0], PromptSource.ON_THE_FLY)
    b = Collator(cfg.data.batch)([ds[0]]).batch
    sub = agent_subset(b, 0.5, seed=0)
    prompted = b.goal_mask | b.sketch_mask.any(-1) | b.action_mask.any(-1)
    assert sub.sum() == round(0.5 * prompted.sum().item()) and (sub <= prompted).all()
    assert torch.equal(sub, agent_subset(b, 0.5, seed=0))
    g = condition_batch(b, "goal", sub, 2)
    assert torch.equal(g.goal_mask, b.goal_mask & sub) and not g.sketch_mask.any() and not g.action_mask.any()
    assert g.text == [None]
    t = condition_batch(b, "text", sub, 2)
    assert not t.goal_mask.any()
    if t.text[0]:
        import re

        refs = {int(m.group(1)) for m in re.finditer(r"<A_?(\d+)>", t.text[0])}
        assert refs <= set(sub[0].nonzero().squeeze(-1).tolist()) and t.text[0].count("\n") <= 1
    none = condition_batch(b, "none", sub, 2)
    assert not none.goal_mask.any() and none.text == [None]


@pytest.mark.slow
def test_evaluate_reports_table1(tmp_path) -> None:
    from prosim.model import ProSimModel

    cfg = load_train_config("smoke")
    torch.manual_seed(0)
    model = ProSimModel(cfg.model_config())
    path = export_model(model, tmp_path)
    loaded = load_trained_model(path)
    rep = evaluate(loaded, EMBEDDED, holdout=2, batch_size=2, conditions=("none", "goal", "sketch"))
    assert rep["num_scenes"] == 2
    assert set(rep["ade"]) == {"none", "goal", "sketch"} and all(math.isfinite(v) for v in rep["ade"].values())
    row = {r["condition"]: r for r in rep["table1"]}
    assert row["goal"]["gain_percent"] == pytest.approx(
        (rep["ade"]["none"] - rep["ade"]["goal"]) / rep["ade"]["none"] * 100)
