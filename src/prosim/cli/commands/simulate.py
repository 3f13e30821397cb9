"""``prosim simulate``: closed-loop rollouts of one scene with optional prompts, saved as ``.npz``.

The output is a :class:`prosim.sim.Rollout` file (format ``prosim.rollout`` v1; every key, shape,
dtype, unit and frame is listed in :mod:`prosim.sim.rollout` and in ``docs/USAGE.md``) and loads back
with ``prosim.sim.Rollout.load(path)``. Prompts use the :mod:`prosim.prompts` schema (JSON or YAML).
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Any

from prosim.errors import ConfigError

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "simulate",
        help="roll out a scene in closed loop (model or baseline) and save the rollout .npz",
        description="Roll out one scene M times in closed loop with a ProSim checkpoint or a baseline, "
        "optionally prompted, and save a prosim.rollout .npz (load it back with "
        "prosim.sim.Rollout.load). A bad prompt or unknown agent is a one-line error naming "
        "the field (exit code 2).",
        epilog="examples:\n  prosim simulate --scene embedded#3 --model idm --out r.npz --video r.mp4\n"
        "  prosim simulate --scene data/womd.tfrecord#1a2b3c --prompts p.json --model ckpt.safetensors "
        "--rollouts 8 --out r.npz\n"
        "  prosim simulate --prompts examples/scenarios/cut_in.json --out r.npz   (the file names its scene)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--scene",
        default=None,
        help="PATH[#scenario_id|#index] in any format prosim reads, or embedded[#i] (default: the scene the "
        "--prompts file names)",
    )
    parser.add_argument(
        "--prompts", type=Path, default=None, help="prompts file (.json/.yaml, prosim.prompts schema)"
    )
    parser.add_argument(
        "--model",
        default="default",
        help="checkpoint (.safetensors or a run dir), default / prosim (the packaged checkpoint), "
        "untrained, or a baseline: log-replay, const-velocity, idm (default: default)",
    )
    parser.add_argument("--rollouts", type=int, default=1, help="rollouts M per scene (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="rollout seed (default 0)")
    parser.add_argument("--steps", type=int, default=80, help="future steps to simulate (default 80 = 8 s)")
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    parser.add_argument(
        "--collision-guard",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="turn the model's collision guard on or off (default: the model's own setting; the shipped "
        "model's is on)",
    )
    parser.add_argument(
        "--road-guard",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="turn the model's road guard (steer plans back onto the road) on or off (default: the model's "
        "own setting)",
    )
    parser.add_argument(
        "--forward-only",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="keep the model's vehicles from starting to reverse, or let them (default: the model's own "
        "setting; the shipped model's is on)",
    )
    parser.add_argument("--out", type=Path, required=True, help="output rollout file (.npz)")
    parser.add_argument(
        "--video", type=Path, default=None, help="also write rollout 0 as a video (.mp4 or .gif)"
    )
    parser.set_defaults(func=run)


def _text_reading_line(reading: Any) -> str:
    """How the model read the prompts' text: for a model with ``text.interpret`` set (``reading``, a
    :class:`~prosim.labels.text.TextReading`), which sentences the grammar (and the free-wording reader) turned into tags and
    which reach the model through its text module only; None = through the text module alone."""
    if reading is None:
        return "text: read by the model's text module only"
    unread = [ln for ln, tags in reading.lines if tags is None]
    out = f"text: {reading.parsed} of {reading.sentences} sentence(s) read as tags by {reading.reader}"
    if unread:
        quoted = "; ".join(repr(ln.strip()[:80]) for ln in unread[:3]) + (" ..." if len(unread) > 3 else "")
        out += f"; through the text module only: {quoted}"
    return out


def run(args: argparse.Namespace) -> int:
    import prosim.api as ps
    from prosim.prompts import load_prompts
    from prosim.sim import SimConfig, Simulator

    if args.out.suffix.lower() != ".npz":
        raise ConfigError(f"--out must end in .npz, got {args.out}", field="out")
    if args.video is not None and args.video.suffix.lower() not in (".mp4", ".gif"):
        raise ConfigError(f"--video must end in .mp4 or .gif, got {args.video}", field="video")
    if not 1 <= args.rollouts <= 1024:
        raise ConfigError(f"--rollouts must be in 1..1024, got {args.rollouts}", field="rollouts")
    t0 = time.perf_counter()
    prompts = None
    if args.scene is None:
        if args.prompts is None:
            raise ConfigError("give --scene, or a --prompts file that names its scene", field="scene")
        scene, prompts = ps.load_scenario(args.prompts, future_steps=args.steps)
    else:
        scene = ps.load_scene(args.scene)
    if args.prompts is not None and prompts is None:
        prompts = load_prompts(args.prompts)
        try:
            prompts = prompts.validate_for(scene, horizon=args.steps * scene.dt)
        except Exception as err:  # add the file to the one-line error
            from prosim.errors import ProsimError

            if isinstance(err, ProsimError):
                raise err.with_context(path=args.prompts) from None
            raise
    policy, info = ps.load_policy(args.model, device=args.device, seed=args.seed)
    if prompts is not None and not info.follows_prompts:
        log.warning("%s: the prompts are validated but not used", info.label)
    sim = Simulator(
        policy,
        SimConfig(
            device=args.device,
            future_steps=args.steps,
            collision_guard=args.collision_guard,
            road_guard=args.road_guard,
            forward_only=args.forward_only,
        ),
    )
    rollout = sim.rollout(
        [scene],
        None if prompts is None else [ps.usable_prompts(prompts, info)],
        num_rollouts=args.rollouts,
        seed=args.seed,
    )
    rollout.save(args.out)
    if prompts is not None and prompts.text and info.follows_prompts and info.supports_text:
        print(_text_reading_line(sim.last_text_readings[0] if sim.last_text_readings else None))
    for event in sim.last_prompt_events:
        what = f"trigger {event.name!r}" if event.name else event.source
        print(f"prompts: {what} took effect at {event.step * scene.dt:g} s (rollout {event.row})")
    live = scene.agents.valid[:, scene.current_index]
    slots = rollout.agent_index[0]
    simulated = int(live[slots[slots >= 0]].sum())  # every agent valid at the current step has a slot
    print(
        f"rollout: {args.out} ({rollout.num_rollouts} x {rollout.num_agents} agents x {rollout.num_steps} steps, "
        f"{simulated} of {int(live.sum())} agents valid at the current step simulated, policy: {info.label})"
    )
    if args.video is not None:
        ps.render(scene, rollout, prompts, args.video, title=info.label)
        print(f"video:   {args.video}")
    log.info("simulate took %.1f s", time.perf_counter() - t0)
    return 0
