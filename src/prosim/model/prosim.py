"""``ProSimModel``: Encoder + policy-token Generator + Policy, and the differentiable closed loop.

The heavy Encoder and Generator run once per scene (:meth:`ProSimModel.prepare`); the light Policy
runs every k steps for all agents of all scenes and rollouts in one batch (:meth:`ProSimModel.plan`).
Rows of a prepared context are ``b * M + m`` for scene b and rollout m.

Rule for agents that are not valid at the current step (the last history step): the model does not
drive them (``ctx.controlled`` is False, their rollout is invalid), and a goal / sketch / action
prompt on such an agent raises :class:`prosim.errors.PromptValidationError` (prompts on padding slots,
``agent_mask`` False, are ignored).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from prosim.batch import SceneBatch, TimeWindow
from prosim.errors import ConfigError, FormatError, PromptValidationError
from prosim.model.checkpoint_meta import checkpoint_config
from prosim.model.config import ModelConfig
from prosim.model.encoder import SceneEncoder, SceneTokens
from prosim.model.generator import PolicyTokenGenerator
from prosim.model.guard import brake_to_avoid, retimed_agents
from prosim.model.interaction_encoder import InteractionTensors
from prosim.model.policy import (
    Policy,
    PolicyOutput,
    PolicyState,
    finite_difference_velocity,
    hold_instead_of_reversing,
)
from prosim.model.prompt_encoders import PromptTensors
from prosim.model.road_guard import RoadField, batch_road_edges, steer_onto_road
from prosim.model.text_config import TextInterpretation
from prosim.scene import AgentType, MapFeatureKind, Scene
from prosim.utils.atomic import atomic_write_bytes

log = logging.getLogger(__name__)


@dataclass
class RolloutContext:
    """Everything the Policy needs that does not change during a rollout (rows ``b*M + m``).

    Attributes:
        tokens: scene tokens, repeated per rollout. pi: ``[B*M, A, D]`` policy tokens.
        controlled: ``[B*M, A]`` agents the model drives. agent_static ``[B*M, A, D]``,
        agent_type ``[B*M, A]``, agent_size ``[B*M, A, 3]``. map_kv: cached per-layer map keys/values.
        generator: the sampling generator (None = torch's default). temperature: sampling temperature.
        batch_size, num_rollouts: B and M. prompts: the scene-frame prompt tensors (rows ``b*M + m``) the
        Policy re-encodes at every re-plan. map_signal: ``[B*M, S, T]`` int8 signal state of each map
        token's lane at each step of the batch's window (``ModelConfig.signal_input``; else None), and
        signal_now: the window index of the current step (re-plan step 0). collision_guard: whether
        :meth:`ProSimModel.plan` re-times plans with the collision guard (:mod:`prosim.model.guard`).
        interacting: ``[B*M, A]`` bool, agents named in an interaction prompt (None: no interaction prompts).
        interactions: the interaction prompts the Policy re-encodes at every re-plan
            (``ModelConfig.replan_interactions``; else None).
        road_field: the batch's road-edge distance field (:class:`prosim.model.road_guard.RoadField`, ``B``
            scenes) where the road guard is on, else None.
        forward_only: whether :meth:`ProSimModel.plan` keeps vehicles from reversing
            (``ModelConfig.forward_only``).
    """

    tokens: SceneTokens
    pi: torch.Tensor
    controlled: torch.Tensor
    agent_static: torch.Tensor
    agent_type: torch.Tensor
    agent_size: torch.Tensor
    map_kv: list[torch.Tensor]
    generator: torch.Generator | None
    temperature: float
    batch_size: int
    num_rollouts: int
    initial: PolicyState | None = field(default=None, repr=False)
    prompts: PromptTensors | None = field(default=None, repr=False)
    text_term: torch.Tensor | None = field(default=None, repr=False)  # [B*M, A, D] q_L (None: no text)
    map_signal: torch.Tensor | None = field(default=None, repr=False)
    signal_now: int = 0
    collision_guard: bool = False
    interacting: torch.Tensor | None = field(default=None, repr=False)  # [B*M, A] in an interaction prompt
    interactions: InteractionTensors | None = field(default=None, repr=False)
    road_field: RoadField | None = field(default=None, repr=False)
    forward_only: bool = False


@dataclass
class ModelRollout:
    """A differentiable rollout (torch). position ``[B, M, A, T, 2]`` m, heading ``[B, M, A, T]`` rad,
    valid ``[B, M, A, T]``, scene frame, over the T future steps; outputs: every PolicyOutput."""

    position: torch.Tensor
    heading: torch.Tensor
    valid: torch.Tensor
    outputs: list[PolicyOutput] = field(default_factory=list, repr=False)


def interacting_agents(batch: SceneBatch) -> torch.Tensor:
    """``[B, A]`` bool: agents named in one of the batch's interaction prompts (``Tag(a, b)``)."""
    count = torch.zeros(batch.agent_mask.shape, dtype=torch.long, device=batch.agent_mask.device)
    if batch.interaction_mask is None or batch.interaction_slots is None:
        return count > 0
    slots = batch.interaction_slots.long().clamp_min(0)  # [B, Ni, 2]
    on = batch.interaction_mask.long()[..., None].expand_as(slots)
    return count.scatter_add_(1, slots.flatten(1), on.flatten(1)) > 0


def prompted_agents(
    prompts: PromptTensors | None, interacting: torch.Tensor | None, like: torch.Tensor
) -> torch.Tensor:
    """``[B', A]`` bool: agents with a goal, sketch or action prompt in ``prompts`` or named in an interaction
    prompt (``interacting``); ``like`` gives the shape and device (all False without prompts)."""
    out = torch.zeros_like(like, dtype=torch.bool)
    if interacting is not None:
        out = out | interacting
    if prompts is None:
        return out
    if prompts.goal_mask is not None:
        out = out | prompts.goal_mask
    if prompts.sketch_mask is not None:
        out = out | prompts.sketch_mask.any(-1)
    if prompts.action_mask is not None:
        out = out | prompts.action_mask.any(-1)
    return out


def history_steps_of(batch: SceneBatch, window: TimeWindow) -> int:
    """History steps of ``batch.window``, after checking it against the model's ``window`` (a different
    history length or dt is a :class:`prosim.errors.ConfigError` naming both values)."""
    batch.window.check_against(window, "the batch", "the model")
    return batch.window.history_steps


class ProSimModel(nn.Module):
    """The ProSim model. See :mod:`prosim.model` and docs/CONTRACTS.md ("sim/ and model/").

    ``batch`` is a :class:`prosim.batch.SceneBatch` (from ``collate`` or
    :func:`prosim.model.synthetic.synthetic_batch`); its ``window`` must match :attr:`window`.
    """

    def __init__(self, config: ModelConfig | None = None, text_module: nn.Module | None = None) -> None:
        """``text_module``: a prebuilt ``TextConditioner`` (e.g. around a tiny LM in tests); default:
        built from ``config.text`` when that is set."""
        super().__init__()
        self.config = config = config or ModelConfig()
        self.encoder = SceneEncoder(config)
        self.generator = PolicyTokenGenerator(config, text_module)
        self.policy = Policy(config)

    # ----------------------------------------------------------------------------------- pieces
    @property
    def window(self) -> TimeWindow:
        """The time window the model was built for (:attr:`ModelConfig.window`); the Simulator checks it."""
        return self.config.window

    @property
    def text_interpretation(self) -> TextInterpretation:
        """How the Simulator hands this model its text besides the text module (``text.interpret``; the
        Simulator applies :func:`prosim.labels.text.interpret_text` for ``GRAMMAR`` before collating)."""
        text_cfg = self.config.text
        return TextInterpretation.NONE if text_cfg is None else text_cfg.interpret

    def _history(self, batch: SceneBatch) -> tuple[torch.Tensor, ...]:
        h = history_steps_of(batch, self.config.window)
        lo = max(0, h - self.config.history_steps)
        sl = slice(lo, h)
        return (
            batch.agent_pos[:, :, sl],
            batch.agent_heading[:, :, sl],
            batch.agent_vel[:, :, sl],
            batch.agent_valid[:, :, sl].bool(),
        )

    def _static(self, batch: SceneBatch) -> torch.Tensor:
        return self.encoder.agent_encoder.static(batch.agent_type.long(), batch.agent_size)

    def controlled_mask(self, batch: SceneBatch) -> torch.Tensor:
        """``[B, A]`` agents the model drives: present and valid at the current step."""
        h = history_steps_of(batch, self.config.window)
        return batch.agent_mask.bool() & batch.agent_valid[:, :, h - 1].bool()

    def encode(self, batch: SceneBatch) -> SceneTokens:
        """Run the Encoder once: ``SceneTokens`` (map ``[B,S,D]``, agents ``[B,A,D]``)."""
        pos, head, vel, valid = self._history(batch)
        return self.encoder(
            batch.map_points,
            batch.map_point_mask.bool(),
            batch.map_type.long(),
            batch.map_mask.bool(),
            pos,
            head,
            vel,
            valid,
            batch.agent_mask.bool(),
            self._static(batch),
        )

    def generate(self, batch: SceneBatch, scene_tokens: SceneTokens) -> torch.Tensor:
        """Policy tokens ``pi [B, A, D]`` (zero rows for agents that are not driven)."""
        q_rho, q_l = self._generate(batch, scene_tokens)
        return (q_rho + q_l) * self.controlled_mask(batch).unsqueeze(-1)

    def interaction_entries(
        self,
        batch: SceneBatch,
        pos: torch.Tensor,
        head: torch.Tensor,
        driven: torch.Tensor,
        elapsed: float = 0.0,
    ) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The interaction prompts of ``batch`` as prompt-set entries (``Generator.prompts``' ``extra``),
        encoded from the poses ``pos [R, A, 2]`` / ``head [R, A]`` with their intervals ``elapsed`` seconds
        later than the batch's; ``R`` is ``B`` or ``B * M`` (rows ``b*M + m``). An agent that is not
        ``driven`` gets none. None without interaction prompts (or without the encoder)."""
        gen = self.generator
        if gen.interactions is None or batch.interaction_mask is None:
            return None
        inter = self.interaction_tensors(batch)
        assert inter is not None
        m = pos.shape[0] // batch.agent_pos.shape[0]
        if m > 1:
            inter = inter.map(lambda x: x.repeat_interleave(m, 0))
        interval = inter.interval - elapsed if elapsed else inter.interval
        entries, entry_mask = gen.interactions(pos, head, inter.tag, inter.slots, interval, inter.mask)
        return entries, entry_mask & driven.unsqueeze(-1)

    @staticmethod
    def interaction_tensors(batch: SceneBatch) -> InteractionTensors | None:
        """The batch's interaction prompts (``[B, Ni, ...]``), or None where it has none."""
        if batch.interaction_mask is None:
            return None
        tags, slots, times = batch.interaction, batch.interaction_slots, batch.interaction_time
        assert (
            tags is not None and slots is not None and times is not None
        )  # SceneBatch.validate: all or none
        return InteractionTensors(tags, slots, times, batch.interaction_mask.bool())

    def _generate(self, batch: SceneBatch, scene_tokens: SceneTokens) -> tuple[torch.Tensor, torch.Tensor]:
        """``(q_rho, q_L)`` ``[B, A, D]``: the prompted queries and the text term of :meth:`generate`."""
        driven = self.controlled_mask(batch)
        pos, head = scene_tokens.agent_pos, scene_tokens.agent_heading
        gen = self.generator
        q_a = gen.queries(self._static(batch), scene_tokens, pos, head, driven)
        extra = self.interaction_entries(batch, pos, head, driven)
        prompt, has_prompt = gen.prompts(
            pos,
            head,
            goal=batch.goal,
            goal_mask=batch.goal_mask.bool(),
            sketch=batch.sketch,
            sketch_mask=batch.sketch_mask.bool(),
            action=batch.action,
            action_time=batch.action_time,
            action_mask=batch.action_mask.bool(),
            extra=extra,
        )
        bad = has_prompt & ~driven & batch.agent_mask.bool()  # prompts on padding slots are ignored
        if bool(bad.any()):  # once per scene, outside the rollout loop
            b, a = (int(v) for v in bad.nonzero()[0])
            raise PromptValidationError(
                f"scene {b} agent slot {a} has a prompt but is not valid at the current step "
                "(only agents valid at the current step are simulated)",
                field=f"prompts[{b}][{a}]",
            )
        q_rho = q_a + prompt * driven.unsqueeze(-1)
        q_l = gen.text_condition(q_rho, batch.text, driven, batch.sdc_slot)
        return q_rho, q_l

    # ----------------------------------------------------------------------- RolloutPolicy API
    def prepare(
        self,
        batch: SceneBatch,
        num_rollouts: int = 1,
        generator: torch.Generator | None = None,
        temperature: float | None = None,
        collision_guard: bool | None = None,
        road_guard: bool | None = None,
        scenes: Sequence[Scene] | None = None,
        forward_only: bool | None = None,
    ) -> RolloutContext:
        """Encode + generate once per scene and cache static per-rollout data (rows ``b*M + m``).

        ``temperature``, ``collision_guard``, ``road_guard`` and ``forward_only``: None = the config's
        (``ModelConfig.temperature`` / ``collision_guard`` / ``road_guard`` / ``forward_only``). ``scenes``:
        the ``B`` source scenes (the Simulator passes them); the road guard reads their road edges, or, without them, the
        batch's road-edge map tokens (the nearest ``max_segments`` map segments only)."""
        m = int(num_rollouts)
        use_road = self.config.road_guard if road_guard is None else bool(road_guard)
        tokens = self.encode(batch)
        q_rho, q_l = self._generate(batch, tokens)
        pi = (q_rho + q_l) * self.controlled_mask(batch).unsqueeze(-1)
        rep = (lambda x: x.repeat_interleave(m, 0)) if m > 1 else (lambda x: x)
        tokens_m = tokens.repeat(m)
        pos, head, vel, valid = self._history(batch)
        initial = PolicyState(rep(pos), rep(head), rep(valid), rep(vel), 0)
        prompts = self.prompt_tensors(batch).map(rep)
        inter = self.interaction_tensors(batch)
        return RolloutContext(
            tokens=tokens_m,
            pi=rep(pi),
            controlled=rep(self.controlled_mask(batch)),
            agent_static=rep(self._static(batch)),
            agent_type=rep(batch.agent_type.long()),
            agent_size=rep(batch.agent_size),
            map_kv=self.policy.map_kv(tokens_m.map_feat),
            generator=generator,
            temperature=self.config.temperature if temperature is None else float(temperature),
            batch_size=int(batch.agent_pos.shape[0]),
            num_rollouts=m,
            initial=initial,
            prompts=prompts,
            text_term=rep(q_l) if batch.text and any(t for t in batch.text) else None,
            map_signal=rep(batch.map_signal) if self.config.signal_input else None,
            signal_now=history_steps_of(batch, self.config.window) - 1,
            collision_guard=self.config.collision_guard if collision_guard is None else bool(collision_guard),
            interacting=rep(interacting_agents(batch)) if batch.interaction_mask is not None else None,
            interactions=inter.map(rep) if inter is not None and self.config.replan_interactions else None,
            road_field=self._road_field(batch, scenes) if use_road else None,
            forward_only=self.config.forward_only if forward_only is None else bool(forward_only),
        )

    def _road_field(self, batch: SceneBatch, scenes: Sequence[Scene] | None) -> RoadField:
        """The road-edge distance field of ``batch``'s scenes (from ``scenes`` where given)."""
        params = self.config.road
        h = history_steps_of(batch, self.config.window)
        now_ok = (batch.agent_mask & batch.agent_valid[:, :, h - 1]).cpu().numpy()
        now_xy = batch.agent_pos[:, :, h - 1].detach().cpu().numpy()
        centres = [now_xy[b][now_ok[b]] for b in range(now_xy.shape[0])]
        if scenes is not None:
            if len(scenes) != len(centres):
                raise ConfigError(f"got {len(scenes)} scenes for a batch of {len(centres)}", field="scenes")
            edges = [scene.map.polylines_of(MapFeatureKind.ROAD_EDGE) for scene in scenes]
        else:
            edges = batch_road_edges(batch)
        return RoadField.build(edges, centres, params.reach, params.cell, params.band, batch.agent_pos.device)

    @staticmethod
    def prompt_tensors(batch: SceneBatch) -> PromptTensors:
        """The batch's goal / sketch / action prompt tensors (scene frame); a modality nobody has is None."""
        return PromptTensors(
            batch.goal,
            batch.goal_mask,
            batch.sketch,
            batch.sketch_mask,
            batch.action,
            batch.action_time,
            batch.action_mask,
        )

    def reprompt(
        self, ctx: RolloutContext, state: Any, mask: torch.Tensor, prompts: PromptTensors, mode: Any
    ) -> None:
        """Change the prompts of the ``mask [B*M, A]`` agents mid-rollout (see
        :func:`prosim.model.reprompt.reprompt`); ``prompts`` ``[B*M, A, ...]`` scene frame, times in
        seconds after now. Updates ``ctx.pi`` and ``ctx.prompts`` in place."""
        from prosim.model.reprompt import reprompt

        reprompt(self, ctx, state, mask, prompts, mode)

    def policy_step(self, ctx: RolloutContext, state: Any, plan_steps: int | None = None) -> PolicyOutput:
        """One re-plan: dynamic observation update + next-k prediction for all rows and agents
        (``plan_steps``: also the first that many steps of the sampled plan, ``PolicyOutput.plan``)."""
        w = self.config.history_steps
        pos, head, valid = state.position[:, :, -w:], state.heading[:, :, -w:], state.valid[:, :, -w:].bool()
        vel = state.velocity
        vel = finite_difference_velocity(pos, self.config.dt) if vel is None else vel[:, :, -w:]
        valid = valid & ctx.tokens.agent_mask.unsqueeze(-1)
        feat, apos, ahead, ok = self.encoder.agent_encoder(pos, head, vel, valid, ctx.agent_static)
        tk = ctx.tokens
        step = getattr(state, "step", 0)
        step = step if isinstance(step, torch.Tensor) else int(step)
        map_kv = ctx.map_kv
        if ctx.map_signal is not None:
            map_kv = self.policy.signal_map_kv(map_kv, self._signal_now(ctx, step))
        return self.policy(
            ctx.pi,
            step,
            pos[:, :, -1],
            head[:, :, -1],
            self._prior_velocity(pos, vel, valid),
            ctx.controlled,
            feat,
            apos,
            ahead,
            ok,
            tk.map_pos,
            tk.map_heading,
            tk.map_mask,
            map_kv,
            ctx.agent_type,
            ctx.agent_size[..., 0],
            ctx.temperature,
            ctx.generator,
            ctx.prompts,
            plan_steps=plan_steps,
            interactions=ctx.interactions,
        )

    @staticmethod
    def _signal_now(ctx: RolloutContext, step: int | torch.Tensor) -> torch.Tensor:
        """``[B', S]`` signal state of each map token's lane at the current step of each row (``step``
        future steps simulated so far; UNKNOWN past the end of the batch's window)."""
        sig = ctx.map_signal
        assert sig is not None
        b, _, t = sig.shape
        now = ctx.signal_now + torch.as_tensor(step, device=sig.device).expand(b)  # [B']
        inside = now < t
        at = torch.take_along_dim(sig, now.clamp_max(t - 1).view(b, 1, 1), dim=2)[..., 0]
        return at * inside.view(b, 1).to(at.dtype)

    def _prior_velocity(self, pos: torch.Tensor, vel: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """``[B', A, 2]`` m/s for the motion prior: the mean velocity over the last
        ``prior_velocity_steps`` steps of the position history where both ends are valid, else the last
        given velocity (0 where the agent is not valid now)."""
        n = min(self.config.prior_velocity_steps, pos.shape[2] - 1)
        now_ok = valid[:, :, -1:]
        if n < 1:
            return vel[:, :, -1] * now_ok
        mean_vel = (pos[:, :, -1] - pos[:, :, -1 - n]) / (n * self.config.dt)
        both = (valid[:, :, -1] & valid[:, :, -1 - n]).unsqueeze(-1)
        return torch.where(both, mean_vel, vel[:, :, -1] * now_ok)

    def plan(self, ctx: RolloutContext, state: Any) -> torch.Tensor:
        """Next k (x, y, heading) ``[B*M, A, k, 3]`` in the scene frame.

        With the road guard on (``ctx.road_field`` set: ``ModelConfig.road_guard`` unless ``prepare`` was
        told otherwise) the sampled plan is first steered back onto the road where it would leave it
        (:func:`prosim.model.road_guard.steer_onto_road`); with the collision guard on
        (``ctx.collision_guard``) it is then re-timed by :func:`prosim.model.guard.brake_to_avoid`. The
        agents they change are those the model drives and the state says the policy controls
        (``state.policy_controlled``, a :class:`~prosim.sim.SimState`; all driven agents for a plain
        :class:`PolicyState`), except agents with a goal, sketch, action or interaction prompt (unless the
        guard's ``prompted``): they follow their prompts and the others yield to them. The road guard
        leaves pedestrians and agents slower than ``road.min_speed`` alone. The collision guard predicts
        every present agent that is not driven at constant velocity. Before both, with
        ``ModelConfig.stop_threshold_unprompted`` set, the stop gate also holds the unprompted agents whose
        logit is above that threshold (the same agents the guards may change). Last, with ``ctx.forward_only``,
        no driven vehicle takes a step backwards unless it already reverses (:meth:`_forward_only`).
        """
        plan = self._guarded_plan(ctx, state)
        if ctx.forward_only:
            plan = self._forward_only(ctx, state, plan)
        return plan

    def _forward_only(self, ctx: RolloutContext, state: Any, plan: torch.Tensor) -> torch.Tensor:
        """``ModelConfig.forward_only``: the driven vehicles' ``plan [B*M, A, k, 3]`` without backward
        steps, except for a vehicle already reversing (backwards faster than 0.5 m/s along its heading)."""
        pos, head = state.position[:, :, -1], state.heading[:, :, -1]
        vel = self._velocity_now(state)
        along = vel[..., 0] * torch.cos(head) + vel[..., 1] * torch.sin(head)
        apply = self._policy_driven(ctx, state) & (ctx.agent_type == int(AgentType.VEHICLE)) & (along > -0.5)
        return hold_instead_of_reversing(plan, torch.cat([pos, head.unsqueeze(-1)], -1), apply)

    @staticmethod
    def _policy_driven(ctx: RolloutContext, state: Any) -> torch.Tensor:
        """``[B*M, A]`` bool: the agents the model drives that ``state`` says the policy controls."""
        driven = ctx.controlled.bool()
        policy_controlled = getattr(state, "policy_controlled", None)
        return driven if policy_controlled is None else driven & policy_controlled

    def _velocity_now(self, state: Any) -> torch.Tensor:
        """``[B*M, A, 2]`` m/s at the last state step (finite differences where the state has none)."""
        if state.velocity is None:
            return finite_difference_velocity(state.position[:, :, -2:], self.config.dt)[:, :, -1]
        return state.velocity[:, :, -1]

    def _guarded_plan(self, ctx: RolloutContext, state: Any) -> torch.Tensor:
        """:meth:`plan` before ``forward_only``: the policy's plan, the stop gate and the guards."""
        cfg = self.config
        road = ctx.road_field
        guarded = ctx.collision_guard or road is not None
        unprompted_threshold = cfg.stop_threshold_unprompted if cfg.stop_gate else None
        if not guarded and unprompted_threshold is None:
            return self.policy_step(ctx, state).trajectory
        horizon = max(cfg.guard.horizon if ctx.collision_guard else 0, cfg.road.horizon if road else 0)
        out = self.policy_step(ctx, state, plan_steps=horizon if guarded else None)
        plan = out.plan if guarded else out.trajectory
        assert plan is not None
        driven = self._policy_driven(ctx, state)
        prompted = prompted_agents(ctx.prompts, ctx.interacting, driven)
        pos, head, valid = state.position[:, :, -1], state.heading[:, :, -1], state.valid[:, :, -1].bool()
        pose = torch.cat([pos, head.unsqueeze(-1)], -1)
        if unprompted_threshold is not None and out.stop_logit is not None and out.stop_eligible is not None:
            hold = out.stop_eligible & driven & ~prompted & (out.stop_logit.detach() > unprompted_threshold)
            plan = torch.where(hold[:, :, None, None], pose[:, :, None, :].expand_as(plan), plan)
        if not guarded:
            return plan
        vel = self._velocity_now(state)
        present = valid & ctx.tokens.agent_mask.bool()
        size = ctx.agent_size[..., :2]
        if road is not None:
            steer = driven & present & (ctx.agent_type != int(AgentType.PEDESTRIAN))
            steer = steer & (torch.linalg.vector_norm(vel, dim=-1) >= cfg.road.min_speed)
            if not cfg.road.prompted:
                steer = steer & ~prompted
            plan = steer_onto_road(plan, pose, size, steer, road, ctx.num_rollouts, cfg.dt, cfg.road)
        if ctx.collision_guard:
            retime = driven & present
            if not cfg.guard.prompted:
                retime = retime & ~prompted
            retime = retimed_agents(retime, ctx.agent_type, cfg.guard)
            plan = brake_to_avoid(plan, pose, vel, size, present, retime, cfg.dt, cfg.guard)
        return plan[:, :, : cfg.replan_every]

    def rollout(
        self,
        batch: SceneBatch,
        num_rollouts: int = 1,
        generator: torch.Generator | None = None,
        temperature: float | None = None,
    ) -> ModelRollout:
        """Full closed loop over ``config.future_steps`` in chunks of k (differentiable)."""
        cfg = self.config
        ctx = self.prepare(batch, num_rollouts, generator, temperature)
        assert ctx.initial is not None
        st = ctx.initial
        pos, head, vel, valid = st.position, st.heading, st.velocity, st.valid
        assert vel is not None  # prepare() fills in the history velocity
        driven = ctx.controlled
        k = cfg.replan_every
        w = cfg.history_steps
        out_pos, out_head, outputs = [], [], []
        for step in range(0, cfg.future_steps, k):
            out = self.policy_step(ctx, PolicyState(pos, head, valid, vel, step))
            traj = out.trajectory
            outputs.append(out)
            out_pos.append(traj[..., :2])
            out_head.append(traj[..., 2])
            new_vel = finite_difference_velocity(torch.cat([pos[:, :, -1:], traj[..., :2]], 2), cfg.dt)[
                :, :, 1:
            ]
            new_valid = driven.unsqueeze(-1).expand(-1, -1, k)
            pos = torch.cat([pos, traj[..., :2]], 2)[:, :, -w:]
            head = torch.cat([head, traj[..., 2]], 2)[:, :, -w:]
            vel = torch.cat([vel, new_vel], 2)[:, :, -w:]
            valid = torch.cat([valid, new_valid], 2)[:, :, -w:]
        b, m = ctx.batch_size, ctx.num_rollouts
        position = torch.cat(out_pos, 2)
        a, t = position.shape[1], position.shape[2]
        return ModelRollout(
            position.view(b, m, a, t, 2),
            torch.cat(out_head, 2).view(b, m, a, t),
            driven.view(b, m, a, 1).expand(b, m, a, t),
            outputs,
        )

    # ------------------------------------------------------------------------------ persistence
    def save(self, path: str | Path) -> None:
        """Write weights (safetensors) with the config as JSON metadata, atomically."""
        from safetensors.torch import save

        tensors = {k: v.detach().contiguous().cpu() for k, v in self.state_dict().items()}
        atomic_write_bytes(path, save(tensors, metadata={"prosim_model_config": self.config.to_json()}))

    @classmethod
    def load(
        cls, path: str | Path, map_location: str | torch.device = "cpu", lm_path: str | Path | None = None
    ) -> ProSimModel:
        """Inverse of :meth:`save`. Raises :class:`FormatError` for a file that is not a ProSim checkpoint.
        ``lm_path``: the text module's LM (a checkpoint cannot choose one; see ``checkpoint_lm_path``)."""
        from safetensors import safe_open

        try:
            with safe_open(str(path), framework="pt", device="cpu") as f:
                meta = f.metadata() or {}
                tensors = {k: f.get_tensor(k) for k in f.keys()}
        except (OSError, ValueError, RuntimeError, Exception) as err:  # safetensors raises its own types
            raise FormatError(f"cannot read safetensors checkpoint: {err}", path=path) from None
        if "prosim_model_config" not in meta:
            raise FormatError(
                "not a ProSim checkpoint: metadata key prosim_model_config is missing", path=path
            )
        model = cls(checkpoint_config(meta["prosim_model_config"], path, lm_path))
        missing, unexpected = model.load_state_dict(tensors, strict=False)
        # the text module saves only its trainable part (LoRA + adaptors); the frozen LM comes from lm_path
        missing = [k for k in missing if not k.startswith("generator.text.")]
        if missing or unexpected:
            raise FormatError(
                f"checkpoint does not match the model: missing {missing[:3]}, unexpected {unexpected[:3]}",
                path=path,
            )
        return model.to(map_location)

    def num_parameters(self) -> dict[str, int]:
        """Parameter counts per component."""
        parts = {"encoder": self.encoder, "generator": self.generator, "policy": self.policy}
        out = {k: sum(p.numel() for p in v.parameters()) for k, v in parts.items()}
        if self.generator.text is not None:
            out["text"] = sum(p.numel() for p in self.generator.text.parameters())
            out["generator"] -= out["text"]
        out["total"] = sum(p.numel() for p in self.parameters())
        return out
