"""``prosim convert SRC... --out DIR``: build a native cache for fast training reads."""

from __future__ import annotations

import argparse
import logging
import sys

from prosim.errors import ProsimError
from prosim.io.cache import DEFAULT_SHARD_SIZE, ErrorPolicy, NativeDataset, convert

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "convert",
        help="convert scenes of any supported format into a native cache",
        description=(
            "Convert every scene of SRC (files or directories in any supported format: WOMD Scenario "
            "TFRecords, WOMD tf.Example, trajdata caches, ScenarioNet pickles, GPUDrive JSON, AV2, or a "
            "native cache) into a sharded native cache at DIR, loadable with prosim.io.cache.NativeDataset or "
            "any command that takes a scene path. A directory no reader recognises is searched for "
            "scene files. Writes are atomic; rerunning the same command after an interruption resumes it "
            "and gives the same bytes as an uninterrupted run."
        ),
    )
    parser.add_argument("sources", nargs="+", metavar="SRC", help="scene files or directories")
    parser.add_argument("--out", "-o", required=True, metavar="DIR", help="output cache directory")
    parser.add_argument(
        "--workers",
        "-j",
        type=int,
        default=1,
        metavar="N",
        help="parallel parsing processes, 0 = one per CPU (default: 1)",
    )
    parser.add_argument(
        "--format",
        "-f",
        default=None,
        metavar="F",
        help="force this reader for every SRC (default: detect per path)",
    )
    parser.add_argument(
        "--shard-size",
        type=int,
        default=DEFAULT_SHARD_SIZE,
        metavar="K",
        help=f"scenes per shard (default: {DEFAULT_SHARD_SIZE})",
    )
    parser.add_argument(
        "--on-error",
        choices=[p.value for p in ErrorPolicy],
        default=ErrorPolicy.RAISE.value,
        help="stop at a scene that fails to parse, or skip it and list it in manifest.json (default: raise)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        out = convert(
            args.sources,
            args.out,
            workers=args.workers,
            progress=not args.no_progress,
            format=args.format,
            shard_size=args.shard_size,
            on_error=args.on_error,
        )
    except OSError as err:  # unwritable --out, full disk, unreadable source: one line, exit 2
        raise ProsimError(f"{err.strerror or err}", path=err.filename) from err
    ds = NativeDataset(out, verify=False)
    skipped = len(ds.manifest.get("skipped", []))
    note = f", skipped {skipped} (see manifest.json)" if skipped else ""
    sys.stdout.write(f"{out}: {len(ds)} scenes in {len(ds.manifest['shards'])} shards{note}\n")
    return 0
