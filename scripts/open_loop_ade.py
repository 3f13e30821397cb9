"""Open-loop against closed-loop ADE of a model, beside constant velocity (docs/MODEL_CARD.md).

Usage: python scripts/open_loop_ade.py MODEL.safetensors DATASET [N_SCENES]

For the first N scenes of DATASET (any source `prosim` reads), without prompts, over the 8 s future of the
agents the training batches hold (up to 16 per scene, 256 map segments), pooled over every agent-step whose
log is valid (metres, scene frame):

* ``open``: the model's first 80-step plan from the logged history, executed without re-planning;
* ``closed``: the model's closed-loop rollout (re-planning every 1 s from its own states), temperature 0;
* ``cv_logged`` / ``cv_fdN``: constant velocity with the logged velocity at the current step, or with the
  mean velocity over the last N position steps (the model's ``prior_velocity_steps``; the logged velocity
  where the agent was not valid N steps ago).

A model whose ``open`` is below constant velocity but whose ``closed`` is above it loses to compounding
error (closed-loop training helps); one whose ``open`` is above it underfits.
"""

from __future__ import annotations

import dataclasses
import sys

import torch

from prosim.batch import BatchConfig
from prosim.io.registry import open_source
from prosim.model import ProSimModel
from prosim.model.policy import select_mode
from prosim.train.data import Collator
from prosim.train.module import teacher_forced_windows


def main(model_path: str, data: str, n_scenes: int) -> dict[str, float]:
    torch.set_num_threads(1)
    model = ProSimModel.load(model_path).eval()
    source = open_source(data)
    collate = Collator(BatchConfig(max_agents=16, max_segments=256))
    sums: dict[str, list[float]] = {}
    h, t_future, dt = model.config.history_steps, model.config.future_steps, model.config.dt
    t = torch.arange(1, t_future + 1) * dt

    def add(name: str, pred: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor) -> None:
        err = (pred - gt).norm(dim=-1)
        acc = sums.setdefault(name, [0.0, 0.0])
        acc[0] += float((err * valid).sum())
        acc[1] += float(valid.sum())

    for i in range(min(n_scenes, len(source))):
        b = collate([(source.load(i), None)]).batch
        b = dataclasses.replace(
            b,
            goal_mask=torch.zeros_like(b.goal_mask),
            sketch_mask=torch.zeros_like(b.sketch_mask),
            action_mask=torch.zeros_like(b.action_mask),
            text=[None] * len(b.text),
        )
        with torch.no_grad():
            ctx, state, target = teacher_forced_windows(model, b, h)
            out = model.policy_step(ctx, state)
            mean = out.mean
            if out.mode_logits is not None:  # the most likely mode
                mean = select_mode(mean, out.mode_logits.argmax(-1))
            valid = target["valid"][0, :, :t_future].float()
            plan = torch.cumsum(mean, -2)[0, :, :t_future, :2]
            add("open", plan, target["xy"][0, :, :t_future], valid)
            gt = b.agent_pos[0, :, h : h + t_future]
            add("closed", model.rollout(b, 1, temperature=0.0).position[0, 0], gt, valid)
        p0, v0 = b.agent_pos[0, :, h - 1], b.agent_vel[0, :, h - 1]
        add("cv_logged", p0[:, None] + v0[:, None] * t[None, :, None], gt, valid)
        n = model.config.prior_velocity_steps
        if n:
            ok = (b.agent_valid[0, :, h - 1].bool() & b.agent_valid[0, :, h - 1 - n].bool())[:, None]
            vn = torch.where(ok, (p0 - b.agent_pos[0, :, h - 1 - n]) / (n * dt), v0)
            add(f"cv_fd{n}", p0[:, None] + vn[:, None] * t[None, :, None], gt, valid)
    return {k: round(s / max(c, 1.0), 3) for k, (s, c) in sums.items()}


if __name__ == "__main__":
    if len(sys.argv) not in (3, 4):
        sys.exit(__doc__.split("\n\n")[1])
    print(main(sys.argv[1], sys.argv[2], int(sys.argv[3]) if len(sys.argv) == 4 else 16))
