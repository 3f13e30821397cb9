"""Collate scenes (and optional prompts) into a padded :class:`SceneBatch`.

Per scene (see :class:`SceneBatch` for the tensors and the frame):

1. **Time window**: ``T = history_steps + future_steps`` steps, window step ``history_steps - 1``
   is ``current_index``; steps outside the source are invalid.
2. **Agents**: the SDC (slot 0), then the tracks_to_predict and every agent a prompt names, then the
   agents valid at ``current_index`` (the ones a policy can drive), then those valid only elsewhere
   in the window; within each tier by distance to the SDC at ``current_index`` (each agent at its
   valid step nearest to ``current_index`` inside the window), ties broken by agent index. With
   ``agent_cap = CONTEXT`` (default) every agent of the first three tiers (the agents to simulate) is
   kept and the log-context tier fills the slots up to ``max_agents``; with ``ALL`` at most
   ``max_agents`` are kept. ``max_sim_agents`` (if set) bounds the agents to simulate (an error, never a drop).
   Agents without a valid step in the window are dropped unless they are required.
3. **Map**: :func:`prosim.batch.mapseg.segment_map`, then the ``max_segments`` segments nearest to
   the SDC, kept in map order; per lane segment the signal state of its lane at every window step.
4. **Prompts** (optional, :class:`prosim.prompts.ScenePrompts` or None per scene).

``A`` and ``S`` are the largest counts in the batch (or the caps with ``fixed_size=True``).
"""

from __future__ import annotations

import re
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from prosim.batch.batch import SceneBatch
from prosim.batch.config import AgentCap, BatchConfig
from prosim.batch.mapseg import MapSegments, nearest_segments, segment_map
from prosim.batch.tokens import is_lane_token
from prosim.errors import ConfigError, PromptValidationError, SceneValidationError
from prosim.scene.scene import RoadMap, Scene

#: action tag vocabulary: ``SceneBatch.action`` holds an index into this tuple
ACTION_TAGS: tuple[str, ...] = (
    "Accelerate",
    "Decelerate",
    "KeepSpeed",
    "Stopping",
    "Parked",
    "LeftTurn",
    "RightTurn",
    "Straight",
    "LeftLaneChange",
    "RightLaneChange",
    "KeepLane",
)
_ACTION_ID = {t.lower(): i for i, t in enumerate(ACTION_TAGS)}
#: interaction tag vocabulary: ``SceneBatch.interaction`` holds an index into this tuple (the
#: :class:`prosim.prompts.InteractionType` values in their declaration order)
INTERACTION_TAGS: tuple[str, ...] = (
    "Following",
    "ParallelDriving",
    "Merging",
    "ByPassing",
    "Yielding",
    "Overtakes",
    "CutsIn",
)
_INTERACTION_ID = {t: i for i, t in enumerate(INTERACTION_TAGS)}
_TEXT_REF = re.compile(r"<A_?(\d+)>|<ego>")

_SEGMENT_CACHE: weakref.WeakKeyDictionary[RoadMap, dict[tuple[int, float], MapSegments]] = (
    weakref.WeakKeyDictionary()
)


def window_steps(scene: Scene, config: BatchConfig) -> tuple[np.ndarray, np.ndarray]:
    """Source step of every window step ``[T]`` int64 and whether it lies inside the source ``[T]``."""
    steps = scene.current_index - (config.history_steps - 1) + np.arange(config.num_steps, dtype=np.int64)
    inside = (steps >= 0) & (steps < scene.num_steps)
    return steps, inside


def _nearest_valid_step(valid: np.ndarray, ref: int) -> tuple[np.ndarray, np.ndarray]:
    """Per row of ``valid`` ``[A, T]``: the valid column nearest to ``ref`` (ties: earlier) and whether any."""
    t = valid.shape[1]
    cost = np.abs(np.arange(t) - ref) * 2 + (np.arange(t) > ref)
    cost = np.where(valid, cost[None, :], np.iinfo(np.int64).max)
    return cost.argmin(axis=1), np.asarray(valid.any(axis=1))


def select_agents(scene: Scene, config: BatchConfig, required: Sequence[int] = ()) -> np.ndarray:
    """Scene agent indices for the batch slots, SDC first (see the module docstring).

    Raises :class:`ConfigError` naming the scene and both numbers when its agents to simulate exceed
    ``max_sim_agents`` (or, with ``fixed_size`` and ``agent_cap = CONTEXT``, ``max_agents``), or when its
    required agents exceed ``max_agents`` with ``agent_cap = ALL``.
    """
    steps, inside = window_steps(scene, config)
    a = scene.num_agents
    valid = np.zeros((a, config.num_steps), bool)
    valid[:, inside] = scene.agents.valid[:, steps[inside]]
    ref = config.history_steps - 1
    nearest, any_valid = _nearest_valid_step(valid, ref)
    src_step = np.clip(steps[nearest], 0, scene.num_steps - 1)
    pos = scene.agents.position[np.arange(a), src_step, :2].astype(np.float64)
    sdc = scene.sdc_index
    sdc_xy = pos[sdc] if any_valid[sdc] else np.zeros(2)
    dist = np.where(any_valid, np.linalg.norm(pos - sdc_xy, axis=1), np.inf)
    # tiers: SDC; tracks_to_predict and prompted agents; agents valid at the current step (the ones
    # a policy can drive); agents valid only elsewhere in the window (log context). Then by distance.
    priority = np.where(valid[:, ref], 2, 3).astype(np.int64)
    priority[np.asarray(scene.tracks_to_predict, np.int64)] = 1
    if len(required):
        priority[np.asarray(list(required), np.int64)] = 1
    priority[sdc] = 0
    keep = (priority < 3) | any_valid
    order = np.lexsort((np.arange(a), dist, priority))
    order = order[keep[order]]
    n_required = int((priority < 2).sum())
    n_sim = int((priority < 3).sum())
    if config.max_sim_agents is not None and n_sim > config.max_sim_agents:
        raise ConfigError(
            f"scene {scene.scenario_id!r} has {n_sim} agents to simulate (SDC, tracks_to_predict, prompted and "
            f"valid at the current step) but max_sim_agents is {config.max_sim_agents}",
            field="BatchConfig.max_sim_agents",
        )
    if config.agent_cap is AgentCap.ALL:
        if n_required > config.max_agents:
            raise ConfigError(
                f"scene {scene.scenario_id!r} needs {n_required} agents (SDC, tracks_to_predict and prompted "
                f"agents) but max_agents is {config.max_agents}",
                field="BatchConfig.max_agents",
            )
        return order[: config.max_agents]
    if config.fixed_size and n_sim > config.max_agents:
        raise ConfigError(
            f"scene {scene.scenario_id!r} has {n_sim} agents to simulate (SDC, tracks_to_predict, prompted and "
            f"valid at the current step) but fixed_size pads to max_agents = {config.max_agents}",
            field="BatchConfig.max_agents",
        )
    return order[: max(n_sim, config.max_agents)]


def scene_segments(scene: Scene, config: BatchConfig) -> MapSegments:
    """The scene's map segments (memoised per map and resampling setting), nearest ``max_segments``."""
    key = (config.segment_points, float(config.segment_spacing))
    per_map = _SEGMENT_CACHE.setdefault(scene.map, {})
    segments = per_map.get(key)
    if segments is None:
        segments = segment_map(scene.map, config.segment_points, config.segment_spacing)
        per_map[key] = segments
    sdc = scene.sdc_index
    ci = scene.current_index
    if scene.agents.valid[sdc, ci]:
        xy = scene.agents.position[sdc, ci, :2]
    else:
        idx, ok = _nearest_valid_step(scene.agents.valid[sdc : sdc + 1], ci)
        xy = scene.agents.position[sdc, int(idx[0]), :2] if ok[0] else np.zeros(2, np.float32)
    return nearest_segments(segments, xy, config.max_segments)


# --------------------------------------------------------------------------- prompts
@dataclass
class _PromptArrays:
    goal: np.ndarray
    goal_mask: np.ndarray
    sketch: np.ndarray
    sketch_mask: np.ndarray
    action: np.ndarray
    action_time: np.ndarray
    action_mask: np.ndarray
    text: str | None = None
    text_slots: list[int] | None = None


def _enum_text(value: Any) -> str:
    return str(getattr(value, "value", value))


def prompted_agents(scene: Scene, prompts: Any) -> list[int]:
    """Scene agent indices that ``prompts`` (a ``ScenePrompts``) names: per-agent prompts,
    interactions and ``<A_i>`` references in the text. The agents a schedule entry or a trigger names
    are not among them, so the slots (and the per-slot sampling noise) of a rollout do not depend on
    its prompt changes; they are simulated when valid at the current step (every such agent has a slot
    unless ``BatchConfig.agent_cap`` is ``ALL``)."""
    if prompts is None:
        return []
    out: list[int] = []
    for ap in getattr(prompts, "agents", None) or []:
        out.append(_agent_index(scene, ap.agent, "agents"))
    for k, inter in enumerate(getattr(prompts, "interactions", None) or []):
        for agent in inter.agents:
            out.append(_agent_index(scene, agent, f"interactions[{k}].agents"))
    text = getattr(prompts, "text", None)
    if text:
        for m in _TEXT_REF.finditer(text):
            if m.group(1) is not None:
                i = int(m.group(1))
                if i >= scene.num_agents:
                    raise PromptValidationError(
                        f"text names <A_{i}> but the scene has {scene.num_agents} agents", field="text"
                    )
                out.append(i)
    return sorted(set(out))


def _agent_index(scene: Scene, agent: Any, field: str) -> int:
    try:
        return scene.agents.index_of(str(agent))
    except SceneValidationError:
        raise PromptValidationError(
            f"unknown agent id {agent!r}; not in scene {scene.scenario_id!r}", field=field
        ) from None


def _resample_sketch(points: np.ndarray, n: int) -> np.ndarray:
    """At most ``n`` points along ``points`` ``[k, 2]``, equally spaced in arc length, ends kept."""
    if len(points) <= n:
        return points
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return points[:n]
    target = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(target, s, points[:, 0]), np.interp(target, s, points[:, 1])], axis=1)


def encode_agent_prompts(prompts: Any, config: BatchConfig, field: str = "agents[0]") -> _PromptArrays:
    """One agent's goal / sketch / action tags (an ``AgentPrompts``) as the arrays of one batch slot:
    goal ``[3]`` (x, y, t), goal_mask ``[]``, sketch ``[Ns, 2]`` + mask ``[Ns]`` (resampled to at most
    ``Ns`` points), action ``[Na]`` ids + action_time ``[Na, 2]`` + mask ``[Na]``; times as given.
    ``field`` prefixes the error fields (too many tags, unknown tag)."""
    ns, na = config.max_sketch_points, config.max_actions
    out = _PromptArrays(
        np.zeros(3, np.float32),
        np.zeros((), bool),
        np.zeros((ns, 2), np.float32),
        np.zeros(ns, bool),
        np.zeros(na, np.int64),
        np.zeros((na, 2), np.float32),
        np.zeros(na, bool),
    )
    ap = prompts
    if ap.goal is not None:
        out.goal[:] = (ap.goal.x, ap.goal.y, ap.goal.t)
        out.goal_mask[()] = True
    if ap.sketch is not None and len(ap.sketch.points):
        pts = _resample_sketch(np.asarray(ap.sketch.points, np.float64).reshape(-1, 2), ns)
        out.sketch[: len(pts)] = pts
        out.sketch_mask[: len(pts)] = True
    actions = list(getattr(ap, "actions", None) or [])
    if len(actions) > na:
        raise PromptValidationError(
            f"agent {ap.agent!r} has {len(actions)} action tags; max_actions is {na}",
            field=f"{field}.actions",
        )
    for j, act in enumerate(actions):
        tag = _enum_text(act.tag)
        if tag.lower() not in _ACTION_ID:
            raise PromptValidationError(
                f"unknown action tag {tag!r}; expected one of {list(ACTION_TAGS)}",
                field=f"{field}.actions[{j}].tag",
            )
        out.action[j] = _ACTION_ID[tag.lower()]
        out.action_time[j] = (act.t_start, act.t_end)
        out.action_mask[j] = True
    return out


def _encode_prompts(scene: Scene, prompts: Any, slots: np.ndarray, config: BatchConfig) -> _PromptArrays:
    a = len(slots)
    ns, na = config.max_sketch_points, config.max_actions
    out = _PromptArrays(
        np.zeros((a, 3), np.float32),
        np.zeros(a, bool),
        np.zeros((a, ns, 2), np.float32),
        np.zeros((a, ns), bool),
        np.zeros((a, na), np.int64),
        np.zeros((a, na, 2), np.float32),
        np.zeros((a, na), bool),
    )
    if prompts is None:
        return out
    validate = getattr(prompts, "validate_for", None)
    if callable(validate):
        validate(scene, horizon=config.future_steps * scene.dt)
    slot_of = {int(idx): k for k, idx in enumerate(slots)}
    for n, ap in enumerate(getattr(prompts, "agents", None) or []):
        k = slot_of[_agent_index(scene, ap.agent, f"agents[{n}].agent")]
        enc = encode_agent_prompts(ap, config, f"agents[{n}]")
        out.goal[k], out.goal_mask[k] = enc.goal, enc.goal_mask
        out.sketch[k], out.sketch_mask[k] = enc.sketch, enc.sketch_mask
        out.action[k], out.action_time[k], out.action_mask[k] = enc.action, enc.action_time, enc.action_mask
    text = getattr(prompts, "text", None)
    if text is not None:
        slots_named: list[int] = []

        def repl(m: re.Match[str]) -> str:
            if m.group(1) is None:  # <ego>
                slots_named.append(0)
                return m.group(0)
            slot = slot_of[int(m.group(1))]
            slots_named.append(slot)
            return f"<A_{slot}>"

        out.text = _TEXT_REF.sub(repl, text)
        out.text_slots = slots_named
    return out


def _encode_interactions(
    scene: Scene, prompts: Any, slots: np.ndarray
) -> list[tuple[int, int, int, float, float]]:
    """``(tag id, slot a, slot b, t_start, t_end)`` for every interaction of ``prompts``."""
    out: list[tuple[int, int, int, float, float]] = []
    if prompts is None:
        return out
    slot_of = {int(idx): k for k, idx in enumerate(slots)}
    for n, it in enumerate(getattr(prompts, "interactions", None) or []):
        tag = _enum_text(it.tag)
        if tag not in _INTERACTION_ID:
            raise PromptValidationError(
                f"unknown interaction tag {tag!r}; expected one of {list(INTERACTION_TAGS)}",
                field=f"interactions[{n}].tag",
            )
        a, b = (slot_of[_agent_index(scene, x, f"interactions[{n}].agents")] for x in it.agents)
        out.append((_INTERACTION_ID[tag], a, b, float(it.t_start), float(it.t_end)))
    return out


# --------------------------------------------------------------------------- collate
def collate(
    scenes: Sequence[Scene], prompts: Sequence[Any] | None = None, config: BatchConfig = BatchConfig()
) -> SceneBatch:
    """Collate ``scenes`` (with optional per-scene ``prompts``, None entries allowed) into a batch.

    Args:
        scenes: ``B`` >= 1 scenes.
        prompts: None or ``B`` ``ScenePrompts`` / None.
        config: :class:`BatchConfig`.

    Returns:
        :class:`SceneBatch` on the CPU (see its docstring for shapes, units and the frame).
    """
    scenes = list(scenes)
    b = len(scenes)
    if b == 0:
        raise ConfigError("collate needs at least one scene", field="scenes")
    if prompts is not None and len(prompts) != b:
        raise ConfigError(f"got {len(prompts)} prompts for {b} scenes", field="prompts")
    per_prompt = list(prompts) if prompts is not None else [None] * b
    for i, scene in enumerate(scenes[1:], 1):  # one batch, one time window
        if abs(float(scene.dt) - float(scenes[0].dt)) > 1e-6:
            raise SceneValidationError(
                f"scene {i} ({scene.scenario_id}) has dt {scene.dt} s but scene 0 has "
                f"{scenes[0].dt} s; a batch has one time step",
                field="dt",
            )
    t = config.num_steps
    p = config.segment_points

    slots = [select_agents(s, config, prompted_agents(s, pr)) for s, pr in zip(scenes, per_prompt)]
    segs = [scene_segments(s, config) for s in scenes]
    a = config.max_agents if config.fixed_size else max(len(x) for x in slots)
    n_seg = config.max_segments if config.fixed_size else max(1, max(g.num_segments for g in segs))
    ns, na = config.max_sketch_points, config.max_actions

    agent_pos = np.zeros((b, a, t, 2), np.float32)
    agent_heading = np.zeros((b, a, t), np.float32)
    agent_vel = np.zeros((b, a, t, 2), np.float32)
    agent_valid = np.zeros((b, a, t), bool)
    agent_size = np.zeros((b, a, 3), np.float32)
    agent_type = np.zeros((b, a), np.int64)
    agent_mask = np.zeros((b, a), bool)
    agent_index = np.full((b, a), -1, np.int64)
    agent_predict = np.zeros((b, a), bool)
    map_points = np.zeros((b, n_seg, p, 2), np.float32)
    map_point_mask = np.zeros((b, n_seg, p), bool)
    map_type = np.zeros((b, n_seg), np.int64)
    map_mask = np.zeros((b, n_seg), bool)
    map_feature_index = np.full((b, n_seg), -1, np.int64)
    map_signal = np.zeros((b, n_seg, t), np.int8)
    goal = np.zeros((b, a, 3), np.float32)
    goal_mask = np.zeros((b, a), bool)
    sketch = np.zeros((b, a, ns, 2), np.float32)
    sketch_mask = np.zeros((b, a, ns), bool)
    action = np.zeros((b, a, na), np.int64)
    action_time = np.zeros((b, a, na, 2), np.float32)
    action_mask = np.zeros((b, a, na), bool)
    origin = np.zeros((b, 3), np.float64)
    dt = np.zeros(b, np.float32)
    source_step = np.full((b, t), -1, np.int64)
    texts: list[str | None] = []
    text_slots: list[list[int]] = []
    inters: list[list[tuple[int, int, int, float, float]]] = []

    for i, (scene, sel, seg, pr) in enumerate(zip(scenes, slots, segs, per_prompt)):
        steps, inside = window_steps(scene, config)
        cols = np.flatnonzero(inside)
        src = steps[inside]
        k = len(sel)
        ag = scene.agents
        ix = np.ix_(sel, src)
        agent_pos[i, :k][:, cols] = ag.position[ix][..., :2]
        agent_heading[i, :k][:, cols] = ag.heading[ix]
        agent_vel[i, :k][:, cols] = ag.velocity[ix]
        agent_valid[i, :k][:, cols] = ag.valid[ix]
        near, ok = _nearest_valid_step(ag.valid[sel], scene.current_index)
        agent_size[i, :k] = np.where(ok[:, None], ag.size[sel, near], 0.0)
        agent_type[i, :k] = ag.types[sel]
        agent_mask[i, :k] = True
        agent_index[i, :k] = sel
        agent_predict[i, :k] = np.isin(sel, scene.tracks_to_predict)
        source_step[i, cols] = src

        m = seg.num_segments
        map_points[i, :m] = seg.points
        map_point_mask[i, :m] = seg.point_mask
        map_type[i, :m] = seg.token_type
        map_mask[i, :m] = True
        map_feature_index[i, :m] = seg.feature_index
        sig = scene.signals
        if sig.num_lanes and m:
            row_of = np.full(scene.map.num_features, -1, np.int64)
            known = sig.lane_index >= 0
            row_of[sig.lane_index[known]] = np.flatnonzero(known)
            rows = np.where(is_lane_token(seg.token_type), row_of[seg.feature_index], -1)
            has = np.flatnonzero(rows >= 0)
            if has.size and cols.size:
                map_signal[i, has[:, None], cols[None, :]] = sig.states[rows[has][:, None], src[None, :]]

        enc = _encode_prompts(scene, pr, sel, config)
        goal[i, :k], goal_mask[i, :k] = enc.goal, enc.goal_mask
        sketch[i, :k], sketch_mask[i, :k] = enc.sketch, enc.sketch_mask
        action[i, :k], action_time[i, :k], action_mask[i, :k] = enc.action, enc.action_time, enc.action_mask
        texts.append(enc.text)
        text_slots.append(enc.text_slots or [])
        inters.append(_encode_interactions(scene, pr, sel))
        origin[i] = scene.frame.origin
        dt[i] = scene.dt

    ni = max((len(x) for x in inters), default=0)
    interaction = np.zeros((b, ni), np.int64)
    interaction_slots = np.zeros((b, ni, 2), np.int64)
    interaction_time = np.zeros((b, ni, 2), np.float32)
    interaction_mask = np.zeros((b, ni), bool)
    for i, found in enumerate(inters):
        for j, (tag, sa, sb, t0, t1) in enumerate(found):
            interaction[i, j], interaction_slots[i, j] = tag, (sa, sb)
            interaction_time[i, j], interaction_mask[i, j] = (t0, t1), True
    t_ = torch.from_numpy
    return SceneBatch(
        agent_pos=t_(agent_pos),
        agent_heading=t_(agent_heading),
        agent_vel=t_(agent_vel),
        agent_valid=t_(agent_valid),
        agent_size=t_(agent_size),
        agent_type=t_(agent_type),
        agent_mask=t_(agent_mask),
        agent_index=t_(agent_index),
        agent_predict=t_(agent_predict),
        sdc_slot=torch.zeros(b, dtype=torch.int64),
        map_points=t_(map_points),
        map_point_mask=t_(map_point_mask),
        map_type=t_(map_type),
        map_mask=t_(map_mask),
        map_feature_index=t_(map_feature_index),
        map_signal=t_(map_signal),
        goal=t_(goal),
        goal_mask=t_(goal_mask),
        sketch=t_(sketch),
        sketch_mask=t_(sketch_mask),
        action=t_(action),
        action_time=t_(action_time),
        action_mask=t_(action_mask),
        origin=t_(origin),
        dt=t_(dt),
        source_step=t_(source_step),
        window=config.window(float(scenes[0].dt)),
        scenario_ids=[s.scenario_id for s in scenes],
        text=texts,
        text_agent_slots=text_slots,
        interaction=t_(interaction),
        interaction_slots=t_(interaction_slots),
        interaction_time=t_(interaction_time),
        interaction_mask=t_(interaction_mask),
    )
