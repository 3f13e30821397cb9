"""``prosim inspect PATH... [--json]``: one line (or JSON object) per scene."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Iterator
from typing import Any

from prosim.errors import ProsimError
from prosim.io.cache import NativeDataset, expand_sources
from prosim.io.registry import open_source

_MAP_COLUMNS = (
    ("lane", "LANE"),
    ("road_line", "LINE"),
    ("road_edge", "EDGE"),
    ("crosswalk", "XWALK"),
    ("speed_bump", "BUMP"),
    ("driveway", "DRIVE"),
    ("stop_sign", "STOP"),
)
_TYPE_COLUMNS = (("vehicle", "VEH"), ("pedestrian", "PED"), ("cyclist", "CYC"), ("other", "OTH"))


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "inspect",
        help="print per-scene facts (agents, timing, map, signals)",
        description=(
            "Print one line per scene of every PATH (a scene file, a dataset directory, or a directory "
            "searched for scene files): scenario_id (null where the source has none), format, agent "
            "counts by type, num_steps, dt, current_index, SDC id, map elements by type and the number "
            "of lanes with traffic-signal states. With --json, one JSON object per line."
        ),
    )
    parser.add_argument("paths", nargs="+", metavar="PATH", help="scene files or directories")
    parser.add_argument("--json", action="store_true", help="one JSON object per scene (JSON Lines)")
    parser.add_argument("--format", "-f", default=None, metavar="F", help="force this reader for every PATH")
    parser.set_defaults(func=run)


def scene_records(paths: list[str], format: str | None = None) -> Iterator[dict[str, Any]]:
    """The inspect record of every scene: ``Scene.summary()`` plus ``reader`` and ``index``."""
    for path, fmt in expand_sources(paths, format):
        reader = open_source(path, fmt)
        for file, why in getattr(reader, "skipped", ()):
            print(f"prosim inspect: note: skipped {file}: {why}", file=sys.stderr)
        if isinstance(reader, NativeDataset):  # summaries are stored: no scene needs loading
            summaries = reader.summaries()
        else:
            summaries = (reader.load(i).summary() for i in range(len(reader)))
        for i, summary in enumerate(summaries):
            yield {"source": str(path), "reader": fmt, "index": i, **summary}


def _row(rec: dict[str, Any]) -> list[str]:
    types = rec["agents_by_type"]
    row = [
        str(rec["scenario_id"]) if rec["scenario_id"] is not None else "-",
        rec["format"],
        str(rec["num_agents"]),
    ]
    row += [str(types.get(k, 0)) for k, _ in _TYPE_COLUMNS]
    row += [str(rec["num_steps"]), f"{rec['dt']:g}", str(rec["current_index"]), str(rec["sdc_id"])]
    row += [str(rec["map_features"].get(k, 0)) for k, _ in _MAP_COLUMNS]
    where = rec["record"] if rec.get("record") is not None else rec["index"]
    row += [str(rec["lanes_with_signal_states"]), f"{rec.get('path') or rec['source']}#{where}"]
    if rec["incomplete"]:
        row[-1] += "  INCOMPLETE: " + "; ".join(rec["incomplete"])
    return row


HEADER = (
    ["SCENARIO_ID", "FORMAT", "AGENTS"]
    + [h for _, h in _TYPE_COLUMNS]
    + ["STEPS", "DT", "CUR", "SDC"]
    + [h for _, h in _MAP_COLUMNS]
    + ["SIGNALS", "SOURCE"]
)
#: Columns of text (ids, names): left-aligned whatever their values look like (a hex scenario id such as
#: ``1c365f15b70ebdbf`` or a numeric SDC id is still an id). Every other column is a number, right-aligned.
TEXT_COLUMNS = frozenset({"SCENARIO_ID", "FORMAT", "SDC", "SOURCE"})


def format_table(rows: list[list[str]]) -> list[str]:
    """The readable table: :data:`HEADER` then ``rows``, columns two spaces apart; text columns
    (:data:`TEXT_COLUMNS`) left-aligned, numbers right-aligned, the last column (SOURCE) unpadded."""
    widths = [max(len(r[c]) for r in [HEADER] + rows) for c in range(len(HEADER) - 1)]
    left = [h in TEXT_COLUMNS for h in HEADER]
    return [
        "  ".join(v.ljust(w) if is_text else v.rjust(w) for v, w, is_text in zip(r, widths, left))
        + "  "
        + r[-1]
        for r in [HEADER] + rows
    ]


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args, sys.stdout)
    except BrokenPipeError:  # e.g. `prosim inspect ... | head`: stop quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except OSError as err:  # an unreadable file: one line, exit 2
        raise ProsimError(f"{err.strerror or err}", path=err.filename) from err


def _run(args: argparse.Namespace, out: Any) -> int:
    if args.json:
        for rec in scene_records(args.paths, args.format):
            out.write(json.dumps(rec) + "\n")
            out.flush()
        return 0
    rows = [_row(rec) for rec in scene_records(args.paths, args.format)]
    for line in format_table(rows):
        out.write(line + "\n")
    out.write(f"{len(rows)} scene{'s' if len(rows) != 1 else ''}\n")
    return 0
