"""A rollout as a :class:`~prosim.scene.Scene`: the log's history, then the simulated future.

:func:`rollout_scene` is what ``prosim export`` writes to other simulators' formats: steps
``0 .. current_index`` are the scene's log; steps ``current_index + 1 .. current_index + T`` are rollout
``m`` of scene ``b``. Agents the rollout simulates take their simulated pose, velocity and height (their box
size stays the one at the current step, as in WOSAC); every other agent (not valid at the current step, or
left out by the agent cap) is invalid in the future, since the simulation never had it; an agent that is then
valid at no step at all (it would only have appeared in the log's future) is left out of the scene.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from prosim.errors import FormatError
from prosim.scene import Scene, make_scene


def rollout_scene(rollout: Any, b: int, m: int, scene: Scene, where: str | None = None) -> Scene:
    """Scene ``b`` of ``rollout`` with rollout ``m`` as its future (source frame kept, same origin).

    Raises :class:`FormatError` naming ``where`` when the rollout is not of this scene (scenario id, origin,
    current step or agent ids differ) or ``m`` / ``b`` is out of range.
    """
    sid = scene.scenario_id or f"scene{b}"
    if not 0 <= b < rollout.num_scenes:
        raise FormatError(
            f"scene index {b} outside the rollout's {rollout.num_scenes} scenes", path=where, field="scene"
        )
    if not 0 <= m < rollout.num_rollouts:
        raise FormatError(
            f"rollout index {m} outside the rollout's {rollout.num_rollouts} rollouts",
            path=where,
            field="rollout",
        )
    rid = str(rollout.scenario_ids[b])
    if rid and scene.scenario_id and rid != scene.scenario_id:
        raise FormatError(
            f"the rollout is of scenario {rid!r}, not {scene.scenario_id!r}", path=where, field="scenario_ids"
        )
    if int(rollout.current_index[b]) != scene.current_index:
        raise FormatError(
            f"scenario {sid}: the rollout starts after step {int(rollout.current_index[b])}, the scene's "
            f"current step is {scene.current_index}",
            path=where,
            field="current_index",
        )
    if not np.allclose(np.asarray(rollout.origin[b]), np.asarray(scene.frame.origin), atol=1e-3):
        raise FormatError(
            f"scenario {sid}: the rollout's frame origin {np.asarray(rollout.origin[b]).tolist()} is not "
            f"the scene's {list(scene.frame.origin)}",
            path=where,
            field="origin",
        )
    ci, t = scene.current_index, int(rollout.num_steps)
    n_steps = ci + 1 + t
    ag = scene.agents
    a = ag.num_agents
    origin = np.asarray(scene.frame.origin, dtype=np.float64)
    pos = np.zeros((a, n_steps, 3))
    head = np.zeros((a, n_steps))
    vel = np.zeros((a, n_steps, 2))
    size = np.zeros((a, n_steps, 3))
    valid = np.zeros((a, n_steps), bool)
    hist = ag.valid[:, : ci + 1]
    pos[:, : ci + 1] = np.where(hist[..., None], ag.position[:, : ci + 1] + origin, 0.0)
    head[:, : ci + 1] = ag.heading[:, : ci + 1]
    vel[:, : ci + 1] = ag.velocity[:, : ci + 1]
    size[:, : ci + 1] = ag.size[:, : ci + 1]
    valid[:, : ci + 1] = hist
    index = np.asarray(rollout.agent_index[b])
    mask = np.asarray(rollout.agent_mask[b])
    ids = np.asarray(rollout.agent_ids[b])
    for k in np.flatnonzero(mask & (index >= 0)):
        i = int(index[k])
        if i >= a or (str(ids[k]) and str(ids[k]) != ag.ids[i]):
            raise FormatError(
                f"scenario {sid}: rollout slot {k} is agent {str(ids[k])!r}, which the scene does not "
                f"have at index {i}",
                path=where,
                field=f"agent_ids[{b}]",
            )
        v = np.asarray(rollout.valid[b, m, k], dtype=bool)
        fut = slice(ci + 1, n_steps)
        xyz = np.concatenate([rollout.position[b, m, k], rollout.z[b, m, k][:, None]], -1).astype(np.float64)
        pos[i, fut] = np.where(v[:, None], xyz + origin, 0.0)
        head[i, fut] = np.where(v, rollout.heading[b, m, k], 0.0)
        vel[i, fut] = np.where(v[:, None], rollout.velocity[b, m, k], 0.0)
        size[i, fut] = np.where(v[:, None], ag.size[i, ci], 0.0)
        valid[i, fut] = v
    sig = scene.signals
    states = None
    if sig.num_lanes:
        states = np.zeros((sig.num_lanes, n_steps), np.int8)
        keep = min(n_steps, sig.states.shape[1])
        states[:, :keep] = sig.states[:, :keep]  # the log's lights (the simulator replays them)
    from prosim.scene.build import MapBuilder

    mb = MapBuilder()
    rm = scene.map
    for f in range(rm.num_features):
        mb.add(
            int(rm.feature_ids[f]),
            rm.kinds[f],
            rm.polyline(f).astype(np.float64) + origin,
            subtype=int(rm.subtypes[f]),
            speed_limit=float(rm.speed_limit[f]),
        )
    for (s, d), r in zip(rm.edges, rm.edge_relations):
        mb.connect(int(rm.feature_ids[s]), int(rm.feature_ids[d]), r)
    keep = np.flatnonzero(valid.any(axis=1))
    new_index = {int(i): k for k, i in enumerate(keep)}
    return make_scene(
        scenario_id=scene.scenario_id,
        agent_ids=[ag.ids[i] for i in keep],
        agent_types=ag.types[keep],
        position=pos[keep],
        heading=head[keep],
        velocity=vel[keep],
        size=size[keep],
        valid=valid[keep],
        current_index=ci,
        sdc_index=new_index[scene.sdc_index],
        source=scene.source,
        frame_name=scene.frame.name,
        map_builder=mb,
        signal_lane_ids=sig.lane_ids if sig.num_lanes else None,
        signal_states=states,
        signal_stop_points=(sig.stop_points.astype(np.float64) + origin) if sig.num_lanes else None,
        tracks_to_predict=[new_index[int(i)] for i in scene.tracks_to_predict if int(i) in new_index],
        objects_of_interest=[new_index[int(i)] for i in scene.objects_of_interest if int(i) in new_index],
        dt=scene.dt,
        origin=origin,
        incomplete=scene.incomplete,
    )
