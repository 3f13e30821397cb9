"""Prompt changes during a rollout: the time schedule and the triggers of a ``ScenePrompts``.

The Simulator resolves both once per rollout (:func:`resolve_prompt_changes`, at ``reset``) into
batch slots and prompt arrays, and applies them at re-plans (:func:`apply_prompt_changes`, before
``policy.plan``):

* a :class:`~prosim.prompts.ScheduledPrompts` entry takes effect at the re-plan at ``at`` seconds
  (which must be a re-plan time) in every rollout of its scene;
* a :class:`~prosim.prompts.Trigger` is evaluated at every re-plan in every rollout (row) on its own
  and fires once, at the first re-plan where its condition holds.

A change is handed to ``policy.reprompt(ctx, state, mask [R, A], prompts, mode)`` (the ProSim model:
:meth:`prosim.model.ProSimModel.reprompt`); the prompt times it passes are seconds after the change.
A policy without ``reprompt`` (the baselines, which read no prompts) is not re-prompted; triggers are
still evaluated and their firings recorded in ``SimState.prompt_events``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from prosim.batch import BatchConfig
from prosim.batch.build import encode_agent_prompts
from prosim.errors import PromptValidationError
from prosim.prompts.schema import EGO_NAMES, Condition, ScheduleMode
from prosim.scene import Scene


@dataclass(frozen=True)
class PromptEvent:
    """A prompt change that took effect: at future ``step`` in row ``row`` (``b * M + m``);
    ``source`` is the prompt field (``schedule[0]``, ``triggers[1]``), ``name`` the trigger's name."""

    step: int
    row: int
    source: str
    name: str | None = None


@dataclass
class ResolvedChange:
    """One schedule entry or trigger, resolved to the batch slots of scene ``scene``.

    Attributes:
        scene: scene index ``b``. source: the prompt field (``schedule[i]`` / ``triggers[i]``).
        slots ``[n]`` the agent slots it prompts; agent_ids, fields: their ids and prompt fields.
        arrays: per-modality numpy arrays stacked over the n agents (times after the change).
        mode: :class:`ScheduleMode`. step: the future step of a schedule entry (None for a trigger).
        condition: the trigger's condition with agent names resolved to slots (None for a schedule entry).
        fired ``[M]`` bool: the rollouts a trigger has fired in. name: the trigger's name.
    """

    scene: int
    source: str
    slots: np.ndarray
    agent_ids: list[str]
    fields: list[str]
    arrays: dict[str, np.ndarray]
    mode: ScheduleMode
    step: int | None = None
    condition: Any = None
    fired: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    name: str | None = None


@dataclass
class PromptChanges:
    """All prompt changes of a rollout. ``schedule[step]`` lists the entries due at that step."""

    schedule: dict[int, list[ResolvedChange]] = field(default_factory=dict)
    triggers: list[ResolvedChange] = field(default_factory=list)

    @property
    def empty(self) -> bool:
        return not self.schedule and not self.triggers


_KEYS = ("goal", "goal_mask", "sketch", "sketch_mask", "action", "action_time", "action_mask")


def _slot_of(scene: Scene, slots: np.ndarray, sdc_slot: int, name: str, where: str) -> int:
    if name.lower() in EGO_NAMES:
        return sdc_slot
    try:
        idx = scene.agents.index_of(str(name))
    except Exception:
        raise PromptValidationError(f"unknown agent {name!r}", field=where) from None
    hit = np.flatnonzero(slots == idx)
    if hit.size == 0:
        raise PromptValidationError(
            f"agent {name!r} is not among the simulated agent slots of scene {scene.scenario_id!r} "
            "(it is not valid at the current step)",
            field=where,
        )
    return int(hit[0])


def _resolve_condition(cond: Condition, resolve: Any, where: str) -> tuple[Any, ...]:
    k = cond.kind
    v = getattr(cond, k)
    here = f"{where}.{k}"
    if k in ("all", "any"):
        return (k, tuple(_resolve_condition(c, resolve, f"{here}[{i}]") for i, c in enumerate(v)))
    if k in ("distance", "ttc"):
        a = resolve(v.between[0], f"{here}.between[0]")
        b = resolve(v.between[1], f"{here}.between[1]")
        return (k, a, b, v)
    if k == "speed":
        return (k, resolve(v.agent, f"{here}.agent"), v)
    return (k, v)  # time


def resolve_prompt_changes(
    scenes: Sequence[Scene] | None,
    prompts: Sequence[Any] | None,
    agent_index: np.ndarray,
    alive: np.ndarray,
    sdc_slot: np.ndarray,
    num_rollouts: int,
    replan_every: int,
    future_steps: int,
    dt: float,
    batch_config: BatchConfig,
) -> PromptChanges:
    """Resolve the schedules and triggers of ``prompts`` (one ``ScenePrompts`` or None per scene).

    Args:
        agent_index ``[B, A]``: scene agent index per slot (-1 padding). alive ``[B, A]``: slots that are
            simulated (valid at the current step). sdc_slot ``[B]``.
    Raises:
        PromptValidationError naming the field (``schedule[0].at``, ``triggers[1].agents[0].agent``)
        for a time that is not a re-plan time or an agent that is not simulated.
    """
    out = PromptChanges()
    if prompts is None:
        return out
    for b, pr in enumerate(prompts):
        schedule = tuple(getattr(pr, "schedule", ()) or ())
        triggers = tuple(getattr(pr, "triggers", ()) or ())
        if not schedule and not triggers:
            continue
        if scenes is None:
            raise PromptValidationError(
                "prompt schedules and triggers name agents by id; the rollout needs the scenes",
                field="schedule" if schedule else "triggers",
            )
        scene = scenes[b]
        slots = agent_index[b]

        def resolve(
            name: str,
            where: str,
            scene: Scene = scene,
            slots: np.ndarray = slots,
            sdc: int = int(sdc_slot[b]),
        ) -> int:
            return _slot_of(scene, slots, sdc, name, where)

        def change(entry: Any, source: str, when: str, b: int = b, resolve: Any = resolve) -> ResolvedChange:
            sl, ids, fields = [], [], []
            per: dict[str, list[np.ndarray]] = {k: [] for k in _KEYS}
            for i, ap in enumerate(entry.agents):
                where = f"{source}.agents[{i}]"
                slot = resolve(ap.agent, f"{where}.agent")
                if not bool(alive[b, slot]):
                    raise PromptValidationError(
                        f"agent {ap.agent!r} is not valid at the current step (step 0), so it is not "
                        f"simulated and cannot be prompted {when}",
                        field=f"{where}.agent",
                    )
                enc = encode_agent_prompts(ap, batch_config, where)
                for k in _KEYS:
                    per[k].append(np.asarray(getattr(enc, k)))
                sl.append(slot)
                ids.append(ap.agent)
                fields.append(f"{where}.agent")
            return ResolvedChange(
                scene=b,
                source=source,
                slots=np.asarray(sl, np.int64),
                agent_ids=ids,
                fields=fields,
                arrays={k: np.stack(v) for k, v in per.items()},
                mode=ScheduleMode(entry.mode),
            )

        for i, entry in enumerate(schedule):
            step_f = entry.at / dt
            step = int(round(step_f))
            if abs(step_f - step) > 1e-6 or step % replan_every or not 0 < step < future_steps:
                times = ", ".join(f"{s * dt:g}" for s in range(replan_every, future_steps, replan_every)[:6])
                raise PromptValidationError(
                    f"schedule time {entry.at} s is not a re-plan time of this rollout (every "
                    f"{replan_every} steps of {dt:g} s, before {future_steps * dt:g} s: {times}, ...)",
                    field=f"schedule[{i}].at",
                )
            ch = change(entry, f"schedule[{i}]", f"at step {step} ({step * dt:g} s)")
            ch.step = step
            out.schedule.setdefault(step, []).append(ch)
        for i, trig in enumerate(triggers):
            ch = change(trig, f"triggers[{i}]", "by a trigger")
            ch.condition = _resolve_condition(trig.when, resolve, f"triggers[{i}].when")
            ch.fired = np.zeros(num_rollouts, bool)
            ch.name = trig.name
            out.triggers.append(ch)
    return out


# ------------------------------------------------------------------------------------ conditions
@dataclass
class _Observed:
    """The state a condition reads, rows of one scene: pose ``[M, A, 3]``, vel ``[M, A, 2]``,
    radius ``[A]`` m, elapsed seconds."""

    pose: np.ndarray
    vel: np.ndarray
    radius: np.ndarray
    elapsed: float


def time_to_collision(
    p_a: np.ndarray, v_a: np.ndarray, p_b: np.ndarray, v_b: np.ndarray, radius: float
) -> np.ndarray:
    """Seconds until two discs (combined ``radius`` m) touch at constant velocity: ``[...]``
    from positions / velocities ``[..., 2]``; 0 if they overlap now, inf if they never touch."""
    dp = p_b - p_a
    dv = v_b - v_a
    c = (dp * dp).sum(-1) - radius * radius
    a = (dv * dv).sum(-1)
    bq = 2 * (dp * dv).sum(-1)
    disc = bq * bq - 4 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (-bq - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
    ok = (a > 1e-12) & (disc >= 0) & (t >= 0)
    return np.where(c <= 0, 0.0, np.where(ok, t, math.inf))


def _holds(cond: tuple[Any, ...], obs: _Observed) -> np.ndarray:
    """``[M]`` bool."""
    k = cond[0]
    m = obs.pose.shape[0]
    if k == "all":
        out = np.ones(m, bool)
        for c in cond[1]:
            out &= _holds(c, obs)
        return out
    if k == "any":
        out = np.zeros(m, bool)
        for c in cond[1]:
            out |= _holds(c, obs)
        return out
    if k == "time":
        return np.full(m, obs.elapsed + 1e-9 >= cond[1].after)
    if k == "speed":
        _, a, th = cond
        speed = np.linalg.norm(obs.vel[:, a], axis=-1)
        return np.array([th.holds(float(s)) for s in speed])
    _, a, b, th = cond
    if k == "distance":
        value = np.linalg.norm(obs.pose[:, a, :2] - obs.pose[:, b, :2], axis=-1)
    else:
        value = time_to_collision(
            obs.pose[:, a, :2],
            obs.vel[:, a],
            obs.pose[:, b, :2],
            obs.vel[:, b],
            obs.radius[a] + obs.radius[b],
        )
    return np.array([th.holds(float(x)) for x in value])


# ------------------------------------------------------------------------------------ applying
def _full_tensors(ch: ResolvedChange, rows: np.ndarray, r: int, a: int, device: torch.device) -> Any:
    """The change's prompts as ``PromptTensors`` ``[R, A, ...]`` (set at ``rows`` x ``ch.slots``) and
    the ``[R, A]`` mask of the changed (row, slot) pairs."""
    from prosim.model.prompt_encoders import PromptTensors

    mask = torch.zeros(r, a, dtype=torch.bool, device=device)
    tensors = {}
    rr = torch.as_tensor(rows, device=device).repeat_interleave(len(ch.slots))
    ss = torch.as_tensor(ch.slots, device=device).repeat(len(rows))
    mask[rr, ss] = True
    for k, v in ch.arrays.items():
        t = torch.as_tensor(v, device=device)
        full = torch.zeros((r, a, *t.shape[1:]), dtype=t.dtype, device=device)
        full[rr, ss] = t.repeat(len(rows), *([1] * (t.dim() - 1)))
        tensors[k] = full
    return PromptTensors(**tensors), mask


def apply_prompt_changes(policy: Any, state: Any, changes: PromptChanges) -> None:
    """Apply the changes due at ``state.step`` (a re-plan), before the policy plans.

    Raises PromptValidationError naming the agent, the prompt field and the step when a changed agent
    is not valid at that step."""
    step = int(state.step)
    due: list[tuple[ResolvedChange, np.ndarray | None]] = [
        (ch, None) for ch in changes.schedule.get(step, [])
    ]
    m = state.num_rollouts
    if changes.triggers:
        pose = state.current_pose().detach().float().cpu().numpy().astype(np.float64)
        vel = state.current_velocity().detach().float().cpu().numpy().astype(np.float64)
        size = state.batch.agent_size.detach().float().cpu().numpy().astype(np.float64)
        for ch in changes.triggers:
            if ch.fired.all():
                continue
            b = ch.scene
            rows = slice(b * m, (b + 1) * m)
            obs = _Observed(pose[rows], vel[rows], 0.25 * (size[b, :, 0] + size[b, :, 1]), step * state.dt)
            now = _holds(ch.condition, obs) & ~ch.fired
            if now.any():
                ch.fired |= now
                due.append((ch, np.flatnonzero(now)))
    if not due:
        return
    r, a = state.num_rows, state.num_agents
    valid = state.current_valid() & state.alive
    reprompt = getattr(policy, "reprompt", None)
    for ch, which in due:
        ms = np.arange(m) if which is None else which
        rows = ch.scene * m + ms
        for slot, agent, where in zip(ch.slots, ch.agent_ids, ch.fields):
            ok = valid[torch.as_tensor(rows, device=valid.device), int(slot)]
            if not bool(ok.all()):
                raise PromptValidationError(
                    f"agent {agent!r} is not valid at step {step} ({step * state.dt:g} s), so its "
                    f"prompts cannot change there",
                    field=where,
                )
        for row in rows:
            state.prompt_events.append(PromptEvent(step, int(row), ch.source, ch.name))
        if reprompt is not None:
            tensors, mask = _full_tensors(ch, rows, r, a, state.device)
            reprompt(state.ctx, state, mask, tensors, ch.mode)


def applied_prompts(prompts: Any, events: Sequence[PromptEvent], row: int, dt: float) -> Any:
    """The prompts of rollout ``row`` as they stand after its prompt changes, with every time in
    seconds after the scene's current step: what :func:`prosim.labels.scoring.score_rollout` checks.

    ``events`` are that rollout's :class:`PromptEvent` (``SimState.prompt_events`` or
    ``Simulator.last_prompt_events``). A ``replace`` change replaces the agent's entry (so its earlier
    prompts are not scored), an ``add`` change merges into it; the schedule and triggers are dropped
    from the result."""
    from prosim.prompts.schema import AgentPrompts

    agents = {a.agent: a for a in prompts.agents}
    for ev in sorted((e for e in events if e.row == row), key=lambda e: e.step):
        kind, _, rest = ev.source.partition("[")
        entry = (prompts.schedule if kind == "schedule" else prompts.triggers)[int(rest.rstrip("]"))]
        shift = ev.step * dt
        for ap in entry.agents:
            goal = None if ap.goal is None else ap.goal.model_copy(update={"t": ap.goal.t + shift})
            tags = tuple(
                t.model_copy(update={"t_start": t.t_start + shift, "t_end": t.t_end + shift})
                for t in ap.actions
            )
            old = agents.get(ap.agent)
            if ScheduleMode(entry.mode) is ScheduleMode.ADD and old is not None:
                agents[ap.agent] = AgentPrompts(
                    agent=ap.agent,
                    goal=goal if goal is not None else old.goal,
                    sketch=ap.sketch if ap.sketch is not None else old.sketch,
                    actions=old.actions + tags,
                )
            else:
                agents[ap.agent] = AgentPrompts(agent=ap.agent, goal=goal, sketch=ap.sketch, actions=tags)
    return prompts.model_copy(update={"agents": tuple(agents.values()), "schedule": (), "triggers": ()})
