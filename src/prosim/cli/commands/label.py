"""``prosim label DATASET --out DIR``: ProSim-Instruct labels (goals, sketches, tags, text) for a dataset."""

from __future__ import annotations

import argparse
import json
import logging
import sys

from prosim.errors import ProsimError
from prosim.labels.dataset import DEFAULT_SHARD_SIZE, bench_labeling, label_dataset
from prosim.labels.labeler import LabelConfig, TextMode

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "label",
        help="label every scene of a dataset with ProSim-Instruct prompts",
        description=(
            "Label every scene of DATASET (a native cache from `prosim convert`, or any format prosim reads) "
            "with goal points, route sketches, action tags, interaction tags and text, from the ground-truth "
            "trajectories (paper Section 5 / Appendix B). Output: DIR/shards/labels-*.jsonl (one prompt JSON "
            "per scene) and DIR/index.json (scenario ids and byte offsets), read with "
            "prosim.labels.LabelStore. Parallel (--workers), atomic per shard, and resumable: rerun the same "
            "command after an interruption. --bench measures labeling throughput instead (scenes/s per core)."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "dataset", metavar="DATASET", help="scene source: native cache dir or any supported file/dir"
    )
    parser.add_argument("--out", "-o", metavar="DIR", help="output directory, required unless --bench")
    parser.add_argument(
        "--workers", "-j", type=int, default=1, metavar="N", help="processes (0 = one per CPU)"
    )
    parser.add_argument(
        "--format", "-f", default=None, metavar="F", help="force this reader (None: detect it)"
    )
    parser.add_argument(
        "--shard-size", type=int, default=DEFAULT_SHARD_SIZE, metavar="K", help="scenes per shard"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed for sketch noise/subsets and text choices")
    parser.add_argument("--horizon", type=float, default=8.0, metavar="S", help="label horizon in seconds")
    parser.add_argument(
        "--text",
        choices=[m.value for m in TextMode],
        default=TextMode.TEMPLATE.value,
        help="scene text: none, offline templates, or an OpenAI-compatible LLM server",
    )
    parser.add_argument(
        "--llm-url",
        default="http://127.0.0.1:8080",
        metavar="URL",
        help="base URL of the OpenAI-compatible server (POST URL/v1/chat/completions)",
    )
    parser.add_argument("--llm-model", default="local", metavar="NAME", help="model name sent to the server")
    parser.add_argument(
        "--limit", type=int, default=None, metavar="N", help="only the first N scenes (None: all)"
    )
    parser.add_argument(
        "--bench",
        action="store_true",
        help="measure single-process labeling throughput on the first --limit (default 50) scenes",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    config = LabelConfig(
        seed=args.seed,
        horizon_s=args.horizon,
        text=TextMode(args.text),
        llm_base_url=args.llm_url,
        llm_model=args.llm_model,
    )
    if args.bench:
        r = bench_labeling(args.dataset, format=args.format, config=config, limit=args.limit or 50)
        sys.stdout.write(json.dumps({k: round(v, 4) for k, v in r.items()}) + "\n")
        sys.stdout.write(
            f"{r['scenes_per_s_per_core']:.1f} scenes/s per core "
            f"({int(r['scenes'])} scenes, {r['mean_agents']:.0f} agents on average, text={args.text})\n"
        )
        return 0
    if not args.out:
        raise ProsimError("--out DIR is required (or pass --bench)", field="--out")
    if args.shard_size < 1:
        raise ProsimError(f"--shard-size must be >= 1, got {args.shard_size}", field="--shard-size")
    res = label_dataset(
        args.dataset,
        args.out,
        format=args.format,
        config=config,
        workers=args.workers,
        shard_size=args.shard_size,
        limit=args.limit,
        progress=not args.no_progress,
    )
    note = f", {res.errors} failed (see index.json)" if res.errors else ""
    again = f", {res.resumed_shards} shards already done" if res.resumed_shards else ""
    sys.stdout.write(f"{res.out_dir}: labeled {res.num_scenes} scenes in {res.seconds:.1f} s{again}{note}\n")
    return 0
