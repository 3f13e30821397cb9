"""The Lightning training module: closed-loop BPTT through the full rollout, the staged schedule.

Per training step (paper Section 4.4 / Appendix A.3):

1. Prompts are prepared for the stage (:func:`prepare_prompts`): stage 1 has none; LM pretraining keeps
   only the text; stage 2 drops each goal / sketch / action prompt of each agent and each scene's text
   with probability ``data.prompt_mask_ratio`` (seeded by ``trainer.seed``, the global step and the rank,
   so a resumed run draws the same masks).
2. ``ProSimModel.rollout``: the Encoder and Generator run once, the Policy every ``replan_every`` steps
   (8 re-plans of 10 steps for the paper's 8 s), and the loss back-propagates through the whole loop.
3. ``L = L_IL + lambda1 L_col + lambda2 L_off`` (:mod:`prosim.train.losses`).

LM pretraining runs no rollout: a :class:`GoalHead` MLP predicts each prompted agent's goal (its frame,
in units of 10 m) from its policy token (MSE), and only the LM's LoRA, the text adaptors and that head
train.

Checkpoints hold only tensors and plain Python values (they load with ``torch.load(weights_only=True)``)
and omit the frozen language-model weights (re-read from the LM package when the model is built).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from prosim.errors import FormatError
from prosim.model import ProSimModel
from prosim.model.policy import PolicyState, finite_difference_velocity, select_mode
from prosim.scene import frames
from prosim.scene.types import AgentType
from prosim.train.config import RolloutMode, Stage, TrainConfig, config_dict
from prosim.train.data import TrainBatch
from prosim.train.losses import (
    LossTerms,
    LossWeights,
    WindowLoss,
    action_tag_window_weights,
    collision_loss,
    corner_road_distance,
    imitation_loss,
    offroad_loss,
    stop_gate_loss,
    total_loss,
    window_loss,
)
from prosim.utils.logonce import warn_counted

log = logging.getLogger(__name__)

GOAL_SCALE_M = 10.0


def frozen_lm_key(key: str) -> bool:
    """True for state-dict keys of the frozen base LM (not LoRA, not the adaptors): never checkpointed."""
    return ".text.lm." in f".{key}" and "lora_" not in key


class GoalHead(nn.Module):
    """MLP: policy token ``[..., D]`` -> goal ``[..., 2]`` (agent frame, units of 10 m)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, dim), nn.ReLU(), nn.Linear(dim, 2))

    def forward(self, pi: torch.Tensor) -> torch.Tensor:
        return self.net(pi)


#: Modules that a later stage may add to a model, or drop from it (a config switch: the text fusion's own
#: projection, the stop gate ``model.stop_gate``, the interaction-prompt encoder and its re-plan encoding
#: ``model.replan_interactions``, the signal input ``model.signal_input``). When none of a module's keys is
#: in the file, it starts from its initialisation; when the model has no such module, the file's weights of
#: it are left out. Both are logged.
FRESH_MODULES = (
    "generator.text.slot_proj.",
    "generator.text.mention_proj.",
    "policy.stop_head.",
    "generator.interactions.",
    "policy.replan_interactions.",
    "policy.signal_kv",
)


def load_model_weights(model: ProSimModel, path: str) -> None:
    """Load exported weights (safetensors, see :func:`prosim.train.export.export_model`) into ``model``.

    Frozen LM weights may be absent from the file (they come from the LM package), and so may the whole
    text module when the file has none (stage-1 weights loaded into a text-enabled model: the text
    module starts fresh), and any module of :data:`FRESH_MODULES` the file has no key of (it starts from
    its initialisation; logged), and the file's weights of a module of :data:`FRESH_MODULES` the model does
    not have are left out (logged); any other missing or unexpected key raises :class:`FormatError`.
    """
    from safetensors.torch import load_file

    try:
        tensors = load_file(path)
    except Exception as err:  # safetensors raises its own error types
        raise FormatError(f"cannot read safetensors weights: {err}", path=path) from None
    missing, unexpected = model.load_state_dict(tensors, strict=False)
    fresh_text = not any(k.startswith("generator.text.") for k in tensors)  # e.g. stage-1 weights
    new_modules = [m for m in FRESH_MODULES if not any(k.startswith(m) for k in tensors)]
    fresh = [k for k in missing if k.startswith(tuple(new_modules))]
    if fresh:
        log.info(
            "%s has no weights of %s; they start from their initialisation",
            path,
            sorted({m.rstrip(".") for m in new_modules if any(k.startswith(m) for k in fresh)}),
        )
    own = model.state_dict().keys()
    dropped = sorted({m.rstrip(".") for m in FRESH_MODULES for k in unexpected if k.startswith(m)})
    dropped = [m for m in dropped if not any(k.startswith(m + ".") for k in own)]
    if dropped:
        log.info("%s has weights of %s, which this model does not have; they are left out", path, dropped)
        unexpected = [k for k in unexpected if not k.startswith(tuple(m + "." for m in dropped))]
    missing = [
        k
        for k in missing
        if not frozen_lm_key(k) and not (fresh_text and k.startswith("generator.text.")) and k not in fresh
    ]
    if missing or unexpected:
        raise FormatError(
            f"weights do not match the model config: missing {missing[:3]}, unexpected {unexpected[:3]}",
            path=path,
        )


def prepare_prompts(
    batch: Any,
    stage: Stage,
    ratio: float,
    text_prob: float,
    text_sentences: int,
    seed: int,
    step: int,
    rank: int = 0,
    single_type_prob: float = 0.0,
    prompt_types: tuple[str, ...] = (),
    unprompted_prob: float = 0.0,
    unprompted_eligible: Sequence[bool] | None = None,
    goal_retime_prob: float = 0.0,
    goal_retime_min_s: float = 1.0,
) -> Any:
    """A copy of ``batch`` with the stage's prompts.

    Stage 1: every prompt mask False, no text. LM pretraining: text only (kept for every scene, a random
    subset of ``text_sentences`` sentences). Stage 2: each goal / sketch / action of each agent, each
    interaction prompt and each scene's text dropped with probability ``ratio``; text kept with probability
    ``text_prob`` first. Then, with probability ``single_type_prob`` per scene, only one prompt type of the
    scene is kept (drawn uniformly among goal, sketch, action, text and, when the batch has interaction
    prompts, interaction), as the per-type evaluation conditions prompt a model.
    Then, with probability ``unprompted_prob`` per scene, every prompt of the scene is dropped
    (only of the scenes ``unprompted_eligible`` marks, when given: one flag per batch row).
    ``prompt_types`` (stage 2; empty = all): only these types are kept (``goal``, ``sketch``, ``action``,
    ``text``, ``interaction``), the others dropped.
    Stage 2, before the masking: with probability ``goal_retime_prob`` per agent with a goal, the goal is
    moved to the logged position at a random valid future step at least ``goal_retime_min_s`` ahead (see
    :func:`retime_goals`).
    Deterministic in ``(seed, step, rank)``; ``single_type_prob = 0``, ``unprompted_prob = 0`` and
    ``goal_retime_prob = 0`` draw nothing more.
    """
    import dataclasses

    g = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(step) * 97 + int(rank))
    rng = np.random.default_rng([int(seed), int(step), int(rank)])
    upd: dict[str, Any] = {}
    inter = getattr(batch, "interaction_mask", None)
    if stage is Stage.STAGE1 or stage is Stage.LM_PRETRAIN:
        upd["goal_mask"] = torch.zeros_like(batch.goal_mask)
        upd["sketch_mask"] = torch.zeros_like(batch.sketch_mask)
        upd["action_mask"] = torch.zeros_like(batch.action_mask)
        if inter is not None:
            upd["interaction_mask"] = torch.zeros_like(inter)
    if stage is Stage.STAGE1:
        upd["text"] = [None] * len(batch.text)
        return dataclasses.replace(batch, **upd)
    texts = []
    for t in batch.text:
        if stage is Stage.STAGE2 and (rng.random() >= text_prob or rng.random() < ratio):
            texts.append(None)
            continue
        texts.append(_subsample(t, text_sentences, rng))
    upd["text"] = texts
    if stage is Stage.STAGE2:
        dev = batch.goal_mask.device

        def keep(shape: torch.Size) -> torch.Tensor:
            return (torch.rand(shape, generator=g) >= ratio).to(dev)

        ba = batch.goal_mask.shape
        if goal_retime_prob > 0:
            upd["goal"] = retime_goals(batch, goal_retime_prob, goal_retime_min_s, seed, step, rank)
        upd["goal_mask"] = batch.goal_mask & keep(ba)
        upd["sketch_mask"] = batch.sketch_mask & keep(ba).unsqueeze(-1)
        upd["action_mask"] = batch.action_mask & keep(batch.action_mask.shape)
        if inter is not None:  # drawn after the others, so their masks do not depend on it
            upd["interaction_mask"] = inter & keep(inter.shape)
        if single_type_prob > 0:
            _keep_one_type(upd, inter is not None, single_type_prob, seed, step, rank)
        if unprompted_prob > 0:
            _drop_all(upd, unprompted_prob, seed, step, rank, unprompted_eligible)
        if prompt_types:
            for name in ("goal", "sketch", "action", "interaction"):
                if name not in prompt_types and f"{name}_mask" in upd:
                    upd[f"{name}_mask"] = torch.zeros_like(upd[f"{name}_mask"])
            if "text" not in prompt_types:
                upd["text"] = [None] * len(upd["text"])
    return dataclasses.replace(batch, **upd)


def retime_goals(batch: Any, prob: float, min_s: float, seed: int, step: int, rank: int) -> torch.Tensor:
    """The goals ``[B, A, 3]`` (x m, y m, t s; scene frame) of ``batch`` with, per agent that has a goal and
    with probability ``prob``, the goal moved to the agent's logged position at a future step drawn
    uniformly among its valid ones at least ``min_s`` seconds ahead (``t`` = that step's time).

    Labelled goals are the last valid future position, nearly always at the horizon, so a model trained on
    them alone never sees a goal due earlier, the goals a user sets in the editor or a trigger gives
    mid-rollout; after such a goal's time it then drives off-distribution. Its own random stream, so the
    other draws of :func:`prepare_prompts` do not depend on it. Agents without an eligible step keep theirs.
    """
    rng = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(step) * 97 + int(rank) + 7_919)
    hist = batch.window.history_steps
    fut_valid = batch.agent_valid[:, :, hist:].bool()  # [B, A, F]; future step j is (j + 1) * dt ahead
    f = fut_valid.shape[-1]
    dt = batch.dt.view(-1, 1, 1).to(batch.goal.dtype)  # [B, 1, 1]
    ahead = (torch.arange(f, device=fut_valid.device, dtype=batch.goal.dtype) + 1).view(1, 1, f) * dt
    eligible = fut_valid & (ahead >= min_s - 1e-6)
    draw = torch.rand(fut_valid.shape, generator=rng).to(fut_valid.device).masked_fill(~eligible, -1.0)
    j = draw.argmax(-1)  # uniform among the eligible steps
    chosen = (torch.rand(batch.goal_mask.shape, generator=rng).to(j.device) < prob) & batch.goal_mask.bool()
    chosen &= eligible.any(-1)
    xy = batch.agent_pos[:, :, hist:].gather(2, j[..., None, None].expand(*j.shape, 1, 2)).squeeze(2)
    t = (j + 1).to(batch.goal.dtype) * dt.squeeze(-1)
    new = torch.cat([xy.to(batch.goal.dtype), t.unsqueeze(-1)], -1)
    return torch.where(chosen.unsqueeze(-1), new, batch.goal)


def _keep_one_type(
    upd: dict[str, Any], has_interactions: bool, prob: float, seed: int, step: int, rank: int
) -> None:
    """In place on :func:`prepare_prompts`' stage-2 masks: each scene, with probability ``prob``, keeps only
    one prompt type (its own random stream, so the other draws are those of ``single_type_prob = 0``)."""
    rng = np.random.default_rng([int(seed), int(step), int(rank), 1])
    types = ["goal_mask", "sketch_mask", "action_mask", "text"] + (
        ["interaction_mask"] if has_interactions else []
    )
    drop: dict[str, list[int]] = {name: [] for name in types}  # the scenes each type is dropped from
    for b in range(len(upd["text"])):
        if rng.random() < prob:
            chosen = types[int(rng.integers(len(types)))]
            for name in types:
                if name != chosen:
                    drop[name].append(b)
    for name, scenes in drop.items():
        _drop_from_scenes(upd, name, scenes)


def _drop_from_scenes(upd: dict[str, Any], name: str, scenes: list[int]) -> None:
    """In place: prompt type ``name`` (a mask of ``upd``, or ``"text"``) dropped from the batch rows ``scenes``."""
    if name == "text":
        upd["text"] = [None if i in scenes else t for i, t in enumerate(upd["text"])]
    elif scenes and name in upd:
        upd[name] = upd[name].clone()
        upd[name][scenes] = False


def _drop_all(
    upd: dict[str, Any],
    prob: float,
    seed: int,
    step: int,
    rank: int,
    eligible: Sequence[bool] | None = None,
) -> None:
    """In place on :func:`prepare_prompts`' stage-2 masks: each scene (of those ``eligible`` marks, when
    given), with probability ``prob``, keeps no prompt (its own random stream, so the other draws are those
    of ``unprompted_prob = 0``; every scene draws, so an eligible scene's draw does not depend on the others')."""
    n = len(upd["text"])
    if eligible is not None and len(eligible) != n:
        raise ValueError(f"unprompted_eligible has {len(eligible)} flags for a batch of {n} scenes")
    rng = np.random.default_rng([int(seed), int(step), int(rank), 2])
    draws = rng.random(n)
    scenes = [b for b in range(n) if draws[b] < prob and (eligible is None or eligible[b])]
    for name in ("goal_mask", "sketch_mask", "action_mask", "interaction_mask", "text"):
        _drop_from_scenes(upd, name, scenes)


def _subsample(text: str | None, k: int, rng: np.random.Generator) -> str | None:
    if not text:
        return None
    lines = [s for s in text.split("\n") if s.strip()]
    if k and len(lines) > k:
        pick = np.sort(rng.choice(len(lines), size=k, replace=False))
        lines = [lines[i] for i in pick]
    return "\n".join(lines) or None


def teacher_forced_windows(
    model: ProSimModel,
    batch: Any,
    history_steps: int,
    start_from: Any | None = None,
    max_drift: float = float("inf"),
) -> tuple[Any, PolicyState, dict[str, torch.Tensor]]:
    """The rollout context and policy states of every re-plan window of ``batch``, batched as rows.

    Window ``j`` (``0 <= j < T / k``) starts after ``j * k`` future steps: its state is the history of the
    W steps up to that step, its target the next H logged steps (H = ``ModelConfig.horizon``; steps past
    the end of the log are invalid). Rows are ``b * J + j``. The history is the log's, or, with
    ``start_from`` (a detached :class:`prosim.model.prosim.ModelRollout` of the same batch, M = 1), the
    model's own closed-loop states after the current step: each window then learns to steer from where
    the model actually drove back to the log (closed-loop supervision without back-propagation through
    the loop, as in CAT-K). A window whose start is more than ``max_drift`` metres from the logged position
    at that step is left out (its target is no longer a plausible continuation).

    Returns:
        ``(ctx, state, target)``: ``target`` holds ``xy [B*J, A, H, 2]`` and ``heading [B*J, A, H]`` in the
        frame of each window's start pose, ``valid [B*J, A, k]`` (log valid at the step and at the window
        start, agent driven), ``log_motion [B*J, A]`` (metres: the farthest the *logged* agent gets over the
        window's k executed steps from its logged position at the step before, the stop gate's target) and
        ``log_motion_valid [B*J, A]`` (the log valid over those steps and the window start kept) and
        ``window_start_s [J]`` (seconds after the current step at which window ``j`` starts; its target
        covers the next H steps).
    """
    cfg = model.config
    k, w, t_future, horizon = cfg.replan_every, cfg.history_steps, cfg.future_steps, cfg.horizon
    n_win = t_future // k
    if history_steps < w:
        raise FormatError(
            f"teacher forcing needs {w} history steps, the batch has {history_steps}",
            field="batch.history_steps",
        )
    ctx = model.prepare(batch, n_win, temperature=0.0)
    dev = batch.agent_pos.device
    starts = history_steps + k * torch.arange(n_win, device=dev)  # first future step
    hist_idx = starts[:, None] - w + torch.arange(w, device=dev)[None]  # [J, W]
    last = batch.agent_pos.shape[2] - 1
    fut_raw = starts[:, None] + torch.arange(horizon, device=dev)[None]  # [J, H]
    fut_idx = fut_raw.clamp_max(last)
    b, a = batch.agent_mask.shape

    def rows(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:  # [B, A, T, ...] -> [B*J, A, n, ...]
        g = x[:, :, idx]  # [B, A, J, n, ...]
        return g.transpose(1, 2).reshape(b * n_win, a, *g.shape[3:])

    # velocities as the closed loop sees them: logged up to the current step, then finite differences
    # of the positions (ProSimModel.rollout and the Simulator difference the simulated positions)
    h = history_steps
    pos_all, head_all, valid_all = batch.agent_pos, batch.agent_heading, batch.agent_valid.bool()
    if start_from is not None:
        t = start_from.position.shape[3]
        pos_all = torch.cat(
            [pos_all[:, :, :h], start_from.position[:, 0].detach(), pos_all[:, :, h + t :]], 2
        )
        head_all = torch.cat(
            [head_all[:, :, :h], start_from.heading[:, 0].detach(), head_all[:, :, h + t :]], 2
        )
        valid_all = torch.cat(
            [valid_all[:, :, :h], start_from.valid[:, 0].bool(), valid_all[:, :, h + t :]], 2
        )
    fd = finite_difference_velocity(pos_all, cfg.dt)
    vel_all = torch.cat([batch.agent_vel[:, :, :h], fd[:, :, h:]], 2)
    pos, head = rows(pos_all, hist_idx), rows(head_all, hist_idx)
    vel, valid = rows(vel_all, hist_idx), rows(valid_all, hist_idx)
    step = (k * torch.arange(n_win, device=dev)).repeat(b)
    state = PolicyState(pos, head, valid, vel, step)
    gt_xy, gt_head = rows(batch.agent_pos, fut_idx), rows(batch.agent_heading, fut_idx)
    gt_valid = rows(batch.agent_valid.bool(), fut_idx) & (fut_raw <= last).repeat(b, 1)[:, None, :]
    p0, h0 = pos[:, :, -1], head[:, :, -1]
    start_ok = valid[:, :, -1] & ctx.controlled
    if start_from is not None:
        logged = rows(batch.agent_pos, hist_idx[:, -1:])[:, :, 0]
        logged_ok = rows(batch.agent_valid.bool(), hist_idx[:, -1:])[:, :, 0]
        start_ok = start_ok & ~(logged_ok & ((p0 - logged).norm(dim=-1) > max_drift))
    # the log's own motion over the executed steps of each window, from its position just before the start
    still_idx = starts[:, None] - 1 + torch.arange(k + 1, device=dev)[None]  # [J, k + 1], in the log
    still_xy = rows(batch.agent_pos, still_idx.clamp_max(last))
    still_in = (still_idx <= last).all(-1).repeat(b)[:, None]  # [B*J, 1]: the window inside the log
    still_ok = rows(batch.agent_valid.bool(), still_idx.clamp_max(last)).all(-1) & still_in
    still_move = (still_xy - still_xy[:, :, :1]).norm(dim=-1).amax(-1)  # [B*J, A] metres
    target = {
        "xy": frames.to_local(gt_xy, p0.unsqueeze(-2), h0.unsqueeze(-1)),
        "heading": frames.wrap(gt_head - h0.unsqueeze(-1)),
        "valid": gt_valid & start_ok.unsqueeze(-1),
        "log_motion": still_move,
        "log_motion_valid": still_ok & start_ok,
        "window_start_s": (starts - history_steps).to(torch.float32) * cfg.dt,
    }
    return ctx, state, target


def lr_factor(step: int, warmup: int, total: int, start: float, floor: float) -> float:
    """Linear warm-up from ``start`` to 1 over ``warmup`` steps, then cosine to ``floor`` at ``total``."""
    if warmup > 0 and step < warmup:
        return start + (1.0 - start) * step / warmup
    span = max(1, total - warmup)
    progress = min(1.0, (step - warmup) / span)
    return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))


def _lightning_module() -> type:
    import lightning.pytorch as pl

    class ProSimLightningModule(pl.LightningModule):
        """ProSim closed-loop training (see the module docstring). ``config``: a :class:`TrainConfig`."""

        def __init__(self, config: TrainConfig) -> None:
            super().__init__()
            self.config = config
            self.save_hyperparameters({"config": config_dict(config)})
            self.model = ProSimModel(config.model_config())
            self.strict_loading = False  # frozen LM weights are not in checkpoints
            self.weights = LossWeights(
                config.loss.collision,
                config.loss.offroad,
                config.loss.huber_delta,
                config.loss.collision_cutoff,
            )
            self.goal_head: GoalHead | None = None
            if config.trainer.init_from:
                load_model_weights(self.model, config.trainer.init_from)
            if config.stage is Stage.LM_PRETRAIN:
                if self.model.generator.text is None:
                    raise FormatError(
                        "LM pretraining needs a model with a text module (set model.text)", field="model.text"
                    )
                self.goal_head = GoalHead(self.model.config.hidden_dim)
                text_params = list(self.model.generator.text.trainable_parameters())  # LoRA + adaptors
                for p in self.model.parameters():
                    p.requires_grad_(False)
                for p in text_params:
                    p.requires_grad_(True)
            if config.optim.train_only:
                prefixes = tuple(config.optim.train_only)
                names = [n for n, p in self.model.named_parameters() if p.requires_grad]
                if not any(n.startswith(prefixes) for n in names):
                    raise FormatError(
                        f"optim.train_only {list(prefixes)} matches no trainable parameter of the model "
                        f"(names look like {names[:2]})",
                        field="optim.train_only",
                    )
                for n, p in self.model.named_parameters():
                    if not n.startswith(prefixes):
                        p.requires_grad_(False)

        # ------------------------------------------------------------------ steps
        def _prompted(self, tb: TrainBatch) -> Any:
            c = self.config
            formats = c.data.unprompted_formats
            eligible = None
            if formats and c.data.unprompted_prob > 0:
                if len(tb.source_formats) != tb.batch.batch_size:
                    raise FormatError(
                        "data.unprompted_formats needs each training scene's source format, and this batch "
                        "does not carry them",
                        field="data.unprompted_formats",
                    )
                eligible = [f in formats for f in tb.source_formats]
            return prepare_prompts(
                tb.batch,
                c.stage,
                c.data.prompt_mask_ratio,
                c.data.text_prob,
                c.data.text_sentences,
                c.trainer.seed,
                int(self.global_step),
                int(self.global_rank),
                c.data.single_type_prob,
                tuple(c.data.prompt_types),
                c.data.unprompted_prob,
                eligible,
                c.data.goal_retime_prob,
                c.data.goal_retime_min_s,
            )

        def rollout_losses(self, tb: TrainBatch, batch: Any) -> LossTerms:
            """Closed-loop rollout of ``batch`` and the three losses against its log."""
            cfg = self.model.config
            ro = self.model.rollout(batch, 1, temperature=self.config.trainer.train_temperature)
            batch.window.check_against(cfg.window, "the training batch", "the model", future=True)
            hist = batch.window.history_steps
            pos, head, valid = ro.position[:, 0], ro.heading[:, 0], ro.valid[:, 0]
            gt = batch.agent_pos[:, :, hist : hist + cfg.future_steps]
            gt_valid = batch.agent_valid[:, :, hist : hist + cfg.future_steps].bool()
            il = imitation_loss(pos, gt, valid & gt_valid, self.config.loss.huber_delta)
            col = collision_loss(pos, head, batch.agent_size, valid, self.config.loss.collision_cutoff)
            off_mask = valid & self._offroad_agents(batch, tb.edges, hist).unsqueeze(-1)
            k = max(1, self.config.loss.offroad_stride)
            off = offroad_loss(
                pos[:, :, k - 1 :: k],
                head[:, :, k - 1 :: k],
                batch.agent_size,
                off_mask[:, :, k - 1 :: k],
                tb.edges,
            )
            return total_loss(il, col, off, self.weights)

        def _offroad_agents(self, batch: Any, edges: list[Any], hist: int) -> torch.Tensor:
            """``[B, A]`` agents the offroad loss applies to: vehicles only and / or agents whose logged box is
            on the road at the current step, as ``loss.offroad_vehicles_only`` / ``offroad_gt_onroad_only``."""
            keep = batch.agent_mask.bool()
            if self.config.loss.offroad_vehicles_only:
                keep = keep & (batch.agent_type == int(AgentType.VEHICLE))
            if self.config.loss.offroad_gt_onroad_only:
                keep = keep & gt_onroad(batch, edges, hist - 1)
            return keep

        def teacher_forced_losses(self, batch: Any, edges: list[Any] | None = None) -> WindowLoss:
            """Every re-plan window of ``batch`` from its logged history (:func:`teacher_forced_windows`).
            ``edges``: the scenes' road edges (``TrainBatch.edges``), for ``loss.window_offroad``."""
            cfg = self.model.config
            hist = batch.agent_pos.shape[2] - cfg.future_steps
            start_from = None
            if self.config.trainer.rollout is RolloutMode.SELF_FORCED:
                g = torch.Generator(device=batch.agent_pos.device).manual_seed(
                    int(self.config.trainer.seed) * 1_000_003 + int(self.global_step)
                )
                with torch.no_grad():
                    start_from = self.model.rollout(
                        batch, 1, generator=g, temperature=self.config.trainer.train_temperature
                    )
            ctx, state, target = teacher_forced_windows(
                self.model, batch, hist, start_from, self.config.loss.self_forced_max_drift
            )
            out = self.model.policy_step(ctx, state)
            c = self.config.loss
            agent_weight = None
            if c.action_tag_weights:
                start_s = target["window_start_s"]
                agent_weight = action_tag_window_weights(
                    batch.action,
                    batch.action_time,
                    batch.action_mask,
                    c.action_tag_weights,
                    start_s,
                    start_s + cfg.horizon * cfg.dt,
                )
            wl = window_loss(
                out.mean,
                out.log_std,
                out.mode_logits,
                target["xy"],
                target["heading"],
                target["valid"],
                c.heading_weight,
                c.mode_weight,
                c.min_scale,
                c.huber_delta,
                c.lateral_weight,
                self.model.config.replan_every,
                c.executed_weight,
                agent_weight,
            )
            if c.window_collision or c.window_offroad:
                wl = self._window_safety(wl, batch, edges, ctx, state, out)
            if c.stop_gate and out.stop_logit is not None:
                import dataclasses

                assert out.stop_eligible is not None
                still = target["log_motion"] < c.stop_radius
                bce = stop_gate_loss(out.stop_logit, still, out.stop_eligible & target["log_motion_valid"])
                wl = dataclasses.replace(wl, total=wl.total + c.stop_gate * bce, stop_bce=bce.detach())
            return wl

        def _window_safety(
            self, wl: WindowLoss, batch: Any, edges: list[Any] | None, ctx: Any, state: PolicyState, out: Any
        ) -> WindowLoss:
            """Adds the collision and offroad losses of every window's executed plan steps to ``wl``."""
            import dataclasses

            cfg, c = self.model.config, self.config.loss
            k = cfg.replan_every
            mean = out.mean[..., :k, :]
            if out.mode_logits is not None:  # the mode the closed loop takes at temperature 0
                mean = select_mode(mean, out.mode_logits.detach().argmax(-1))
            local = torch.cumsum(mean, dim=-2)  # [N, A, k, 3] in each window's start frame
            p0, h0 = state.position[:, :, -1], state.heading[:, :, -1]
            xy = frames.to_global(local[..., :2], p0.unsqueeze(-2), h0.unsqueeze(-1))
            heading = h0.unsqueeze(-1) + local[..., 2]
            n_win = xy.shape[0] // batch.agent_pos.shape[0]
            ok = (state.valid[:, :, -1] & ctx.controlled).unsqueeze(-1).expand(-1, -1, k)
            size = batch.agent_size.repeat_interleave(n_win, 0)
            total, col, off = wl.total, wl.collision, wl.offroad
            if c.window_collision:
                col = collision_loss(xy, heading, size, ok, c.collision_cutoff)
                total = total + c.window_collision * col
            if c.window_offroad and edges is not None:
                hist = batch.agent_pos.shape[2] - cfg.future_steps
                mask = ok & self._offroad_agents(batch, edges, hist).repeat_interleave(n_win, 0)[..., None]
                row_edges = [e for e in edges for _ in range(n_win)]
                off = offroad_loss(xy[:, :, -1:], heading[:, :, -1:], size, mask[:, :, -1:], row_edges)
                total = total + c.window_offroad * off
            return dataclasses.replace(wl, total=total, collision=col.detach(), offroad=off.detach())

        def goal_loss(self, batch: Any, goal: torch.Tensor, goal_mask: torch.Tensor) -> torch.Tensor:
            """LM pretraining: MSE of the goal head's prediction from the policy tokens of ``batch`` (text
            prompts only) against the goal labels ``goal [B, A, 3]`` / ``goal_mask [B, A]``."""
            assert self.goal_head is not None
            tokens = self.model.encode(batch)
            pi = self.model.generate(batch, tokens)
            hist = batch.window.history_steps  # checked against the model's by generate()
            now_pos = batch.agent_pos[:, :, hist - 1]
            now_head = batch.agent_heading[:, :, hist - 1]
            target = frames.to_local(goal[..., :2], now_pos, now_head) / GOAL_SCALE_M
            has_text = torch.tensor([t is not None for t in batch.text], device=pi.device)
            m = (goal_mask.bool() & self.model.controlled_mask(batch) & has_text[:, None]).to(pi.dtype)
            err = ((self.goal_head(pi) - target) ** 2).sum(-1)
            return (err * m).sum() / m.sum().clamp_min(1.0)

        def training_step(self, tb: TrainBatch, batch_idx: int) -> torch.Tensor | None:
            """The step's loss, or None (the step is skipped, counted in the log) when it reaches no trainable
            parameter: with ``optim.train_only: [generator.text.]`` a batch whose scenes kept no text."""
            loss = self._training_loss(tb)
            if loss.requires_grad:
                return loss
            warn_counted(
                log,
                "train.no_trainable_path",
                "%d training steps were skipped: their loss reached no trainable parameter",
                "a training step's loss reaches no trainable parameter (optim.train_only %s and a batch "
                "without those prompts?); the step is skipped",
                list(self.config.optim.train_only),
            )
            return None

        def _training_loss(self, tb: TrainBatch) -> torch.Tensor:
            raw = tb.batch
            batch = self._prompted(tb)
            bs = raw.batch_size
            if self.config.stage is Stage.LM_PRETRAIN:  # targets: the full goal labels of the log
                loss = self.config.loss.goal_head_weight * self.goal_loss(batch, raw.goal, raw.goal_mask)
                self.log("train/goal_mse", loss.detach(), prog_bar=True, batch_size=bs)
                self.log("train/loss", loss.detach(), batch_size=bs)
                return loss
            if self.config.trainer.rollout in (RolloutMode.TEACHER_FORCED, RolloutMode.SELF_FORCED):
                wl = self.teacher_forced_losses(batch, tb.edges)
                self.log("train/loss", wl.total.detach(), prog_bar=True, batch_size=bs)
                self.log("train/position_nll", wl.position_nll.detach(), batch_size=bs)
                self.log("train/heading", wl.heading.detach(), batch_size=bs)
                self.log("train/mode_ce", wl.mode_ce.detach(), batch_size=bs)
                self.log("train/window_ade", wl.ade, prog_bar=True, batch_size=bs)
                if self.config.loss.stop_gate:
                    self.log("train/stop_bce", wl.stop_bce, batch_size=bs)
                if self.config.loss.window_collision or self.config.loss.window_offroad:
                    self.log("train/collision", wl.collision, batch_size=bs)
                    self.log("train/offroad", wl.offroad, batch_size=bs)
                self.log("train/lr", self.trainer.optimizers[0].param_groups[0]["lr"], batch_size=bs)
                return wl.total
            terms = self.rollout_losses(tb, batch)
            self.log("train/loss", terms.total.detach(), prog_bar=True, batch_size=bs)
            self.log("train/imitation", terms.imitation.detach(), prog_bar=True, batch_size=bs)
            self.log("train/collision", terms.collision.detach(), batch_size=bs)
            self.log("train/offroad", terms.offroad.detach(), batch_size=bs)
            self.log("train/lr", self.trainer.optimizers[0].param_groups[0]["lr"], batch_size=bs)
            return terms.total

        def transfer_batch_to_device(self, batch: Any, device: torch.device, dataloader_idx: int) -> Any:
            return (
                batch.to(device)
                if isinstance(batch, TrainBatch)
                else super().transfer_batch_to_device(batch, device, dataloader_idx)
            )

        # ------------------------------------------------------------------ optimiser
        def configure_optimizers(self) -> Any:
            o = self.config.optim
            params = [p for p in self.parameters() if p.requires_grad]
            opt = torch.optim.AdamW(params, lr=o.lr, betas=tuple(o.betas), weight_decay=o.weight_decay)
            total = self.config.trainer.max_steps
            sched = torch.optim.lr_scheduler.LambdaLR(
                opt, lambda s: lr_factor(s, o.warmup_steps, total, o.warmup_start_factor, o.min_lr_factor)
            )
            return {
                "optimizer": opt,
                "lr_scheduler": {"scheduler": sched, "interval": "step", "frequency": 1},
            }

        # ------------------------------------------------------------------ checkpoints
        def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
            sd = checkpoint.get("state_dict", {})
            for k in [k for k in sd if frozen_lm_key(k)]:
                del sd[k]

        def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
            own = set(self.state_dict())
            sd = checkpoint.get("state_dict", {})
            missing = [k for k in own - set(sd) if not frozen_lm_key(k)]
            unexpected = [k for k in set(sd) - own]
            if missing or unexpected:
                raise FormatError(
                    f"checkpoint does not match this run's model: missing {sorted(missing)[:3]}, "
                    f"unexpected {sorted(unexpected)[:3]}",
                    field="state_dict",
                )

    return ProSimLightningModule


@torch.no_grad()
def gt_onroad(batch: Any, edges: list[Any], step: int) -> torch.Tensor:
    """``[B, A]`` bool: the logged box at window step ``step`` has every corner on the road."""
    b, a = batch.agent_mask.shape
    out = torch.zeros(b, a, dtype=torch.bool, device=batch.agent_mask.device)
    for i, seg in enumerate(edges):
        if seg is None or seg.num_segments == 0:
            continue
        ok = batch.agent_valid[i, :, step].bool() & batch.agent_mask[i].bool()
        rows = ok.nonzero().squeeze(-1)
        if rows.numel() == 0:
            continue
        d = corner_road_distance(
            batch.agent_pos[i, rows, step : step + 1],
            batch.agent_heading[i, rows, step : step + 1],
            batch.agent_size[i, rows],
            seg,
        )
        out[i, rows] = (d >= 0).all(-1).all(-1)
    return out


def __getattr__(name: str) -> Any:
    if name == "ProSimLightningModule":
        return _lightning_module()
    raise AttributeError(name)
