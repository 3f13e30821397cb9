"""The model on a real collated scene, and end-to-end gradients into the text module's LoRA weights."""

from __future__ import annotations

import pytest
import torch

from prosim.model import ProSimModel
from prosim.model.synthetic import synthetic_batch, tiny_model_config

SMALL = dict(  # on top of tiny_model_config
    future_steps=20,
    replan_every=10,
)


@pytest.mark.data
def test_rollout_on_demo_scene(demo_cache_dir) -> None:
    from prosim.batch import collate
    from prosim.io.registry import load_scene

    scene = load_scene(f"{demo_cache_dir}#3")
    batch = collate([scene])
    torch.manual_seed(0)
    m = ProSimModel(tiny_model_config(**SMALL)).eval()
    with torch.no_grad():
        r = m.rollout(batch, 2, torch.Generator().manual_seed(0))
    a = batch.agent_pos.shape[1]
    assert r.position.shape == (1, 2, a, 20, 2)
    alive = batch.agent_mask & batch.agent_valid[:, :, 10]
    assert torch.equal(r.valid[:, 0, :, 0], alive)
    assert torch.isfinite(r.position[r.valid]).all()
    # the first predicted step stays near the current pose of every driven agent
    step = (r.position[:, 0, :, 0] - batch.agent_pos[:, :, 10]).norm(dim=-1)[alive]
    assert float(step.max()) < 5.0


@pytest.mark.slow
def test_gradients_reach_lora_through_rollout() -> None:
    pytest.importorskip("peft")
    torch.manual_seed(0)
    cfg = tiny_model_config(**SMALL, text={"lm_path": "builtin:tiny", "max_agents": 8})
    m = ProSimModel(cfg).train()
    b = synthetic_batch(1, 4, 20, segment_points=6, prompt_fraction=1.0, text=True)
    r = m.rollout(b, 1, torch.Generator().manual_seed(0))
    r.position[..., -1, :].pow(2).sum().backward()
    lora = [p for n, p in m.named_parameters() if "lora_" in n]
    assert lora, "the text module has no LoRA parameters"
    assert any(p.grad is not None and float(p.grad.abs().sum()) > 0 for p in lora)
    for name in ("encoder", "generator", "policy"):
        sub = getattr(m, name)
        assert any(p.grad is not None and float(p.grad.abs().sum()) > 0 for p in sub.parameters()), name
