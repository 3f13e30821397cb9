"""``prosim demo``: prompt an embedded scene with every modality, roll it out, write a video and a strip.

No arguments, no data, no network. What it does:

1. loads an embedded SUMO scene (``--scene``, default ``embedded#0``, a signalised intersection);
2. labels the scene's log with the ProSim-Instruct labeler and takes real prompts from it for four
   nearby moving agents: a goal point, a route sketch, action tags with time ranges, and one text
   sentence naming an agent as ``<A_i>``;
3. rolls the scene out in closed loop with the default model (``--model``; when no trained checkpoint
   is installed it falls back to the IDM baseline and says so in the log, the title and the summary);
4. writes ``demo.mp4`` (or ``--gif``), ``demo_strip.png``, ``prompts.json`` and ``rollout.npz`` into
   ``--out`` and prints their paths.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from prosim.errors import ConfigError
from prosim.scene import AgentType, Scene

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "demo",
        help="prompt an embedded scene, roll it out and write a video + PNG strip (offline)",
        description="Load an embedded SUMO scene and the default model, prompt several agents with a goal, "
        "a route sketch, action tags and text, roll out in closed loop, and write a video "
        "(MP4, or GIF) and a PNG strip with the prompts drawn. Needs no data and no network.",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("prosim_demo_out"),
        help="output directory (default: ./prosim_demo_out)",
    )
    parser.add_argument(
        "--scene",
        default="embedded#0",
        help="scene spec: embedded#i, or PATH[#scenario_id] (default: embedded#0, an intersection)",
    )
    parser.add_argument(
        "--model",
        default="default",
        help="default (the packaged checkpoint; IDM baseline if none is installed), a "
        "checkpoint path, untrained, idm, const-velocity or log-replay",
    )
    parser.add_argument("--seed", type=int, default=0, help="rollout seed (default 0)")
    parser.add_argument("--gif", action="store_true", help="write demo.gif instead of demo.mp4")
    parser.add_argument("--fps", type=int, default=10, help="video frames per second (default 10)")
    parser.set_defaults(func=run)


def _speed(scene: Scene) -> np.ndarray:
    ci = scene.current_index
    return np.linalg.norm(scene.agents.velocity[:, ci, :2], axis=-1)


def pick_agents(scene: Scene, count: int = 4) -> list[int]:
    """The ``count`` moving vehicles/cyclists nearest to the SDC (not the SDC), valid now and at the end."""
    ci = scene.current_index
    ag = scene.agents
    ok = ag.valid[:, ci] & ag.valid[:, -1] & (_speed(scene) > 1.0)
    ok &= np.isin(ag.types, [int(AgentType.VEHICLE), int(AgentType.CYCLIST)])
    ok[scene.sdc_index] = False
    cand = np.flatnonzero(ok)
    dist = np.linalg.norm(ag.position[cand, ci, :2] - ag.position[scene.sdc_index, ci, :2], axis=-1)
    return [int(i) for i in cand[np.argsort(dist)][:count]]


def demo_prompts(scene: Scene, seed: int = 0) -> Any:
    """Prompts for :func:`pick_agents`: goal, sketch, two action tags, one text sentence (from the labeler)."""
    from prosim.labels import LabelConfig, label_scene
    from prosim.prompts import AgentPrompts, ScenePrompts

    chosen = pick_agents(scene)
    if len(chosen) < 4:
        raise ConfigError(
            f"scene {scene.scenario_id} has only {len(chosen)} moving agents near the SDC; the demo "
            "needs 4 (pick another --scene)",
            field="scene",
        )
    labels = label_scene(scene, LabelConfig(seed=seed))
    by_id = {p.agent: p for p in labels.agents}
    ids = [scene.agents.ids[i] for i in chosen]
    g, s, a, t = (by_id.get(i) for i in ids)
    if g is None or g.goal is None or s is None or s.sketch is None or a is None or not a.actions:
        raise ConfigError(
            f"the labeler gave no goal/sketch/actions for the demo agents of {scene.scenario_id}",
            field="scene",
        )
    tags = sorted(a.actions, key=lambda x: (x.tag.group, -(x.t_end - x.t_start)))
    seen: set[str] = set()
    keep = []
    for tag in tags:  # one tag per group (longitudinal / lateral / ...), at most two
        if tag.tag.group not in seen and len(keep) < 2:
            seen.add(tag.tag.group)
            keep.append(tag)
    agents = [
        AgentPrompts(agent=ids[0], goal=g.goal),
        AgentPrompts(agent=ids[1], sketch=s.sketch),
        AgentPrompts(agent=ids[2], actions=keep),
    ]
    ref = f"<A_{chosen[3]}>"
    sentence = None
    for line in (labels.text or "").splitlines():
        norm = line.replace("<A_", "<A")
        if f"<A{chosen[3]}>" in norm and norm.count("<") == 1:
            sentence = norm.replace(f"<A{chosen[3]}>", ref)
            break
    if sentence is None:
        phrases = {
            "LeftLaneChange": "changes to the left lane",
            "RightLaneChange": "changes to the right lane",
            "KeepLane": "keeps its lane",
            "Accelerate": "speeds up",
            "Decelerate": "slows down",
            "KeepSpeed": "keeps its speed",
            "LeftTurn": "turns left",
            "RightTurn": "turns right",
        }
        tags_t = [x for x in (t.actions if t is not None else ()) if x.tag.value in phrases]
        what = phrases[tags_t[0].tag.value] if tags_t else "keeps its lane"
        sentence = f"{ref} {what}."
    out = ScenePrompts(scenario_id=scene.scenario_id, agents=agents, text=sentence)
    return out.validate_for(scene)


def run(args: argparse.Namespace) -> int:
    import prosim.api as ps
    from prosim.policies import is_shipped
    from prosim.prompts import save_prompts
    from prosim.sim import SimConfig, Simulator

    t0 = time.perf_counter()
    if args.fps < 1 or args.fps > 60:
        raise ConfigError(f"--fps must be in 1..60, got {args.fps}", field="fps")
    scene = ps.load_scene(args.scene)
    prompts = demo_prompts(scene, args.seed)
    try:
        policy, info = ps.load_policy(args.model, seed=args.seed)
    except ConfigError:
        if not is_shipped(args.model):
            raise
        log.warning(
            "no trained checkpoint is installed: falling back to the IDM baseline, which does NOT follow "
            "prompts (they are drawn only). Install one in %s or set $%s.",
            ps.models_dir(),
            ps.MODEL_ENV,
        )
        policy, info = ps.load_policy("idm")
        info = dataclasses.replace(
            info,
            spec=args.model,
            label="IDM baseline: no trained checkpoint installed, prompts drawn but not followed",
        )
    sim = Simulator(policy, SimConfig())
    rollout = sim.rollout([scene], [ps.usable_prompts(prompts, info)], num_rollouts=1, seed=args.seed)
    t_sim = time.perf_counter() - t0
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    video = out / ("demo.gif" if args.gif else "demo.mp4")
    strip = out / "demo_strip.png"
    ps.render(scene, rollout, prompts, strip, title=info.label, figsize=(5.0, 5.0), dpi=80)
    ps.render(scene, rollout, prompts, video, title=info.label, fps=args.fps, figsize=(6.0, 6.0), dpi=80)
    save_prompts(prompts, out / "prompts.json")
    rollout.save(out / "rollout.npz")
    wall = time.perf_counter() - t0
    print(f"prosim demo: scene {scene.scenario_id}, policy: {info.label}")
    print(
        "prompted agents: "
        + ", ".join(f"<A_{scene.agents.index_of(p.agent)}> ({p.agent})" for p in prompts.agents)
        + f"; text: {prompts.text}"
    )
    print(f"video:   {video}")
    print(f"strip:   {strip}")
    print(f"prompts: {out / 'prompts.json'}")
    print(f"rollout: {out / 'rollout.npz'}")
    print(f"took {wall:.1f} s (rollout {t_sim:.1f} s)")
    return 0
