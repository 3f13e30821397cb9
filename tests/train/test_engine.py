"""Closed-loop training engine: BPTT, the schedule's prompt handling, loss falling, resume, DDP."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from prosim.synth.embedded import embedded_scenes_dir
from prosim.train.config import PromptSource, Stage, load_train_config
from prosim.train.data import Collator, SceneDataset
from prosim.train.module import lr_factor, prepare_prompts, retime_goals

EMBEDDED = str(embedded_scenes_dir())
TINY_TEXT = "model.text={lm_path: 'builtin:tiny', max_agents: 12}"


@pytest.fixture(scope="module")
def prompted_batch():
    """Two embedded scenes, labelled on the fly (seed 0), collated like training does."""
    cfg = load_train_config("smoke")
    ds = SceneDataset(EMBEDDED, [0, 1], PromptSource.ON_THE_FLY, label_seed=0)
    return Collator(cfg.data.batch)([ds[0], ds[1]])


def test_lr_schedule_warmup_then_cosine() -> None:
    f = [lr_factor(s, 10, 110, 0.01, 0.0) for s in range(111)]
    assert f[0] == pytest.approx(0.01) and f[10] == pytest.approx(1.0)
    assert all(a < b for a, b in zip(f[:10], f[1:11]))
    assert all(a >= b for a, b in zip(f[10:], f[11:]))
    assert f[60] == pytest.approx(0.5) and f[110] == pytest.approx(0.0, abs=1e-12)


def test_prepare_prompts_per_stage(prompted_batch) -> None:
    b = prompted_batch.batch
    assert b.goal_mask.sum() > 10 and b.text[0]
    s1 = prepare_prompts(b, Stage.STAGE1, 0.5, 1.0, 0, seed=0, step=0)
    assert not s1.goal_mask.any() and not s1.sketch_mask.any() and not s1.action_mask.any()
    assert all(t is None for t in s1.text)
    lm = prepare_prompts(b, Stage.LM_PRETRAIN, 0.5, 1.0, 2, seed=0, step=0)
    assert not lm.goal_mask.any() and all(t and t.count("\n") <= 1 for t in lm.text)
    kept = []
    for step in range(20):
        s2 = prepare_prompts(b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=step)
        assert (s2.goal_mask <= b.goal_mask).all()
        kept.append(s2.goal_mask.sum().item() / b.goal_mask.sum().item())
    assert 0.35 < sum(kept) / len(kept) < 0.65
    again = prepare_prompts(b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=3)
    ref = prepare_prompts(b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=3)
    assert torch.equal(again.goal_mask, ref.goal_mask) and again.text == ref.text


def test_prepare_prompts_masks_interaction_prompts_like_the_others(prompted_batch) -> None:
    import dataclasses

    b = prompted_batch.batch
    inter = torch.ones(b.goal_mask.shape[0], 40, dtype=torch.bool)
    b = dataclasses.replace(
        b,
        interaction=torch.zeros(inter.shape, dtype=torch.long),
        interaction_slots=torch.zeros(*inter.shape, 2, dtype=torch.long),
        interaction_time=torch.zeros(*inter.shape, 2),
        interaction_mask=inter,
    )
    assert not prepare_prompts(b, Stage.STAGE1, 0.5, 1.0, 0, seed=0, step=0).interaction_mask.any()
    assert not prepare_prompts(b, Stage.LM_PRETRAIN, 0.5, 1.0, 2, seed=0, step=0).interaction_mask.any()
    s2 = prepare_prompts(b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=1)
    assert 0.2 < s2.interaction_mask.float().mean() < 0.8
    assert torch.equal(
        s2.interaction_mask, prepare_prompts(b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=1).interaction_mask
    )
    # the other prompts' masks do not depend on whether interactions are present
    plain = prepare_prompts(prompted_batch.batch, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=1)
    assert torch.equal(plain.goal_mask, s2.goal_mask) and torch.equal(plain.action_mask, s2.action_mask)


def test_short_closed_loop_run_loss_falls_with_bptt(prompted_batch) -> None:
    """BPTT through the full 8 x 10-step rollout on two scenes: the imitation loss falls (40 Adam steps);
    the encoder gets gradients through the re-plans."""
    from prosim.train.module import ProSimLightningModule

    cfg = load_train_config("smoke", ["stage=stage1"])
    torch.manual_seed(0)
    module = ProSimLightningModule(cfg)
    batch = prepare_prompts(prompted_batch.batch, Stage.STAGE1, 0.5, 1.0, 0, 0, 0)
    ro = module.model.rollout(batch, 1, temperature=0.0)
    assert len(ro.outputs) == 8 and ro.position.shape[3] == 80
    opt = torch.optim.Adam(module.parameters(), lr=3e-3)
    losses, totals = [], []
    for i in range(40):
        terms = module.rollout_losses(prompted_batch, batch)
        opt.zero_grad()
        terms.imitation.backward()
        if i == 0:
            enc = [p.grad for p in module.model.encoder.parameters() if p.grad is not None]
            assert enc and any(g.abs().sum() > 0 for g in enc)
        opt.step()
        losses.append(terms.imitation.item())
        totals.append(terms.total.item())
    assert all(math.isfinite(x) for x in losses + totals)
    first, last = sum(losses[:5]) / 5, sum(losses[-5:]) / 5
    assert last < 0.85 * first, losses


def test_lm_pretraining_trains_only_lora_adaptors_and_goal_head(prompted_batch) -> None:
    from prosim.train.module import ProSimLightningModule

    cfg = load_train_config("smoke", ["stage=lm_pretrain", TINY_TEXT])
    module = ProSimLightningModule(cfg)
    trainable = {n for n, p in module.named_parameters() if p.requires_grad}
    assert trainable and all("lora_" in n or "adaptor_" in n or n.startswith("goal_head.") for n in trainable)
    assert any(n.startswith("goal_head.") for n in trainable) and any("lora_" in n for n in trainable)
    b = prepare_prompts(prompted_batch.batch, Stage.LM_PRETRAIN, 0.5, 1.0, 2, 0, 0)
    loss = module.goal_loss(b, prompted_batch.batch.goal, prompted_batch.batch.goal_mask)
    loss.backward()
    assert loss.item() > 0
    grads = {n for n, p in module.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0}
    assert grads and grads <= trainable and any("adaptor_in" in n for n in grads)


def test_stage2_step_with_all_prompt_types(prompted_batch) -> None:
    from prosim.train.module import ProSimLightningModule

    cfg = load_train_config("smoke", ["stage=stage2", TINY_TEXT])
    module = ProSimLightningModule(cfg)
    b = prepare_prompts(prompted_batch.batch, Stage.STAGE2, 0.0, 1.0, 2, 0, 0)
    assert b.goal_mask.any() and b.sketch_mask.any() and b.action_mask.any() and any(b.text)
    terms = module.rollout_losses(prompted_batch, b)
    terms.total.backward()
    text = module.model.generator.text
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in text.adaptor_out.parameters())


def _smoke(tmp_path: Path, *extra: str):
    return load_train_config(
        "smoke", [f"data.cache={EMBEDDED}", f"trainer.out_dir={tmp_path / 'run'}", "data.holdout=2", *extra]
    )


@pytest.mark.slow
def test_resume_continues_schedule_at_same_step(tmp_path: Path) -> None:
    from prosim.train.run import last_checkpoint, load_checkpoint_state, train

    cfg = _smoke(tmp_path, "trainer.max_steps=4", "trainer.checkpoint_every_n_steps=2")
    first = train(cfg, max_steps=2)  # interrupted after step 2 (checkpointed)
    assert first.global_step == 2 and first.start_step == 0
    ck = load_checkpoint_state(last_checkpoint(cfg.trainer.out_dir))  # torch.load(weights_only=True)
    assert ck["global_step"] == 2
    second = train(cfg)  # rerun the same command: resumes
    assert second.resumed_from is not None and second.start_step == 2 and second.global_step == 4
    ck = load_checkpoint_state(last_checkpoint(cfg.trainer.out_dir))
    assert ck["global_step"] == 4
    o = cfg.optim
    expected = o.lr * lr_factor(4, o.warmup_steps, 4, o.warmup_start_factor, o.min_lr_factor)
    assert ck["optimizer_states"][0]["param_groups"][0]["lr"] == pytest.approx(expected)
    assert ck["lr_schedulers"][0]["last_epoch"] == 4
    # the exported model is safetensors + JSON config, and loads
    from prosim.model import ProSimModel

    model = ProSimModel.load(second.model_path)
    assert (
        json.loads((second.out_dir / "model_config.json").read_text())["hidden_dim"]
        == model.config.hidden_dim
    )
    # the CSV and TensorBoard logs exist
    assert len(list((second.out_dir / "csv").glob("version_*/metrics.csv"))) == 2
    assert any((second.out_dir / "tb").rglob("events.*"))


@pytest.mark.slow
@pytest.mark.distributed
def test_ddp_two_cpu_processes_gloo(tmp_path: Path) -> None:
    out = tmp_path / "ddp"
    cmd = [
        sys.executable,
        "-m",
        "prosim",
        "train",
        "--config",
        "smoke",
        f"data.cache={EMBEDDED}",
        f"trainer.out_dir={out}",
        "trainer.devices=2",
        "trainer.strategy=ddp",
        "trainer.process_group_backend=gloo",
        "trainer.accelerator=cpu",
        "trainer.max_steps=2",
        "data.holdout=2",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=400, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["global_step"] == 2
    assert "world_size: 2" in proc.stderr or "Initializing distributed: GLOBAL_RANK: 1" in proc.stderr
    assert (out / "model.safetensors").is_file()


def test_prepare_prompts_keeps_one_type_per_scene_at_single_type_prob(prompted_batch) -> None:
    b = prompted_batch.batch

    def types(s2, i: int) -> set[str]:
        got = {n for n in ("goal", "sketch", "action") if bool(getattr(s2, f"{n}_mask")[i].any())}
        return got | ({"text"} if s2.text[i] else set())

    seen: set[str] = set()
    for step in range(30):
        base = prepare_prompts(b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=step)
        one = prepare_prompts(b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=step, single_type_prob=1.0)
        for i in range(len(b.text)):
            assert types(one, i) <= types(base, i) and len(types(one, i)) <= 1
            seen |= types(one, i)
        # a kept type's masks are those of the ordinary draw (the choice has its own random stream)
        for name in ("goal_mask", "sketch_mask", "action_mask"):
            assert (getattr(one, name) <= getattr(base, name)).all()
    assert seen == {"goal", "sketch", "action", "text"}
    # probability 0 is the ordinary draw
    zero = prepare_prompts(b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=4, single_type_prob=0.0)
    ref = prepare_prompts(b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=4)
    assert torch.equal(zero.goal_mask, ref.goal_mask) and zero.text == ref.text


def test_prepare_prompts_drops_every_prompt_of_a_scene_at_unprompted_prob(prompted_batch) -> None:
    """``unprompted_prob``: each scene keeps all of its ordinary draw or none of it, with about that
    probability; at 0 the draw is the ordinary one."""
    b = prompted_batch.batch
    names = ("goal_mask", "sketch_mask", "action_mask")
    kept = dropped = 0
    for step in range(40):
        base = prepare_prompts(b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=step)
        some = prepare_prompts(b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=step, unprompted_prob=0.5)
        for i in range(len(b.text)):
            none = not any(bool(getattr(some, n)[i].any()) for n in names) and some.text[i] is None
            same = all(torch.equal(getattr(some, n)[i], getattr(base, n)[i]) for n in names)
            assert none or (same and some.text[i] == base.text[i])
            if none and (base.text[i] or any(bool(getattr(base, n)[i].any()) for n in names)):
                dropped += 1
            elif same:
                kept += 1
    assert dropped > 10 and kept > 10
    zero = prepare_prompts(b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=4, unprompted_prob=0.0)
    ref = prepare_prompts(b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=4)
    assert all(torch.equal(getattr(zero, n), getattr(ref, n)) for n in names) and zero.text == ref.text


def test_unprompted_draw_spares_the_scenes_it_is_not_eligible_for(prompted_batch) -> None:
    """``unprompted_eligible``: a scene it does not mark always keeps its ordinary draw; a marked scene is
    dropped exactly when it is without the flags (its draw does not depend on the other scenes)."""
    b = prompted_batch.batch
    n = len(b.text)
    assert n >= 2
    names = ("goal_mask", "sketch_mask", "action_mask")
    eligible = [i % 2 == 0 for i in range(n)]
    dropped_marked = 0
    for step in range(40):
        base = prepare_prompts(b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=step)
        every = prepare_prompts(b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=step, unprompted_prob=0.5)
        some = prepare_prompts(
            b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=step, unprompted_prob=0.5, unprompted_eligible=eligible
        )
        for i in range(n):
            ref = every if eligible[i] else base
            assert all(torch.equal(getattr(some, k)[i], getattr(ref, k)[i]) for k in names)
            assert some.text[i] == ref.text[i]
            if eligible[i] and not any(bool(getattr(some, k)[i].any()) for k in names):
                dropped_marked += 1
    assert dropped_marked > 5
    with pytest.raises(ValueError, match=f"{n + 2} flags"):
        prepare_prompts(
            b,
            Stage.STAGE2,
            0.5,
            1.0,
            0,
            seed=0,
            step=0,
            unprompted_prob=0.5,
            unprompted_eligible=[True] * (n + 2),
        )


def test_collator_records_each_scenes_source_format(prompted_batch) -> None:
    assert len(prompted_batch.source_formats) == prompted_batch.batch.batch_size
    assert all(isinstance(f, str) and f for f in prompted_batch.source_formats)


def test_text_stage_trains_only_the_text_module_on_text_alone(prompted_batch) -> None:
    """optim.train_only freezes everything but the named parameters; data.prompt_types keeps text alone;
    the mention-pool text module then gets the whole gradient of a teacher-forced step."""
    from prosim.errors import FormatError
    from prosim.train.module import ProSimLightningModule

    text_cfg = "model.text={lm_path: 'builtin:tiny', fusion: mention_pool}"
    overrides = [
        "stage=stage2",
        "trainer.rollout=teacher_forced",
        text_cfg,
        "optim.train_only=[generator.text.]",
    ]
    cfg = load_train_config("smoke", [*overrides, "data.prompt_types=[text]", "data.prompt_mask_ratio=0"])
    module = ProSimLightningModule(cfg)
    trainable = {n for n, p in module.model.named_parameters() if p.requires_grad}
    assert trainable and all(n.startswith("generator.text.") for n in trainable)
    b = module._prompted(prompted_batch)
    assert not b.goal_mask.any() and not b.sketch_mask.any() and not b.action_mask.any()
    assert any(b.text)
    module.teacher_forced_losses(b).total.backward()
    grads = {n for n, p in module.model.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0}
    assert grads and grads <= trainable and any("mention_proj" in n for n in grads)
    # a batch without text reaches no trainable parameter: the step is skipped, not a backward error
    import dataclasses

    from prosim.train.data import TrainBatch

    no_text = dataclasses.replace(prompted_batch, batch=dataclasses.replace(b, text=[None] * len(b.text)))
    assert isinstance(no_text, TrainBatch)
    from types import SimpleNamespace

    module._prompted = lambda tb: tb.batch  # keep the batch as given
    module.log = lambda *args, **kwargs: None  # no Trainer attached
    module._trainer = SimpleNamespace(optimizers=[SimpleNamespace(param_groups=[{"lr": 1e-3}])])
    assert module.training_step(no_text, 0) is None
    assert module.training_step(dataclasses.replace(prompted_batch, batch=b), 0).requires_grad
    with pytest.raises(FormatError, match="matches no trainable parameter"):
        ProSimLightningModule(load_train_config("smoke", [*overrides[:3], "optim.train_only=[text.]"]))
    with pytest.raises(Exception, match="prompt types"):
        load_train_config("smoke", ["data.prompt_types=[words]"])


def test_retimed_goals_are_logged_positions_at_their_times(prompted_batch) -> None:
    """``goal_retime_prob``: a moved goal is the agent's logged position at a valid future step at least
    ``goal_retime_min_s`` ahead, its time that step's; the others keep the labelled goal; the same
    arguments give the same goals; 0 changes nothing; masks are the ordinary draw's."""
    b = prompted_batch.batch
    hist = b.window.history_steps
    dt = float(b.dt[0])
    has = b.goal_mask.bool()
    moved_times: list[float] = []
    for step in range(10):
        g = retime_goals(b, 0.5, 2.0, seed=0, step=step, rank=0)
        assert torch.equal(g, retime_goals(b, 0.5, 2.0, seed=0, step=step, rank=0))
        moved = (g != b.goal).any(-1)
        assert not (moved & ~has).any()  # agents without a goal get none
        for bi, ai in moved.nonzero().tolist():
            j = round(float(g[bi, ai, 2]) / dt) - 1
            assert float(g[bi, ai, 2]) >= 2.0 - 1e-5 and bool(b.agent_valid[bi, ai, hist + j])
            assert torch.allclose(g[bi, ai, :2], b.agent_pos[bi, ai, hist + j].to(g.dtype))
            moved_times.append(float(g[bi, ai, 2]))
    n_goals = int(has.sum())
    assert len(moved_times) > 0.3 * 10 * n_goals  # about half of them, per draw
    assert min(moved_times) < 5.0  # due well before the labelled goals (the horizon)
    assert torch.equal(retime_goals(b, 0.0, 1.0, seed=0, step=3, rank=0), b.goal)
    ref = prepare_prompts(b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=4)
    out = prepare_prompts(b, Stage.STAGE2, 0.5, 1.0, 0, seed=0, step=4, goal_retime_prob=1.0)
    assert torch.equal(out.goal_mask, ref.goal_mask) and torch.equal(out.sketch_mask, ref.sketch_mask)
    assert not torch.equal(out.goal, ref.goal) and torch.equal(ref.goal, b.goal)
