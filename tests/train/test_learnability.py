"""Learnability: the model and its training path overfit one scene (issue 16, item 6).

A model that cannot overfit one scene cannot learn a corpus. One embedded SUMO scene, 8 agents (3 of
them moving up to 12 m/s), the project's own training losses: teacher-forced windows, then self-forced
windows (closed-loop states, logged targets). The unconditional closed-loop rollout must end within
0.3 m ADE of the log, from over 2 m before training.
"""

from __future__ import annotations

import pytest
import torch

STEPS_TEACHER_FORCED = 300
STEPS_SELF_FORCED = 600


@pytest.mark.slow
def test_model_overfits_one_scene_in_closed_loop() -> None:
    from prosim.synth import embedded_scenes
    from prosim.train.config import load_train_config
    from prosim.train.data import Collator
    from prosim.train.module import _lightning_module, prepare_prompts

    torch.manual_seed(0)
    overrides = [
        "stage=stage1",
        "model.head=gaussian",
        "data.batch.max_agents=8",
        "model.plan_horizon=80",
        "loss.self_forced_max_drift=2.0",
    ]
    tf = load_train_config("smoke", [*overrides, "trainer.rollout=teacher_forced"])
    sf = load_train_config("smoke", [*overrides, "trainer.rollout=self_forced"])
    module = _lightning_module()(tf)
    scene = embedded_scenes().load(0)
    batch = prepare_prompts(Collator(tf.data.batch)([(scene, None)]).batch, tf.stage, 0.5, 0.0, 0, 0, 0)
    total = STEPS_TEACHER_FORCED + STEPS_SELF_FORCED
    opt = torch.optim.AdamW(module.parameters(), 3e-3)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: max(0.02, 1.0 - s / total))

    def closed_loop_ade() -> float:
        with torch.no_grad():
            ro = module.model.rollout(batch, 1, temperature=0.0)
        h = batch.agent_pos.shape[2] - 80
        valid = batch.agent_valid[:, :, h:].bool() & ro.valid[:, 0]
        err = (ro.position[:, 0] - batch.agent_pos[:, :, h:]).norm(dim=-1)
        return float((err * valid).sum() / valid.sum())

    before = closed_loop_ade()
    for step in range(total):
        if step == STEPS_TEACHER_FORCED:
            module.config = sf
        loss = module.teacher_forced_losses(batch).total
        loss.backward()
        torch.nn.utils.clip_grad_norm_(module.parameters(), 1.0)
        opt.step()
        opt.zero_grad()
        sched.step()
    after = closed_loop_ade()
    assert before > 2.0 and after < 0.3, (before, after)
