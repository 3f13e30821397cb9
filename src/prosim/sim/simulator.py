"""The closed-loop rollout engine (paper Section 4.3 and "Closed-loop Rollout" in Section 4.4).

:class:`Simulator` runs any :class:`RolloutPolicy` (the ProSim model or a baseline) in closed loop:

* ``policy.prepare(batch, M, generator)`` runs once per batch of scenes (the model's Encoder and
  Generator); every ``k = replan_every`` steps one ``policy.plan(ctx, state)`` call plans the next k
  poses for all agents of all scenes and rollouts at once (rows ``b * M + m``).
* Each agent slot has a :class:`~prosim.sim.Controller`: the policy (default), log replay, or an
  external callback that is asked for a pose every step (e.g. the AV under test). Policy-driven
  agents observe the external and logged agents at every re-plan, so they react to them.
* Agents that are not valid at the scene's current step are not simulated: they are invalid at every
  future step (a documented rule shared with the model, which also refuses prompts on them).

Use :meth:`Simulator.rollout` for whole rollouts as numpy (:class:`~prosim.sim.Rollout`),
:meth:`Simulator.reset` / :meth:`Simulator.step` to drive it step by step (the Gymnasium env), and
:meth:`Simulator.simulate` for a differentiable torch rollout from a ready batch (training).
"""

from __future__ import annotations

import inspect
import logging
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

from prosim.batch import SceneBatch, TimeWindow, collate
from prosim.errors import ConfigError, SceneValidationError
from prosim.scene import Scene
from prosim.scene.frames import wrap
from prosim.sim.config import POLICY_RULES, Controller, LogGap, SimConfig
from prosim.sim.prompt_changes import apply_prompt_changes, resolve_prompt_changes
from prosim.sim.rollout import Rollout, finite_difference_velocity
from prosim.sim.state import SimState

log = logging.getLogger(__name__)

ExternalPoses = Any  # Tensor | np.ndarray: [B*M, A, 3], [B*M, 3] or [3] (see Simulator.step)
ExternalCallback = Callable[[SimState], ExternalPoses]
ControllerSpec = Any  # None | Mapping[str, Controller|str] | Sequence[Mapping | None] | array [B, A]


@runtime_checkable
class RolloutPolicy(Protocol):
    """What the Simulator needs from a model or baseline.

    ``prepare(batch, num_rollouts, generator) -> ctx`` is called once per rollout (heavy, per scene).
    ``plan(ctx, state) -> poses`` is called every ``replan_every`` steps with the current
    :class:`~prosim.sim.SimState` and returns the next ``k`` (x, y, heading) ``[B*M, A, k, 3]`` in the
    scene frame for every row ``b * M + m`` and slot (only policy-controlled slots are used), or a
    tuple ``(poses, valid [B*M, A, k])``. Sampling must draw only from ``generator``.

    A policy that needs the source scenes (e.g. for the lane graph) sets ``requires_scenes = True``;
    it then receives ``scenes=`` as a keyword argument of ``prepare``.
    """

    def prepare(self, batch: SceneBatch, num_rollouts: int, generator: torch.Generator) -> Any: ...

    def plan(self, ctx: Any, state: SimState) -> Tensor | tuple[Tensor, Tensor]: ...


def text_interpretation_of(policy: Any) -> str:
    """How ``policy`` asks for its text besides its text module: ``"none"``, ``"grammar"`` (the tags the
    sentence grammar reads) or ``"free"`` (those, and the free-wording reader's for the other sentences);
    a model's ``text_interpretation`` (``text.interpret``), which :meth:`Simulator.collate` then adds."""
    mode = getattr(policy, "text_interpretation", None)
    value = str(getattr(mode, "value", mode))  # the enum or its value
    return value if value in ("grammar", "free") else "none"


def _forward_fill(pose: Tensor, valid: Tensor, start: int) -> Tensor:
    """Hold the last valid pose over gaps from window step ``start`` on: ``[R, A, W, 3]``."""
    w = pose.shape[2]
    idx = torch.arange(w, device=pose.device).expand(valid.shape)
    ok = valid.clone()
    ok[:, :, :start] = False
    ok[:, :, start] = True  # the current step: for alive agents it is valid; others never matter
    last = torch.where(ok, idx, torch.zeros_like(idx)).cummax(2).values
    last = torch.where(idx < start, idx, last)
    return torch.gather(pose, 2, last[..., None].expand_as(pose))


class Simulator:
    """Closed-loop simulator for a :class:`RolloutPolicy`.

    Args:
        policy: the ProSim model (``prosim.model.ProSimModel``) or a baseline from :mod:`prosim.sim`.
        config: :class:`SimConfig`.
    """

    def __init__(self, policy: RolloutPolicy, config: SimConfig | None = None) -> None:
        if not (hasattr(policy, "prepare") and hasattr(policy, "plan")):
            raise ConfigError(
                f"{type(policy).__name__} is not a rollout policy: it needs prepare() and plan()",
                field="policy",
            )
        self.policy = policy
        self.config = config or SimConfig()
        #: the prompt changes (schedule entries, fired triggers) of the last :meth:`rollout`, as
        #: :class:`~prosim.sim.prompt_changes.PromptEvent` (step, row, source, name); a state from
        #: :meth:`reset` keeps its own in ``SimState.prompt_events``
        self.last_prompt_events: list[Any] = []
        #: per scene of the last :meth:`collate`, what the sentence grammar read from its text
        #: (:class:`~prosim.labels.text.TextReading`; None for a scene without text); empty unless the
        #: policy reads its text by :func:`text_interpretation_of` and prompts were given
        self.last_text_readings: list[Any] = []
        window = getattr(policy, "window", None)  # a policy with a time window of its own (the model)
        if isinstance(window, TimeWindow):
            self.config.window.check_against(
                window, "the SimConfig", f"the policy ({type(policy).__name__})", replan=True
            )

    # ------------------------------------------------------------------ setup
    def collate(self, scenes: Sequence[Scene], prompts: Sequence[Any] | None = None) -> SceneBatch:
        """Collate ``scenes`` (and prompts) with this simulator's batch config, on its device.

        A policy whose ``text_interpretation`` is ``grammar`` or ``free`` (a model with ``text.interpret``
        set) gets the tags its prompts' text states added to the structured prompts first
        (:func:`prosim.labels.text.interpret_text`)."""
        for i, scene in enumerate(scenes):
            if abs(scene.dt - self.config.dt) > 1e-6:
                raise SceneValidationError(
                    f"scene {i} ({scene.scenario_id}) has dt {scene.dt} s; the simulator "
                    f"runs at dt {self.config.dt} s",
                    field="dt",
                )
        bcfg = self.config.batch_config()
        self.last_text_readings = []
        mode = text_interpretation_of(self.policy)
        if (
            mode != "none" and prompts is not None and len(prompts) == len(scenes)
        ):  # else collate names the mismatch
            from prosim.labels.text import interpret_text
            from prosim.prompts import ScenePrompts

            horizon = bcfg.future_steps * self.config.dt
            read = [
                interpret_text(p, s, horizon, bcfg.max_actions, free=mode == "free")
                if isinstance(p, ScenePrompts) and p.text
                else (p, None)
                for s, p in zip(scenes, prompts)
            ]
            prompts = [p for p, _ in read]
            self.last_text_readings = [r for _, r in read]
        return collate(list(scenes), prompts, bcfg).to(self.config.device)

    def _controllers(
        self, batch: SceneBatch, scenes: Sequence[Scene] | None, spec: ControllerSpec, m: int
    ) -> Tensor:
        b, a = batch.agent_pos.shape[:2]
        default = Controller.parse(getattr(self.policy, "default_controller", Controller.POLICY))
        out = np.full((b, a), int(default), dtype=np.int64)
        if spec is None:
            pass
        elif isinstance(spec, (np.ndarray, Tensor)):
            arr = np.asarray(spec.cpu() if isinstance(spec, Tensor) else spec).astype(np.int64)
            if arr.shape != (b, a):
                raise ConfigError(
                    f"controller array has shape {list(arr.shape)}, expected [{b}, {a}]", field="controllers"
                )
            bad = ~np.isin(arr, [int(c) for c in Controller])
            if bad.any():
                raise ConfigError(f"unknown controller value {int(arr[bad][0])}", field="controllers")
            out = arr
        else:
            per_scene = [spec] * b if isinstance(spec, Mapping) else list(spec)
            if len(per_scene) != b:
                raise ConfigError(
                    f"got controllers for {len(per_scene)} scenes, expected {b}", field="controllers"
                )
            index = batch.agent_index.cpu().numpy()
            sdc = batch.sdc_slot.cpu().numpy()
            for i, mapping in enumerate(per_scene):
                for key, value in (mapping or {}).items():
                    ctrl = Controller.parse(value)
                    if str(key).lower() in ("sdc", "<ego>", "ego"):
                        out[i, int(sdc[i])] = int(ctrl)
                        continue
                    if scenes is None:
                        raise ConfigError("controllers by agent id need the scenes", field="controllers")
                    agent = scenes[i].agents.index_of(str(key))
                    slot = np.flatnonzero(index[i] == agent)
                    if slot.size == 0:
                        raise ConfigError(
                            f"agent {key!r} of scene {i} ({scenes[i].scenario_id}) is not among the "
                            f"{int((index[i] >= 0).sum())} agent slots (it is not valid at the current "
                            "step, and log context beyond SimConfig.batch.max_agents is left out)",
                            field=f"controllers[{i}]",
                        )
                    out[i, int(slot[0])] = int(ctrl)
        per_slot = torch.as_tensor(out, device=batch.agent_pos.device)
        return per_slot.repeat_interleave(m, 0) if m > 1 else per_slot

    def reset(
        self,
        scenes: Sequence[Scene] | None,
        prompts: Sequence[Any] | None = None,
        num_rollouts: int = 1,
        seed: int = 0,
        controllers: ControllerSpec = None,
        batch: SceneBatch | None = None,
    ) -> SimState:
        """Start a rollout: collate (unless ``batch`` is given), seed, and ``policy.prepare``.

        Args:
            scenes: ``B`` scenes (may be None when ``batch`` is given and the policy needs no scenes).
            prompts: ``B`` ``ScenePrompts`` or None (see :func:`prosim.batch.collate`). Their ``schedule``
                and ``triggers`` change prompts at re-plans during the rollout (also when ``batch`` is
                given; see :mod:`prosim.sim.prompt_changes`): the policy's ``reprompt`` re-runs the
                Generator for the changed agents only; for the same seed every other agent draws the
                same noise and follows the same trajectory until it reacts to a changed agent.
            num_rollouts: ``M`` rollouts per scene (rows ``b * M + m``).
            seed: seeds the torch generator every stochastic choice draws from.
            controllers: who drives each agent (default: the policy; ``LogReplay`` defaults to log):
                a mapping ``{agent_id or "sdc": Controller | "policy" | "log" | "external"}`` for every
                scene, a list of such mappings (one per scene), or an int array ``[B, A]``.
            batch: an already-collated batch (its window must match the config).
        """
        cfg = self.config
        m = int(num_rollouts)
        if m < 1:
            raise ConfigError(f"num_rollouts must be >= 1, got {num_rollouts}", field="num_rollouts")
        if batch is None:
            if not scenes:
                raise ConfigError("reset needs scenes or a batch", field="scenes")
            batch = self.collate(scenes, prompts)
        else:
            batch = batch.to(cfg.device)
        h, t = cfg.history_steps, cfg.future_steps
        batch.window.check_against(cfg.window, "the batch", "the SimConfig", future=True)
        if scenes is not None and len(scenes) != batch.agent_pos.shape[0]:
            raise ConfigError(
                f"got {len(scenes)} scenes for a batch of {batch.agent_pos.shape[0]}", field="scenes"
            )
        device = batch.agent_pos.device
        generator = torch.Generator(device=device)
        generator.manual_seed(int(seed))
        rep = (lambda x: x.repeat_interleave(m, 0)) if m > 1 else (lambda x: x)
        alive = rep(batch.agent_mask & batch.agent_valid[:, :, h - 1])
        pose = torch.cat([batch.agent_pos, batch.agent_heading[..., None]], -1)
        log_pose = rep(_forward_fill(pose, batch.agent_valid, h - 1))
        log_valid = rep(batch.agent_valid)
        ctrl = self._controllers(batch, scenes, controllers, m)
        extra: dict[str, Any] = {}
        prepare_params = inspect.signature(self.policy.prepare).parameters
        if cfg.temperature is not None and "temperature" in prepare_params:
            extra["temperature"] = float(cfg.temperature)
        for name in POLICY_RULES:
            value = getattr(cfg, name)
            if value is not None and name in prepare_params:
                extra[name] = bool(value)
        if getattr(self.policy, "requires_scenes", False):
            if scenes is None:
                raise ConfigError(
                    f"{type(self.policy).__name__} needs the scenes, not only a batch", field="scenes"
                )
            extra["scenes"] = list(scenes)
        elif scenes is not None and "scenes" in prepare_params:  # optional (the model's road guard)
            extra["scenes"] = list(scenes)
        ctx = self.policy.prepare(batch, m, generator, **extra)
        state = SimState(
            batch=batch,
            scenes=None if scenes is None else list(scenes),
            num_rollouts=m,
            history_steps=h,
            future_steps=t,
            replan_every=cfg.replan_every,
            dt=cfg.dt,
            controller=ctrl,
            alive=alive,
            log_pose=log_pose,
            log_valid=log_valid,
            ctx=ctx,
            generator=generator,
            seed=int(seed),
            differentiable=self._differentiable(),
            any_log=bool((ctrl == Controller.LOG).any()),
            any_external=bool((ctrl == Controller.EXTERNAL).any()),
            log_gap_hold=cfg.log_gap is LogGap.HOLD,
        )
        if prompts is not None:
            changes = resolve_prompt_changes(
                scenes,
                prompts,
                batch.agent_index.cpu().numpy(),
                (batch.agent_mask & batch.agent_valid[:, :, h - 1]).cpu().numpy(),
                batch.sdc_slot.cpu().numpy(),
                m,
                cfg.replan_every,
                t,
                cfg.dt,
                cfg.batch_config(),
            )
            state.prompt_changes = None if changes.empty else changes
        return state

    def _differentiable(self) -> bool:
        if not torch.is_grad_enabled() or not isinstance(self.policy, torch.nn.Module):
            return False
        return any(p.requires_grad for p in self.policy.parameters())

    # ------------------------------------------------------------------ stepping
    def _external(self, state: SimState, external: ExternalPoses, is_ext: Tensor) -> Tensor:
        r, a = is_ext.shape
        x = torch.as_tensor(
            np.asarray(external) if not isinstance(external, Tensor) else external,
            dtype=torch.float32,
            device=state.device,
        )
        if x.shape == (r, a, 3):
            return x
        per_row = is_ext.sum(1)
        if x.shape in ((3,), (r, 3)) and bool((per_row <= 1).all()):
            full = torch.zeros(r, a, 3, device=state.device)
            slot = is_ext.float().argmax(1)
            full[torch.arange(r, device=state.device), slot] = x.expand(r, 3)
            return full
        raise ConfigError(
            f"external poses have shape {list(x.shape)}; expected [{r}, {a}, 3] (rows b*M+m, agent "
            f"slots), or [{r}, 3] / [3] when each row has one external agent",
            field="external",
        )

    def _replan(self, state: SimState) -> None:
        if state.prompt_changes is not None:
            apply_prompt_changes(self.policy, state, state.prompt_changes)
        out = self.policy.plan(state.ctx, state)
        poses, pvalid = out if isinstance(out, tuple) else (out, None)
        ctrl = state.controller
        k = self.config.replan_every
        if poses.dim() != 4 or poses.shape[:2] != ctrl.shape or poses.shape[-1] != 3:
            raise ConfigError(
                f"{type(self.policy).__name__}.plan returned shape {list(poses.shape)}; expected "
                f"[{ctrl.shape[0]}, {ctrl.shape[1]}, k, 3]",
                field="policy.plan",
            )
        if poses.shape[2] < min(k, state.future_steps - state.step):
            raise ConfigError(
                f"{type(self.policy).__name__}.plan returned {poses.shape[2]} steps; the simulator "
                f"re-plans every {k}",
                field="policy.plan",
            )
        # agents that are not simulated hold their current pose (their steps are invalid anyway)
        now = state.current_pose()[:, :, None, :]
        poses = torch.where(state.alive[:, :, None, None], poses, now.expand_as(poses))
        state.plan = torch.cat([poses[..., :2], wrap(poses[..., 2:3])], -1)
        alive = state.alive[:, :, None]
        state.plan_valid = alive.expand(poses.shape[:3]) if pvalid is None else pvalid.bool() & alive
        state.plan_step = state.step

    def _advance(self, state: SimState, n: int, external: ExternalPoses | None) -> None:
        """Apply the next ``n`` steps of the current plan (n = 1 with external agents)."""
        j = state.step - state.plan_step
        assert state.plan is not None and state.plan_valid is not None
        pose = state.plan[:, :, j : j + n]
        valid = state.plan_valid[:, :, j : j + n]
        ctrl = state.controller
        if state.any_log:
            is_log = (ctrl == Controller.LOG)[:, :, None]
            lpose, lvalid = state.log_chunk(state.step, n, hold=state.log_gap_hold)
            pose = torch.where(is_log[..., None], lpose, pose)
            valid = torch.where(is_log, lvalid, valid)
        if state.any_external:
            if external is None:
                raise ConfigError(
                    "some agents are EXTERNAL but no external poses were given", field="external"
                )
            is_ext = ctrl == Controller.EXTERNAL
            ext = self._external(state, external, is_ext)
            ext = torch.cat([ext[..., :2], wrap(ext[..., 2:3])], -1)
            pose = torch.where(is_ext[:, :, None, None], ext[:, :, None], pose)
            valid = torch.where(is_ext[:, :, None], state.alive[:, :, None], valid)
        state.append(pose, valid)

    def step(self, state: SimState, external: ExternalPoses | None = None) -> SimState:
        """Advance every agent by one step (``dt``); re-plans the policy every ``replan_every`` steps.

        Args:
            state: from :meth:`reset`; advanced in place and returned.
            external: the next pose (x, y, heading; scene frame) of the externally controlled agents:
                ``[B*M, A, 3]`` (only external slots are read), or ``[B*M, 3]`` / ``[3]`` when every row
                has exactly one external agent. Required when any agent is EXTERNAL.
        """
        if state.done:
            raise ConfigError(
                f"the rollout is finished ({state.future_steps} steps); call reset()", field="step"
            )
        if state.plan is None or state.step - state.plan_step >= self.config.replan_every:
            self._replan(state)
        self._advance(state, 1, external)
        return state

    def run(self, state: SimState, external: ExternalCallback | None = None) -> SimState:
        """Step ``state`` to the end; ``external(state)`` gives the external poses before each step.

        Without external agents whole plan chunks are applied at once (same result as stepping)."""
        if state.any_external and external is None:
            raise ConfigError("some agents are EXTERNAL but no external callback was given", field="external")
        k = self.config.replan_every
        while not state.done:
            if state.any_external:
                self.step(state, external(state))  # type: ignore[misc]
                continue
            if state.plan is None or state.step - state.plan_step >= k:
                self._replan(state)
            n = min(k - (state.step - state.plan_step), state.future_steps - state.step)
            self._advance(state, n, None)
        return state

    # ------------------------------------------------------------------ whole rollouts
    def simulate(
        self,
        batch: SceneBatch,
        num_rollouts: int = 1,
        seed: int = 0,
        controllers: ControllerSpec = None,
        scenes: Sequence[Scene] | None = None,
        external: ExternalCallback | None = None,
        prompts: Sequence[Any] | None = None,
    ) -> SimState:
        """A full rollout from a collated batch, as torch tensors with autograd (for training).

        Read ``state.pose[:, :, H:]`` ``[B*M, A, T, 3]`` and ``state.valid[:, :, H:]``. ``prompts`` (with
        ``scenes``) adds their schedules and triggers; the batch already holds the initial prompts.
        """
        state = self.reset(
            scenes, prompts, num_rollouts=num_rollouts, seed=seed, controllers=controllers, batch=batch
        )
        return self.run(state, external)

    def rollout(
        self,
        scenes: Sequence[Scene],
        prompts: Sequence[Any] | None = None,
        num_rollouts: int = 1,
        seed: int = 0,
        controllers: ControllerSpec = None,
        external: ExternalCallback | None = None,
    ) -> Rollout:
        """Roll out ``scenes`` ``num_rollouts`` times (no gradients) and return a numpy :class:`Rollout`.

        Args: as :meth:`reset`; ``external(state)`` returns the external agents' next poses (the
        formats of :meth:`step`) and is called before every step when any agent is EXTERNAL.
        Deterministic for a fixed ``seed`` (same scenes, prompts, config and device).
        """
        with torch.no_grad():
            state = self.reset(scenes, prompts, num_rollouts=num_rollouts, seed=seed, controllers=controllers)
            self.run(state, external)
            self.last_prompt_events = list(state.prompt_events)
            return self.to_rollout(state)

    def to_rollout(self, state: SimState) -> Rollout:
        """Convert a (possibly unfinished) state to a :class:`Rollout` over the steps simulated so far."""
        b, m, a, h = state.num_scenes, state.num_rollouts, state.num_agents, state.history_steps
        t = state.step
        batch = state.batch
        pose = state.pose[:, :, h:].detach().float().cpu().numpy().reshape(b, m, a, t, 3)
        valid = state.valid[:, :, h:].cpu().numpy().reshape(b, m, a, t)
        start = batch.agent_pos[:, :, h - 1].cpu().numpy()  # [B, A, 2]
        position = np.where(valid[..., None], pose[..., :2], 0.0).astype(np.float32)
        heading = np.where(valid, pose[..., 2], 0.0).astype(np.float32)
        vel = finite_difference_velocity(
            position, valid, np.broadcast_to(start[:, None], (b, m, a, 2)), state.dt
        )
        index = batch.agent_index.cpu().numpy()
        mask = batch.agent_mask.cpu().numpy()
        ids = np.full((b, a), "", dtype=object)
        z = np.zeros((b, m, a, t), np.float32)
        current = batch.source_step[:, h - 1].cpu().numpy().astype(np.int64)
        if state.scenes is not None:
            ctrl_b = state.controller.view(b, m, a)[:, 0].cpu().numpy()
            for i, scene in enumerate(state.scenes):  # per scene (not per agent): ids and heights
                sel = np.flatnonzero(index[i] >= 0)
                ids[i, sel] = [scene.agents.ids[j] for j in index[i, sel]]
                zb = np.zeros((a, t), np.float32)
                zb[sel] = scene.agents.position[index[i, sel], scene.current_index, 2][:, None]
                logged = sel[ctrl_b[i, sel] == int(Controller.LOG)]
                if logged.size and t:
                    steps = np.clip(np.arange(t) + scene.current_index + 1, 0, scene.num_steps - 1)
                    zl = scene.agents.position[index[i, logged]][:, steps, 2]
                    okl = scene.agents.valid[index[i, logged]][:, steps]
                    zb[logged] = np.where(okl, zl, zb[logged])
                z[i] = zb[None]
        z = np.where(valid, z, 0.0).astype(np.float32)
        seed = state.seed
        return Rollout(
            position=position,
            heading=heading,
            velocity=vel,
            z=z,
            valid=valid,
            agent_ids=ids.astype(str),
            agent_index=index.astype(np.int64),
            agent_type=batch.agent_type.cpu().numpy().astype(np.int8),
            agent_size=batch.agent_size.cpu().numpy().astype(np.float32),
            agent_mask=mask.astype(bool),
            simulated=state.alive.view(b, m, a)[:, 0].cpu().numpy().astype(bool),
            controller=state.controller.view(b, m, a)[:, 0].cpu().numpy().astype(np.int8),
            sdc_slot=batch.sdc_slot.cpu().numpy().astype(np.int64),
            scenario_ids=np.array(["" if s is None else str(s) for s in batch.scenario_ids]),
            origin=batch.origin.cpu().numpy().astype(np.float64),
            current_index=current,
            dt=float(state.dt),
            seed=seed,
        )
