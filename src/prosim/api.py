"""The few-lines Python API: load a scene, prompt it, roll it out, render it.

.. code-block:: python

    import prosim.api as ps

    scene = ps.load_scene("embedded#2")                # or "path/to/womd.tfrecord#<scenario_id>"
    prompts = ps.prompts(scene, goals={"A3": (40.0, -2.0)}, actions={"A5": [("Decelerate", 0, 4)]},
                         text="<A3> overtakes <ego>.")
    sim = ps.simulator("idm")                          # or a checkpoint path, "default", "log-replay" ...
    rollout = sim.rollout([scene], [prompts], num_rollouts=2, seed=0)
    ps.render(scene, rollout, prompts, "out.mp4")      # .mp4 / .gif video or .png strip

Everything here is a thin layer over :mod:`prosim.io`, :mod:`prosim.prompts`, :mod:`prosim.sim`
and :mod:`prosim.viz.render`; the CLI commands (``demo``, ``simulate``, ``serve``) and the Gymnasium
env use the same helpers, so the shell, Python and the browser behave identically.

Policies (:func:`load_policy`) come from the one registry, :mod:`prosim.policies`: ``"default"`` /
``"prosim"`` (the packaged checkpoint, see :func:`default_checkpoint`), a ``.safetensors`` checkpoint path
(or a training run directory with ``model.safetensors``), ``"untrained"`` (a freshly initialised model, for
smoke tests only), or a baseline: ``"log-replay"``, ``"const-velocity"``, ``"idm"``.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from prosim import policies as registry
from prosim.errors import PromptValidationError, ProsimError
from prosim.policies import MODEL_ENV, Baseline, PolicyInfo, default_checkpoint, models_dir
from prosim.scene import Scene

__all__ = [
    "EMBEDDED",
    "MODEL_ENV",
    "Baseline",
    "PolicyInfo",
    "agent_index",
    "default_checkpoint",
    "load_policy",
    "load_scenario",
    "load_scene",
    "models_dir",
    "prompts",
    "render",
    "simulator",
    "trajectories",
    "usable_prompts",
]

log = logging.getLogger(__name__)

EMBEDDED = "embedded"
_AGENT_KEY = re.compile(r"^(?:<)?A_?(\d+)(?:>)?$")


# ---------------------------------------------------------------------------------------- scenes
def load_scene(spec: str | os.PathLike[str]) -> Scene:
    """Load one scene.

    ``spec`` is ``PATH``, ``PATH#scenario_id`` or ``PATH#index`` for any format prosim reads
    (:func:`prosim.io.load_scene`), or ``embedded`` / ``embedded#i`` / ``embedded#scenario_id`` for the
    SUMO scenes shipped inside the package (no data needed).
    """
    text = str(spec)
    if text == EMBEDDED or text.startswith(EMBEDDED + "#"):
        from prosim.synth.embedded import embedded_scenes

        ds = embedded_scenes()
        frag = text.partition("#")[2]
        if not frag:
            return ds.load(0)
        if frag.isdigit():
            if int(frag) >= len(ds):
                raise ProsimError(
                    f"scene index {frag} is out of range; the embedded set has {len(ds)} scenes",
                    path=EMBEDDED,
                    field="scene",
                )
            return ds.load(int(frag))
        return ds.find(frag)
    from prosim.io import load_scene as _load

    return _load(text)


def load_scenario(path: str | os.PathLike[str], future_steps: int | None = None) -> tuple[Scene, Any]:
    """A prompt file that names its scene (``"scene": "embedded#2"``) as ``(scene, prompts)``, the
    prompts validated against the scene over ``future_steps`` steps (default: the schema's 8 s).

    A relative scene path is resolved against the prompt file's folder. Errors name the file and the
    field (``scene`` when the file names none)."""
    from prosim.prompts import DEFAULT_HORIZON_S, load_prompts

    p = Path(path)
    prompts_ = load_prompts(p)
    if not prompts_.scene:
        raise PromptValidationError(
            'the prompt file names no scene; add "scene": "embedded#i" or "PATH#scenario_id"',
            path=p,
            field="scene",
        )
    spec = prompts_.scene
    if not (spec == EMBEDDED or spec.startswith(EMBEDDED + "#")):
        file_part, sep, frag = spec.partition("#")
        fp = Path(file_part)
        if not fp.is_absolute():
            spec = str(p.parent / fp) + sep + frag
    try:
        scene = load_scene(spec)
        horizon = DEFAULT_HORIZON_S if future_steps is None else future_steps * scene.dt
        return scene, prompts_.validate_for(scene, horizon=horizon)
    except ProsimError as err:
        raise err.with_context(path=p) from None


def agent_index(scene: Scene, key: str | int) -> int:
    """Index in ``scene.agents`` of ``key``: an agent id, ``"A3"`` / ``"<A_3>"`` / ``3``, or ``"ego"``."""
    if isinstance(key, (int, np.integer)):
        i = int(key)
    else:
        k = str(key).strip()
        if k in scene.agents.ids:
            return scene.agents.ids.index(k)
        if k.lower() in ("ego", "<ego>", "sdc"):
            return int(scene.sdc_index)
        match = _AGENT_KEY.match(k)
        if match is None:
            raise PromptValidationError(
                f"unknown agent {k!r} in scene {scene.scenario_id}; expected an agent id, 'A<i>' or 'ego'",
                field="agent",
            )
        i = int(match.group(1))
    if not 0 <= i < scene.num_agents:
        raise PromptValidationError(
            f"agent index {i} is out of range; scene {scene.scenario_id} has {scene.num_agents} agents",
            field="agent",
        )
    return i


def prompts(
    scene: Scene,
    goals: Mapping[str | int, Sequence[float]] | None = None,
    sketches: Mapping[str | int, Sequence[Sequence[float]]] | None = None,
    actions: Mapping[str | int, Sequence[tuple[str, float, float]]] | None = None,
    text: str | None = None,
    horizon: float = 8.0,
) -> Any:
    """Build and validate a :class:`prosim.prompts.ScenePrompts` for ``scene``.

    Args:
        goals: agent -> ``(x, y)`` or ``(x, y, t)`` (scene frame, metres; ``t`` seconds, default the horizon).
        sketches: agent -> ``[(x, y), ...]`` route sketch points (scene frame).
        actions: agent -> ``[(tag, t_start, t_end), ...]`` with :class:`prosim.prompts.ActionType` names.
        text: free text; ``<A_i>`` names ``scene.agents[i]``, ``<ego>`` the SDC.
        Agents are named as in :func:`agent_index`.
    """
    from prosim.prompts import ActionTag, AgentPrompts, GoalPoint, RouteSketch, ScenePrompts

    per: dict[int, dict[str, Any]] = {}
    for i, xy in (goals or {}).items():
        v = [float(x) for x in xy]
        if len(v) not in (2, 3):
            raise PromptValidationError(
                f"goal of {i!r} has {len(v)} numbers; expected (x, y) or (x, y, t)", field="goal"
            )
        per.setdefault(agent_index(scene, i), {})["goal"] = GoalPoint(
            x=v[0], y=v[1], t=v[2] if len(v) == 3 else horizon
        )
    for i, pts in (sketches or {}).items():
        per.setdefault(agent_index(scene, i), {})["sketch"] = RouteSketch(
            points=[tuple(map(float, p[:2])) for p in pts]
        )
    for i, tags in (actions or {}).items():
        per.setdefault(agent_index(scene, i), {})["actions"] = [
            ActionTag(tag=t, t_start=a, t_end=b) for t, a, b in tags
        ]
    agents = [AgentPrompts(agent=scene.agents.ids[i], **fields) for i, fields in sorted(per.items())]
    out = ScenePrompts(scenario_id=scene.scenario_id, agents=agents, text=text or None)
    return out.validate_for(scene, horizon=horizon)


# ---------------------------------------------------------------------------------------- policies
def load_policy(
    spec: str | os.PathLike[str] = "default", device: str = "cpu", seed: int = 0
) -> tuple[Any, PolicyInfo]:
    """Resolve a policy spec to ``(policy, PolicyInfo)`` through the one registry
    (:func:`prosim.policies.load_policy`; the names are listed there).

    ``"default"`` / ``"prosim"`` without an installed checkpoint raises :class:`ConfigError` (callers such
    as ``prosim demo`` decide on a clearly labelled fallback). ``seed`` seeds the initial weights of
    ``"untrained"``.
    """
    return registry.load_policy(spec, device=device, seed=seed)


def simulator(spec: str | os.PathLike[str] = "default", device: str = "cpu", **sim_fields: Any) -> Any:
    """A :class:`prosim.sim.Simulator` over :func:`load_policy` ``(spec)``; ``sim_fields`` go to ``SimConfig``."""
    from prosim.sim import SimConfig, Simulator

    policy, info = load_policy(spec, device=device)
    sim = Simulator(policy, SimConfig(device=device, **sim_fields))
    sim.info = info  # type: ignore[attr-defined]
    return sim


def usable_prompts(prompts_: Any | None, info: PolicyInfo) -> Any | None:
    """Drop the text of ``prompts_`` when the policy has no text module (logged), so a model without
    one still follows the other prompts. Baselines get the prompts unchanged (they ignore them)."""
    if (
        prompts_ is None
        or not info.follows_prompts
        or info.supports_text
        or not getattr(prompts_, "text", None)
    ):
        return prompts_
    log.warning("%s has no text module: the text prompt is shown but not used", info.label)
    return prompts_.model_copy(update={"text": None})


# ---------------------------------------------------------------------------------------- rendering
def trajectories(scene: Scene, rollout: Any, b: int = 0, m: int = 0) -> Any:
    """:class:`prosim.viz.render.Trajectories` of rollout ``m`` of scene ``b`` (log history + simulated future)."""
    from prosim.viz.render import Trajectories

    return Trajectories.from_future(
        scene, rollout.position[b, m], rollout.heading[b, m], rollout.valid[b, m], rollout.agent_index[b]
    )


def render(
    scene: Scene,
    rollout: Any | None,
    prompts_: Any | None,
    path: str | os.PathLike[str],
    m: int = 0,
    title: str | None = None,
    **kwargs: Any,
) -> Path:
    """Render rollout ``m`` of ``scene`` (scene 0 of ``rollout``) with its prompts drawn.

    ``path`` ending in ``.mp4`` / ``.gif`` writes a video, ``.png`` a strip of four steps
    (current, +2.5 s, +5 s, end). ``rollout=None`` renders the log.
    """
    from prosim.viz.render import write_strip, write_video

    traj = None if rollout is None else trajectories(scene, rollout, 0, m)
    target = Path(path)
    if target.suffix.lower() == ".png":
        return write_strip(scene, target, traj, prompts_, title=title, **kwargs)
    return write_video(scene, target, traj, prompts_, title=title, **kwargs)
