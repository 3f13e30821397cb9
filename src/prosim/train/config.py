"""``TrainConfig``: every setting of a ``prosim train`` run, as frozen dataclasses loaded from YAML.

Load with :func:`load_train_config` (``prosim.config.load_config`` underneath): a packaged config name
(``base``, ``stage1``, ``lm_pretrain``, ``stage2``, ``smoke``, ``default_model``, ``womd_multigpu``) or a
YAML path, each a small override on ``base.yaml`` through ``base:``, plus dotted ``key=value``
overrides. Unknown or misspelt keys and wrongly typed values raise :class:`prosim.errors.ConfigError`
naming the key path and the file.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from prosim.batch.config import BatchConfig
from prosim.config import check_ints, check_numbers, is_finite_number, load_config
from prosim.errors import ConfigError
from prosim.model.config import ModelConfig


class Stage(str, Enum):
    """Training stage (paper Section 6.1).

    ``STAGE1``: unconditional closed-loop training (no prompts). ``LM_PRETRAIN``: text prompts only; an
    MLP head predicts each agent's goal from its policy token (MSE) and only the LM's LoRA, the text
    adaptors and that head train. ``STAGE2``: every prompt type, each prompt dropped with probability
    ``data.prompt_mask_ratio``.
    """

    STAGE1 = "stage1"
    LM_PRETRAIN = "lm_pretrain"
    STAGE2 = "stage2"


class RolloutMode(str, Enum):
    """How a training step rolls the Policy out against the log.

    ``CLOSED_LOOP``: the differentiable closed loop (paper Section 4.4): one rollout of all re-plans,
    back-propagating through every one of them, with the imitation, collision and offroad losses.
    ``TEACHER_FORCED``: every re-plan window (8 of 10 steps for 8 s) starts from the *logged* history and
    is predicted independently, all windows batched as rows (no BPTT through the loop). Far more
    supervision per CPU-second; trains the mixture head by winner-takes-all (a Laplace likelihood on the
    best mode's positions, a heading loss, cross-entropy on the mode logits). Closed-loop fine-tuning
    afterwards corrects the covariate shift (as SMART / CAT-K do).
    ``SELF_FORCED``: the same windows and losses, but each window after the first starts from the model's
    own detached closed-loop rollout (at ``trainer.train_temperature``) and is supervised towards the
    logged future: closed-loop fine-tuning at teacher-forcing cost (no BPTT).
    """

    CLOSED_LOOP = "closed_loop"
    TEACHER_FORCED = "teacher_forced"
    SELF_FORCED = "self_forced"


class Precision(str, Enum):
    """Lightning precision: ``32-true`` (CPU default), ``bf16-mixed`` (GPU), ``16-mixed``."""

    FP32 = "32-true"
    BF16_MIXED = "bf16-mixed"
    FP16_MIXED = "16-mixed"


class PromptSource(str, Enum):
    """Where prompts come from: ``labels`` = the files of ``prosim label`` (``data.labels``);
    ``on_the_fly`` = labelled from the ground truth when a scene is loaded (seed ``data.label_seed``)."""

    LABELS = "labels"
    ON_THE_FLY = "on_the_fly"


#: the prompt types of ``data.prompt_types``
PROMPT_TYPES = ("goal", "sketch", "action", "text", "interaction")


@dataclass(frozen=True)
class DataConfig:
    """Data settings.

    Attributes:
        cache: native cache directory (``prosim convert`` / ``prosim synth``), or any source prosim reads.
        labels: ``prosim label`` output directory (needed for prompted stages with ``prompts: labels``).
        prompts: :class:`PromptSource`.
        label_seed: seed of on-the-fly labelling.
        holdout: the last ``holdout`` scenes of ``cache`` are held out (never trained on; evaluation).
        limit: use at most this many training scenes (0 = all).
        batch_size: scenes per batch per process.
        num_workers: DataLoader worker processes (0 = the main process).
        prompt_mask_ratio: probability of dropping each goal / sketch / action prompt of each agent and
            each scene's text (stage 2; paper: 0.5).
        text_prob: probability that a scene of a batch keeps its text (before masking); text makes a step
            much costlier (the LM runs), so on CPUs this can be lowered.
        text_sentences: sentences of a scene's text kept per sample (a random subset; 0 = all).
        single_type_prob: stage 2: probability that a scene keeps only one of its prompt types (uniform
            among goal, sketch, action, text and interaction), after the per-prompt masking. Prompts
            otherwise nearly always come together, and a model then leans on the strongest type (goal)
            and learns little from text alone, the condition in which text is evaluated.
        unprompted_prob: stage 2: probability that a scene keeps none of its prompts (drawn after
            ``single_type_prob``): the unconditional condition, in which every agent drives from the scene
            alone, trained as such.
        unprompted_formats: the source formats (``SceneSource.format``: ``sumo`` for :mod:`prosim.synth`'s
            scenes, ``gpudrive``, ``womd``, ...) whose scenes ``unprompted_prob`` applies to; empty = every
            scene. E.g. ``[sumo]`` trains the unconditional condition on the plentiful synthetic scenes
            only, and every real scene keeps its prompts.
        goal_retime_prob: stage 2: probability that an agent's goal is moved to its logged position at a
            random valid future step (at least ``goal_retime_min_s`` s ahead) instead of the labelled last
            one, so that the model learns goals due before the horizon (editor goals, triggered prompts)
            and what to do after them. ``goal_retime_min_s``: seconds.
        prompt_types: stage 2: the prompt types kept (``goal``, ``sketch``, ``action``, ``text``,
            ``interaction``; empty = all), e.g. ``[text]`` for a stage that trains the text module alone.
        batch: :class:`prosim.batch.BatchConfig` fields (agents, map segments, window).
    """

    cache: str = ""
    labels: str | None = None
    prompts: PromptSource = PromptSource.LABELS
    label_seed: int = 0
    holdout: int = 0
    limit: int = 0
    batch_size: int = 4
    num_workers: int = 0
    prompt_mask_ratio: float = 0.5
    text_prob: float = 1.0
    text_sentences: int = 0
    single_type_prob: float = 0.0
    unprompted_prob: float = 0.0
    unprompted_formats: tuple[str, ...] = ()
    goal_retime_prob: float = 0.0
    goal_retime_min_s: float = 1.0
    prompt_types: tuple[str, ...] = ()
    batch: BatchConfig = field(default_factory=lambda: BatchConfig(max_agents=32, max_segments=512))

    def __post_init__(self) -> None:
        for name in (
            "prompt_mask_ratio",
            "text_prob",
            "single_type_prob",
            "unprompted_prob",
            "goal_retime_prob",
        ):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"expected a probability in [0, 1], got {v!r}", field=f"data.{name}")
        check_ints(self, ("holdout", "limit", "num_workers", "text_sentences"), minimum=0, prefix="data")
        check_numbers(self, non_negative=("goal_retime_min_s",), prefix="data")
        object.__setattr__(self, "prompt_types", tuple(self.prompt_types))
        bad = [t for t in self.prompt_types if t not in PROMPT_TYPES]
        if bad:
            raise ConfigError(
                f"unknown prompt types {bad}; expected some of {list(PROMPT_TYPES)}",
                field="data.prompt_types",
            )
        check_ints(self, ("batch_size",), prefix="data")
        object.__setattr__(self, "unprompted_formats", tuple(self.unprompted_formats))
        if self.unprompted_formats:
            from prosim.io.registry import adapters
            from prosim.scene import SYNTHETIC_FORMAT

            known = sorted({*adapters(), SYNTHETIC_FORMAT})
            bad = [f for f in self.unprompted_formats if f not in known]
            if bad:
                raise ConfigError(
                    f"unknown source formats {bad}; expected some of {known}", field="data.unprompted_formats"
                )


@dataclass(frozen=True)
class LossConfig:
    """Loss weights (paper: lambda1 = 50 collision, lambda2 = 5 offroad) and options.

    Attributes:
        collision, offroad: weights. huber_delta: metres. collision_cutoff: metres (spatial cut-off).
        offroad_vehicles_only: apply the offroad loss to vehicles only (pedestrians and cyclists walk and
            ride outside the road edges).
        offroad_gt_onroad_only: apply it only to agents whose logged box is on the road at the current
            step (parked cars in lots are not pushed onto the road).
        goal_head_weight: weight of the goal-prediction MSE (LM pretraining), goal in units of 10 m.
        offroad_stride: evaluate the offroad loss every ``offroad_stride``-th rollout step (1 = every
            step; larger values cut its cost on CPUs).
        heading_weight: teacher-forced only: weight of the Huber loss on the heading (radians).
        mode_weight: teacher-forced only: weight of the cross-entropy on the mixture head's mode logits.
        min_scale: metres, teacher-forced only: floor of the Laplace scale of the position likelihood.
        self_forced_max_drift: metres, self-forced only: windows starting farther than this from the log
            are left out (a far-drifted start makes the logged future a poor, unstable target).
        window_collision, window_offroad: teacher- / self-forced only: weights of the collision and
            offroad losses of every window's plan (the mean, or the most likely mode): collision over its
            executed ``replan_every`` steps, offroad at the last of them, all agents of a window planned
            from the same state. 0 = off. The closed-loop rollout uses ``collision`` / ``offroad``.
        lateral_weight: teacher- / self-forced only: weight of the lateral component (across the heading at
            the window start) of each window's plan fit; the longitudinal component has weight 1.
        executed_weight: teacher- / self-forced only: weight of the plan fit at the steps the closed loop
            executes before it re-plans (the first ``model.replan_every`` of each window); later steps 1.
        stop_gate: teacher- / self-forced only: weight of the binary cross-entropy of the model's stop gate
            (``model.stop_gate``; required with it), over the windows' agents slower than
            ``model.stop_speed``. stop_radius: metres; its target: the logged agent stays within this of
            its position at the window start over the window's executed steps.
        action_tag_weights: teacher- / self-forced only: action tag name (:data:`prosim.batch.ACTION_TAGS`,
            e.g. ``LeftLaneChange``) -> weight > 0 of the window fit of an agent that is prompted with that
            tag (after the masking) over an interval overlapping the window; an agent with several such tags
            takes the largest, the others weigh 1 (the window loss is the weighted mean). Rare tags (lane
            changes are 1 % of the labelled tags, Stopping 2 %) otherwise hardly move the action encoders.
            Empty = every agent weighs 1.
    """

    collision: float = 50.0
    offroad: float = 5.0
    huber_delta: float = 1.0
    collision_cutoff: float = 1.0
    offroad_vehicles_only: bool = True
    offroad_gt_onroad_only: bool = True
    goal_head_weight: float = 1.0
    offroad_stride: int = 1
    heading_weight: float = 1.0
    mode_weight: float = 1.0
    min_scale: float = 0.05
    self_forced_max_drift: float = 5.0
    window_collision: float = 0.0
    window_offroad: float = 0.0
    stop_gate: float = 0.0
    stop_radius: float = 0.1
    lateral_weight: float = 1.0
    executed_weight: float = 1.0
    action_tag_weights: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from prosim.batch import ACTION_TAGS

        weights = self.action_tag_weights
        if not isinstance(weights, dict):
            raise ConfigError(
                f"expected a mapping of action tag -> weight, got {weights!r}",
                field="loss.action_tag_weights",
            )
        for tag, w in weights.items():
            if tag not in ACTION_TAGS:
                raise ConfigError(
                    f"unknown action tag {tag!r}; expected one of {list(ACTION_TAGS)}",
                    field=f"loss.action_tag_weights.{tag}",
                )
            if not (is_finite_number(w) and w > 0):
                raise ConfigError(
                    f"expected a finite weight > 0, got {w!r}", field=f"loss.action_tag_weights.{tag}"
                )
        object.__setattr__(self, "action_tag_weights", {str(t): float(w) for t, w in weights.items()})
        for name in ("lateral_weight", "executed_weight"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0):
                raise ConfigError(f"expected a weight > 0, got {value!r}", field=f"loss.{name}")
        if not self.stop_gate >= 0:
            raise ConfigError(f"expected a weight >= 0, got {self.stop_gate!r}", field="loss.stop_gate")
        if not self.stop_radius > 0:
            raise ConfigError(f"expected a radius > 0 m, got {self.stop_radius!r}", field="loss.stop_radius")


@dataclass(frozen=True)
class OptimConfig:
    """AdamW with linear warm-up then cosine annealing (paper: lr 1e-3, 2,500 warm-up steps; 1e-4 in
    stage 2).

    Attributes:
        lr: peak learning rate. weight_decay: AdamW decay. warmup_steps: linear warm-up from
        ``warmup_start_factor * lr``. min_lr_factor: the cosine ends at ``min_lr_factor * lr`` after
        ``trainer.max_steps``. betas: AdamW betas. grad_clip: gradient-norm clipping (0 = off).
        train_only: names (prefixes) of the model parameters that train, e.g. ``[generator.text.]``; the
            others are frozen. Empty = all.
    """

    lr: float = 1e-3
    weight_decay: float = 0.01
    warmup_steps: int = 2500
    warmup_start_factor: float = 0.01
    min_lr_factor: float = 0.01
    betas: tuple[float, float] = (0.9, 0.999)
    grad_clip: float = 1.0
    train_only: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "train_only", tuple(self.train_only))


@dataclass(frozen=True)
class TrainerConfig:
    """Lightning trainer settings.

    Attributes:
        max_steps: optimiser steps of this stage (the cosine schedule spans them).
        max_time: wall-clock limit ``"DD:HH:MM:SS"`` (None = none); a run stopped by it is resumable.
        accelerator: ``cpu`` / ``gpu`` / ``auto``. devices:
        processes per node (or ``"auto"``). num_nodes: nodes. strategy: ``auto`` / ``ddp`` / ...
        process_group_backend: ``gloo`` (CPU) / ``nccl`` (GPU) / None = Lightning's choice.
        precision: :class:`Precision` (``bf16-mixed`` on GPUs). log_every_n_steps, checkpoint_every_n_steps.
        progress_bar: show the Lightning progress bar. seed: global seed (data order, masking, init).
        out_dir: run directory (checkpoints, CSV and TensorBoard logs, exported model).
        resume: continue from ``out_dir/checkpoints/last.ckpt`` when it exists.
        init_from: start from these exported model weights (``model.safetensors`` of an earlier stage).
        train_temperature: sampling temperature of the closed-loop rollout during training (0 = the
            policy mean, deterministic BPTT).
        rollout: :class:`RolloutMode` of a training step (closed loop, or teacher-forced windows).
        deterministic: ask torch for deterministic algorithms.
        num_threads: torch intra-op CPU threads per process (None = torch's default). On a shared CPU
            1 avoids OpenMP busy-waiting.
    """

    max_steps: int = 1000
    max_time: str | None = None
    accelerator: str = "auto"
    devices: Any = 1
    num_nodes: int = 1
    strategy: str = "auto"
    process_group_backend: str | None = None
    precision: Precision = Precision.FP32
    log_every_n_steps: int = 10
    checkpoint_every_n_steps: int = 100
    progress_bar: bool = True
    seed: int = 0
    out_dir: str = "runs/prosim"
    resume: bool = True
    init_from: str | None = None
    train_temperature: float = 0.0
    rollout: RolloutMode = RolloutMode.CLOSED_LOOP
    deterministic: bool = False
    num_threads: int | None = None


@dataclass(frozen=True)
class TrainConfig:
    """A whole training run. ``model`` is the :class:`prosim.model.ModelConfig`, loaded by the same strict
    loader as every other section (``model.text`` is a nested :class:`prosim.model.text_config.TextConfig`)."""

    stage: Stage = Stage.STAGE1
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)

    def __post_init__(self) -> None:
        windows = self.trainer.rollout in (RolloutMode.TEACHER_FORCED, RolloutMode.SELF_FORCED)
        if self.loss.stop_gate and not (self.model.stop_gate and windows):
            raise ConfigError(
                "loss.stop_gate trains the stop gate: it needs model.stop_gate and a teacher_forced or "
                "self_forced trainer.rollout",
                field="loss.stop_gate",
            )
        if (
            self.model.stop_gate
            and windows
            and self.stage is not Stage.LM_PRETRAIN
            and not self.loss.stop_gate
        ):
            raise ConfigError(
                "model.stop_gate is on but loss.stop_gate is 0: the gate would hold agents without being trained",
                field="loss.stop_gate",
            )
        # fail fast: the batches must be cut with the model's window (the trainer checks each batch too)
        try:
            self.data.batch.window(self.model.dt).check_against(
                self.model.window, "data.batch", "model", future=True
            )
        except ConfigError as err:
            raise ConfigError(err.message, field=f"data.batch.{err.field}") from None

    def model_config(self) -> ModelConfig:
        """:attr:`model` (kept for callers written when it was a mapping)."""
        return self.model


def load_train_config(path: str | None, overrides: Sequence[str] = ()) -> TrainConfig:
    """A :class:`TrainConfig` from a packaged name or YAML path plus ``key=value`` overrides."""
    return load_config(TrainConfig, path, overrides)


def config_dict(config: TrainConfig) -> dict[str, Any]:
    """Plain dict (enums by value), JSON-able, e.g. for the run directory's ``config.json``."""
    from prosim.config import to_dict

    return to_dict(config)


def replace(config: TrainConfig, **sections: Any) -> TrainConfig:
    """``dataclasses.replace`` for the top level (sections are dataclasses)."""
    return dataclasses.replace(config, **sections)
