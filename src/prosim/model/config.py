"""Configuration of the ProSim model (paper Section 4, Appendix A).

``ModelConfig()`` is the paper-sized model: D = 128, 6 encoder layers, 8 heads, K = 32 nearest
tokens, re-plan every k = 10 steps over T = 80 future steps at 10 Hz.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from prosim.batch.window import TimeWindow
from prosim.config import check_ints, from_dict, to_dict
from prosim.errors import ConfigError
from prosim.model.guard import GuardParams
from prosim.model.road_guard import RoadGuardParams
from prosim.model.text_config import TextConfig


class PromptAggregation(str, Enum):
    """How an agent's prompt embeddings are pooled into one vector (the paper's phi')."""

    MAX = "max"
    MEAN = "mean"
    ATTENTION = "attention"


class MotionPrior(str, Enum):
    """What the Policy's head predicts a residual on, in the agent's frame at each re-plan.

    ``NONE``: the head's deltas are the motion (it starts at "stand still").
    ``CONST_VELOCITY``: the head's deltas are added to the constant-velocity extrapolation of the agent's
    current velocity (``v * dt`` per step, heading unchanged), so an untrained head drives like the
    constant-velocity baseline and a parked agent (v = 0) stays put.
    """

    NONE = "none"
    CONST_VELOCITY = "const_velocity"


class PlanNoise(str, Enum):
    """How a sampled plan (temperature > 0) deviates from the predicted mean.

    ``STEP``: independent Gaussian noise on every per-step delta (x, y and heading), ``temperature * std``:
    the positions random-walk around the mean, and the heading noise is only meaningful when the head's
    heading scales were trained (closed-loop BPTT).
    ``PLAN``: one standard-normal draw per agent and axis per re-plan, scaled by the predicted standard
    deviation of the *cumulative* position at each step (what the teacher-forced likelihood of
    :func:`prosim.train.losses.window_loss` trains): a smooth, whole-plan deviation that grows with the
    model's uncertainty; the heading follows the mean.
    ``SMOOTH``: ``PLAN``'s draw, brought in over the executed window so that a sampled plan starts at the
    agent's current pose *and* velocity: the deviation at step ``t`` is ``temperature * std_t * eps *
    s(min(1, t / replan_every))`` with the smoothstep ``s(u) = 3u^2 - 2u^3``, equal to ``PLAN``'s from the
    window's last executed step on. ``PLAN`` moves every agent by ``temperature * std_1 * eps`` in the first
    0.1 s of each re-plan (``std_1`` is the head's std after one step, about 0.5 m for the shipped model), a
    jump of the position at every re-plan of a sampled rollout; ``SMOOTH`` has none.
    """

    STEP = "step"
    PLAN = "plan"
    SMOOTH = "smooth"


class HeadKind(str, Enum):
    """The Policy's stochastic output head.

    ``GAUSSIAN``: independent Gaussian per step delta (reparameterised, differentiable samples).
    ``MIXTURE``: a mixture of ``mixture_modes`` Gaussian k-step plans; the mode is drawn from the
    (temperature-scaled) categorical, then a Gaussian sample around that mode's mean.
    """

    GAUSSIAN = "gaussian"
    MIXTURE = "mixture"


@dataclass(frozen=True)
class ModelConfig:
    """Hyper-parameters of :class:`prosim.model.ProSimModel`.

    Attributes:
        hidden_dim: token width D.
        encoder_layers: position-aware self-attention layers of the scene Encoder (L).
        generator_layers: MHSA'/MHCA' layer pairs of the policy-token Generator.
        policy_layers: position-aware cross-attention layers of the Policy.
        heads: attention heads (``hidden_dim`` must be divisible by it).
        knn: K, neighbours each token / query attends to (clipped to the number of tokens): the K nearest
            of all map and agent tokens, or, with ``knn_agents``, the K nearest map tokens.
        knn_agents: 0 (as in the paper) or the number of nearest *agent* tokens every Encoder token,
            Generator query and Policy query attends to besides its ``knn`` nearest map tokens. Map tokens
            are dense: with one shared K = 16 an agent saw 1.8 of the 5.4 agents within 30 m on average,
            and 13 % of agents did not see their nearest neighbour.
        ffn_mult: feed-forward width as a multiple of D.
        pe_frequencies: Fourier frequencies per axis of the relative-pose encoding.
        pe_dim: width of the relative-pose encoding's hidden layer (the PE MLP's output layer is
            folded into the attention weights, see :class:`prosim.model.attention.RelPoseEncoder`).
        pe_scale: metres; the lowest Fourier frequency has period ``2*pi*pe_scale``.
        history_steps: W, steps of agent history each agent token encodes (input history and the
            window re-encoded at every re-plan).
        replan_every: k, steps executed per Policy call.
        plan_horizon: steps each Policy call *predicts* (0 = ``replan_every``); only the first
            ``replan_every`` are executed. A longer horizon (e.g. the whole 80 steps) makes every re-plan
            commit to a complete plan (slow down for the light, finish the turn), which is what
            teacher-forced training can supervise; the closed loop re-plans every k steps as before.
        future_steps: T, steps of a full rollout (80 = 8 s at 10 Hz).
        dt: seconds per step.
        num_agent_types: size of the agent-type embedding (AgentType values are 1..4).
        num_map_types: size of the map-token-type embedding (``prosim.batch.MapTokenType`` values).
        num_action_types: size of the action-tag embedding (ActionType ids).
        aggregation: prompt aggregation (max / mean / attention).
        head: stochastic head kind.
        mixture_modes: modes of the mixture head.
        temperature: default sampling temperature (0 = the mean / most likely mode, deterministic).
        within_mode_noise: mixture head only: add ``temperature * std`` Gaussian noise around the sampled
            mode's mean. Off by default: per-step noise accumulates into jerky motion, and the diversity
            of a rollout comes from sampling the mode at every re-plan.
        plan_noise: :class:`PlanNoise`, how a sample deviates from the mean (Gaussian head, and the
            mixture head with ``within_mode_noise``).
        motion_prior: :class:`MotionPrior` the head's deltas are a residual on.
        prior_velocity_steps: the constant-velocity prior's velocity is the mean over this many steps of
            the position history (``(p[-1] - p[-1-n]) / (n * dt)``), not the last step's: in closed loop the
            last step's finite difference turns a centimetre of plan jitter into decimetres per second,
            which the prior would extrapolate for the whole horizon. 0 = the last velocity as given.
        replan_prompts: re-encode goal, sketch and action prompts at every re-plan relative to the agent's
            then-current pose and the time left (the Policy otherwise knows its prompts only through the
            policy token, encoded once in the frame of the current step).
        interaction_prompts: encode interaction prompts ``Tag(a, b)`` with the pair encoder
            (:mod:`prosim.model.interaction_encoder`) into both agents' prompt sets (off by default: the
            shipped checkpoint was trained without them; the batch's interactions are then ignored).
        replan_interactions: also re-encode the interaction prompts at every re-plan, from both agents'
            then-current poses and the time left of each interval (:class:`prosim.model.interaction_encoder.
            ReplanInteractionEncoder`, its own weights; needs ``interaction_prompts``). The policy token carries
            the pair as it stood at the current step only; a follower, an overtaker or a yielder needs where
            the other agent is now. Its output layer starts at zero, so a checkpoint fine-tuned with it
            starts from the rollouts of the checkpoint it came from.
        num_interaction_types: size of the interaction-tag embedding (``prosim.batch.INTERACTION_TAGS``).
        stop_gate: a learned "stays stopped" gate: the Policy also predicts, for every agent slower than
            ``stop_speed``, the logit that it stays where it is over the next ``replan_every`` steps (trained
            by ``loss.stop_gate``); where the logit is above ``stop_threshold`` the agent holds its pose for that re-plan
            instead of following its plan. A residual head on a velocity prior never outputs exactly zero,
            so without it a parked car creeps by the plan's jitter at every re-plan.
        stop_speed: m/s; only agents slower than this can be held (a moving agent is never stopped dead).
        stop_threshold: the gate's decision threshold on its logit (0 = probability 0.5). The two errors
            cost differently: a hold is decided again at the next re-plan (an agent held too long starts
            ``replan_every`` steps late), while a release is final (the agent is then faster than
            ``stop_speed`` and drives its plan for the rest of the rollout), so a negative threshold holds
            the agents the gate is unsure about.
        stop_threshold_unprompted: in rollouts (:meth:`prosim.model.ProSimModel.plan`, which the Simulator
            calls; training is unchanged), the threshold for the agents without a goal, sketch, action or
            interaction prompt where it is below ``stop_threshold`` (None, or a value at or above it:
            ``stop_threshold`` for every agent). The gate also holds an unprompted agent whose logit is
            above it: nothing asks such an agent to move, so releasing a parked car by mistake costs more
            there than a prompted agent's delayed start.
        signal_input: the Policy reads the traffic signals at every re-plan: each lane token's keys and
            values in the Policy's cross-attention get a learned per-layer embedding of its lane's
            :class:`prosim.scene.SignalState` at the re-plan's current step (the batch's ``map_signal``,
            replayed from the log as IDM reads it; UNKNOWN where the source has none or past its end). The
            map tokens are encoded once, at the current step, so without it the Policy cannot know that a
            light turned green: on held-out SUMO, of the stopped vehicles facing a red light, those whose
            light turns green in the next 8 s start (37 of 38) and those whose light stays red stay (59 of 67).
        min_log_std: lower clamp of predicted log standard deviations.
        heading_from_motion: the heading of every driven vehicle and cyclist follows its planned motion:
            at each step where it moves at least ``heading_motion_speed`` it points along that step's
            displacement (:func:`prosim.model.policy.motion_heading`). The plan's own heading channel drifts
            from the direction of motion in closed loop (1.2 deg after 0.6 s, 3.0 deg after 7.6 s on held-out
            SUMO; the log: 0), so cars slid sideways and every later re-plan frame was rotated.
        heading_motion_speed: m/s, the slowest motion whose direction sets the heading.
        kinematic: project vehicle plans onto a kinematic bicycle model (off, as in the paper).
        forward_only: in rollouts (:meth:`prosim.model.ProSimModel.plan`; not in training), a vehicle that is
            not already reversing never drives backwards: each planned step that points backwards along its
            heading becomes standing still (:func:`prosim.model.policy.hold_instead_of_reversing`). The
            learned plans reverse where the logs almost never do (a car that overshoots its goal backs up to
            it; a slow car rolls back): 31 of 799 vehicles on a validation SUMO set, none in the logs.
        max_steer: radians, steering limit of the bicycle projection.
        wheelbase_ratio: wheelbase as a fraction of the vehicle length.
        collision_guard: in rollouts (:meth:`prosim.model.ProSimModel.plan`, what the Simulator calls; not
            in training), re-time each driven agent's plan along its own path so that it does not run into
            an agent it yields to (:mod:`prosim.model.guard`): a rule on top of the learned plan, which
            changes only the speed profile. Off by default (the paper has none).
        guard: the collision guard's :class:`prosim.model.guard.GuardParams` (checked horizon, decelerations,
            margin, neighbours, headway, whether prompted agents are re-timed); a mapping of its fields is
            accepted and checked like a config file (``model.guard.margin=0.1``).
        road_guard: in rollouts (like ``collision_guard``), steer each driven vehicle's and cyclist's plan
            sideways where its box would leave the road (:mod:`prosim.model.road_guard`): a rule on top of
            the learned plan that shifts the path and keeps the speed profile. Applied before the collision
            guard. Off by default (the paper has none).
        road: the road guard's :class:`prosim.model.road_guard.RoadGuardParams` (checked horizon, sideways
            offsets, margin, grid cell); a mapping of its fields is accepted like ``guard``
            (``model.road.margin=0.3``).
        text: the text module's :class:`prosim.model.text_config.TextConfig` (a mapping of its fields is
            accepted and checked like a config file; its ``policy_dim`` is this ``hidden_dim``); None builds
            no text module (a batch with text then raises :class:`ConfigError`).
    """

    hidden_dim: int = 128
    encoder_layers: int = 6
    generator_layers: int = 2
    policy_layers: int = 2
    heads: int = 8
    knn: int = 32
    knn_agents: int = 0
    ffn_mult: int = 2
    pe_frequencies: int = 8
    pe_dim: int = 64
    pe_scale: float = 1.0
    history_steps: int = 11
    replan_every: int = 10
    plan_horizon: int = 0
    future_steps: int = 80
    dt: float = 0.1
    num_agent_types: int = 8
    num_map_types: int = 32
    num_action_types: int = 16
    aggregation: PromptAggregation = PromptAggregation.MAX
    head: HeadKind = HeadKind.GAUSSIAN
    mixture_modes: int = 6
    temperature: float = 1.0
    within_mode_noise: bool = False
    plan_noise: PlanNoise = PlanNoise.STEP
    motion_prior: MotionPrior = MotionPrior.CONST_VELOCITY
    prior_velocity_steps: int = 5
    replan_prompts: bool = True
    interaction_prompts: bool = False
    replan_interactions: bool = False
    num_interaction_types: int = 8
    stop_gate: bool = False
    stop_speed: float = 0.5
    stop_threshold: float = 0.0
    stop_threshold_unprompted: float | None = None
    signal_input: bool = False
    min_log_std: float = -7.0
    heading_from_motion: bool = False
    heading_motion_speed: float = 1.0
    kinematic: bool = False
    forward_only: bool = False
    max_steer: float = 0.6
    wheelbase_ratio: float = 0.6
    collision_guard: bool = False
    guard: GuardParams = field(default_factory=GuardParams)
    road_guard: bool = False
    road: RoadGuardParams = field(default_factory=RoadGuardParams)
    text: TextConfig | None = field(default=None)

    def __post_init__(self) -> None:
        if not isinstance(self.aggregation, PromptAggregation):
            object.__setattr__(self, "aggregation", _enum(PromptAggregation, self.aggregation, "aggregation"))
        if not isinstance(self.head, HeadKind):
            object.__setattr__(self, "head", _enum(HeadKind, self.head, "head"))
        if not isinstance(self.plan_noise, PlanNoise):
            object.__setattr__(self, "plan_noise", _enum(PlanNoise, self.plan_noise, "plan_noise"))
        if not isinstance(self.motion_prior, MotionPrior):
            object.__setattr__(self, "motion_prior", _enum(MotionPrior, self.motion_prior, "motion_prior"))
        check_ints(
            self,
            (
                "hidden_dim",
                "heads",
                "knn",
                "history_steps",
                "replan_every",
                "future_steps",
                "ffn_mult",
                "pe_frequencies",
                "pe_dim",
                "mixture_modes",
            ),
            prefix="",
        )
        check_ints(
            self,
            ("encoder_layers", "generator_layers", "policy_layers", "prior_velocity_steps", "knn_agents"),
            minimum=0,
            prefix="",
        )
        if not isinstance(self.plan_horizon, int) or (
            self.plan_horizon and self.plan_horizon < self.replan_every
        ):
            raise ConfigError(
                f"expected 0 or an integer >= replan_every {self.replan_every}, got {self.plan_horizon!r}",
                field="plan_horizon",
            )
        object.__setattr__(self, "text", _text_config(self.text, self.hidden_dim))
        if self.hidden_dim % self.heads:
            raise ConfigError(
                f"hidden_dim {self.hidden_dim} is not divisible by heads {self.heads}", field="hidden_dim"
            )
        if self.future_steps % self.replan_every:
            raise ConfigError(
                f"future_steps {self.future_steps} is not a multiple of replan_every {self.replan_every}",
                field="future_steps",
            )
        if self.dt <= 0 or self.temperature < 0:
            raise ConfigError("dt must be > 0 and temperature >= 0", field="dt/temperature")
        if not self.heading_motion_speed > 0:
            raise ConfigError(
                f"expected a speed > 0 m/s, got {self.heading_motion_speed!r}", field="heading_motion_speed"
            )
        nested: tuple[tuple[str, type[GuardParams] | type[RoadGuardParams]], ...] = (
            ("guard", GuardParams),
            ("road", RoadGuardParams),
        )
        for name, params in nested:  # nested configs given as mappings (a config file, a checkpoint)
            value = getattr(self, name)
            if isinstance(value, params):
                continue
            if not isinstance(value, Mapping):
                raise ConfigError(
                    f"expected a mapping of {params.__name__} fields, got {type(value).__name__}", field=name
                )
            object.__setattr__(self, name, from_dict(params, value, prefix=name))
        if self.replan_interactions and not self.interaction_prompts:
            raise ConfigError(
                "replan_interactions re-encodes the interaction prompts; it needs interaction_prompts: true",
                field="replan_interactions",
            )
        if not self.stop_speed >= 0:
            raise ConfigError(f"expected a speed >= 0 m/s, got {self.stop_speed!r}", field="stop_speed")
        if not math.isfinite(self.stop_threshold):
            raise ConfigError(f"expected a finite logit, got {self.stop_threshold!r}", field="stop_threshold")
        unprompted = self.stop_threshold_unprompted
        if unprompted is not None and not math.isfinite(unprompted):
            raise ConfigError(
                f"expected a finite logit, got {unprompted!r}", field="stop_threshold_unprompted"
            )

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (enums as their string values)."""
        out = dataclasses.asdict(self)
        out["aggregation"] = self.aggregation.value
        out["head"] = self.head.value
        out["motion_prior"] = self.motion_prior.value
        out["plan_noise"] = self.plan_noise.value
        out["text"] = None if self.text is None else to_dict(self.text)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict`, through the strict loader (:func:`prosim.config.from_dict`): unknown
        keys and wrong types raise :class:`ConfigError` naming the dotted key (``text.lora_r``)."""
        return from_dict(cls, data)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @property
    def horizon(self) -> int:
        """Steps predicted per Policy call (``plan_horizon`` or ``replan_every``)."""
        return self.plan_horizon or self.replan_every

    @property
    def window(self) -> TimeWindow:
        """The model's :class:`prosim.batch.TimeWindow` (history, future, dt, re-plan interval)."""
        return TimeWindow(self.history_steps, self.future_steps, self.dt, self.replan_every)

    @property
    def head_dim(self) -> int:
        return self.hidden_dim // self.heads


def _enum(kind: type[Enum], value: Any, name: str) -> Any:
    try:
        return kind(value)
    except ValueError:
        raise ConfigError(f"expected one of {[e.value for e in kind]}, got {value!r}", field=name) from None


def _text_config(text: TextConfig | Mapping[str, Any] | None, hidden_dim: int) -> TextConfig | None:
    """``text`` as a :class:`TextConfig` (a mapping goes through the strict loader) whose ``policy_dim`` is
    ``hidden_dim`` (filled in when unset; another value is a :class:`ConfigError`)."""
    if text is None:
        return None
    if not isinstance(text, TextConfig):
        if not isinstance(text, Mapping):
            raise ConfigError(
                f"expected a mapping of TextConfig fields or None, got {type(text).__name__}", field="text"
            )
        text = from_dict(TextConfig, text, prefix="text")
    if text.policy_dim is None:
        return dataclasses.replace(text, policy_dim=hidden_dim)
    if text.policy_dim != hidden_dim:
        raise ConfigError(
            f"the text module's policy_dim {text.policy_dim} must equal hidden_dim {hidden_dim}",
            field="text.policy_dim",
        )
    return text
