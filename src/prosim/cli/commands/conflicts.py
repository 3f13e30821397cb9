"""``prosim conflicts``: which prompt type a model follows when two disagree (:mod:`prosim.eval.conflicts`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from prosim.errors import ConfigError

DEFAULT_SCENES = "embedded#2,embedded#8,embedded#13,embedded#14"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "conflicts",
        help="benchmark conflicting prompt pairs (goal vs sketch, sketch vs action, goal vs action, action vs text)",
        description="Give agents two prompts that disagree (one from the logged future, one from an "
        "alternative future), swap them, and report which prompt type the rollouts follow, as a Markdown "
        "table (see prosim.eval.conflicts).",
        epilog="example:\n  prosim conflicts --model default --out conflicts.md",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--model", default="default", help="checkpoint or policy spec (default: default)")
    parser.add_argument(
        "--scenes", default=DEFAULT_SCENES, help=f"comma-separated scene specs (default {DEFAULT_SCENES})"
    )
    parser.add_argument("--agents", type=int, default=6, help="agents with a conflict per scene (default 6)")
    parser.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    parser.add_argument("--out", type=Path, default=None, help="write the Markdown table here (.md)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import prosim.api as ps
    from prosim.eval.conflicts import ConflictConfig, conflict_benchmark
    from prosim.utils.atomic import atomic_write_text

    if args.agents < 1:
        raise ConfigError(f"--agents must be >= 1, got {args.agents}", field="agents")
    if args.out is not None and args.out.suffix.lower() != ".md":
        raise ConfigError(f"--out must end in .md, got {args.out}", field="out")
    scenes = [ps.load_scene(s.strip()) for s in args.scenes.split(",") if s.strip()]
    if not scenes:
        raise ConfigError("no scenes given", field="scenes")
    policy, info = ps.load_policy(args.model, device=args.device, seed=args.seed)
    report = conflict_benchmark(
        policy,
        scenes,
        ConflictConfig(agents_per_scene=args.agents, seed=args.seed),
        supports_text=info.supports_text,
        label=info.label,
    )
    text = report.markdown()
    if args.out is not None:
        atomic_write_text(args.out, text)
    print(text, end="")
    return 0
