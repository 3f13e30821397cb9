"""``prosim bench-data``: scenes/s for parsing each source format vs loading from the native cache."""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

from prosim.errors import ProsimError
from prosim.io.cache import NativeDataset, convert, expand_sources
from prosim.io.registry import open_source
from prosim.utils.data import test_data_root

log = logging.getLogger(__name__)

#: the data-root subfolders searched, in report order
DATA_DIRS = ("womd", "prosim_demo", "scenarionet", "gpudrive_json", "av2")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "bench-data",
        help="benchmark source parsing vs native-cache loading (scenes/s)",
        description=(
            "For every source format found under the data root (womd, prosim_demo, scenarionet, "
            "gpudrive_json, av2), measure scenes/s for parsing the scenes from their source files (opening "
            "each source and loading every scene) and for loading the same scenes from a native cache "
            "built in a temporary directory. Each measurement does one warm-up pass, then --repeats timed "
            "passes, and reports the median. Also measures prosim.batch.collate throughput."
        ),
    )
    parser.add_argument(
        "--data", default=None, metavar="DIR", help="data root (default: $PROSIM_TEST_DATA or ../shared/data)"
    )
    parser.add_argument(
        "--repeats", type=int, default=5, metavar="N", help="timed passes per measurement (default: 5)"
    )
    parser.add_argument(
        "--min-time",
        type=float,
        default=0.2,
        metavar="S",
        help="each timed pass repeats the scene list until it lasts at least S seconds (default: 0.2)",
    )
    parser.add_argument("--no-collate", action="store_true", help="skip the collate measurement")
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object")
    parser.set_defaults(func=run)


def _timed_passes(fn: Any, num_scenes: int, repeats: int, min_time: float) -> dict[str, float]:
    """Warm up with one call of ``fn`` (which handles ``num_scenes`` scenes), then time ``repeats``
    passes (each ``k`` calls, ``k`` chosen so a pass lasts >= ``min_time``); median scenes/s."""
    t0 = time.perf_counter()
    fn()
    once = max(time.perf_counter() - t0, 1e-9)
    k = max(1, int(min_time / once + 0.999))
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(k):
            fn()
        rates.append(k * num_scenes / (time.perf_counter() - t0))
    return {
        "scenes_per_s": statistics.median(rates),
        "min": min(rates),
        "max": max(rates),
        "calls_per_pass": k,
    }


def _loadavg() -> list[float] | None:
    """1/5/15-minute load averages (None where the OS has none): benchmark numbers need the context."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def bench(data_root: Path, repeats: int = 5, min_time: float = 0.2, collate: bool = True) -> dict[str, Any]:
    """Run the benchmark; returns ``{"formats": {fmt: {...}}, "collate": {...}, "machine": {...}}``."""
    if not data_root.is_dir():
        raise ProsimError("data root not found (pass --data or set PROSIM_TEST_DATA)", path=data_root)
    by_format: dict[str, list[Path]] = defaultdict(list)
    for sub in DATA_DIRS:
        d = data_root / sub
        if not d.exists():
            continue
        for path, fmt in expand_sources([d]):
            by_format[fmt].append(path)
    if not by_format:
        raise ProsimError(f"no scene sources found under {', '.join(DATA_DIRS)}", path=data_root)
    results: dict[str, Any] = {}
    all_cached: list[Any] = []
    with tempfile.TemporaryDirectory(prefix="prosim-bench-") as tmp:
        for fmt, paths in by_format.items():
            counts = [len(open_source(p, fmt)) for p in paths]
            n = sum(counts)
            if n == 0:
                continue

            def parse(paths: list[Path] = paths, fmt: str = fmt) -> None:
                for p in paths:
                    reader = open_source(p, fmt)
                    for i in range(len(reader)):
                        reader.load(i)

            log.info("bench-data: %s, %d scenes in %d sources", fmt, n, len(paths))
            parse_r = _timed_passes(parse, n, repeats, min_time)
            out = convert(paths, Path(tmp) / fmt, progress=False, format=fmt)
            ds = NativeDataset(out)

            def load(ds: NativeDataset = ds) -> None:
                for i in range(len(ds)):
                    ds.load(i)

            load_r = _timed_passes(load, n, repeats, min_time)
            size = sum(int(s["bytes"]) for s in ds.manifest["shards"])
            results[fmt] = {
                "num_scenes": n,
                "num_sources": len(paths),
                "parse": parse_r,
                "cache_load": load_r,
                "speedup": load_r["scenes_per_s"] / parse_r["scenes_per_s"],
                "cache_mb_per_scene": size / n / 1e6,
            }
            all_cached.extend(ds.load(i) for i in range(len(ds)))
        report: dict[str, Any] = {
            "data_root": str(data_root),
            "repeats": repeats,
            "formats": results,
            "machine": {
                "python": platform.python_version(),
                "cpus": os.cpu_count(),
                "platform": platform.platform(),
                "load_average": _loadavg(),
            },
        }
        if collate and all_cached:
            from prosim.batch import build
            from prosim.batch import collate as collate_fn

            scenes = all_cached

            def run_collate() -> None:
                build._SEGMENT_CACHE.clear()  # measure the map resampling too
                for k in range(0, len(scenes), 8):
                    collate_fn(scenes[k : k + 8])

            report["collate"] = {
                "num_scenes": len(scenes),
                "batch_size": 8,
                **_timed_passes(run_collate, len(scenes), repeats, min_time),
            }
    return report


def _table(report: dict[str, Any]) -> str:
    load = report["machine"].get("load_average")
    title = (
        f"data root: {report['data_root']}  (median of {report['repeats']} timed passes after a warm-up; "
        f"{report['machine']['cpus']} CPUs, load average {load[0] if load else 'n/a'})"
    )
    lines = [
        title,
        f"{'FORMAT':<14}{'SCENES':>7}{'PARSE scenes/s':>16}{'CACHE scenes/s':>16}{'SPEEDUP':>9}{'MB/scene':>10}",
    ]
    for fmt, r in report["formats"].items():
        lines.append(
            f"{fmt:<14}{r['num_scenes']:>7}{r['parse']['scenes_per_s']:>16.1f}"
            f"{r['cache_load']['scenes_per_s']:>16.1f}{r['speedup']:>8.1f}x{r['cache_mb_per_scene']:>10.2f}"
        )
    if "collate" in report:
        c = report["collate"]
        lines.append(
            f"collate (batches of {c['batch_size']}, {c['num_scenes']} scenes, map resampling included): "
            f"{c['scenes_per_s']:.1f} scenes/s"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if args.repeats < 1:
        raise ProsimError("--repeats must be >= 1", field="repeats")
    root = Path(args.data) if args.data else test_data_root()
    report = bench(root, repeats=args.repeats, min_time=args.min_time, collate=not args.no_collate)
    sys.stdout.write((json.dumps(report, indent=1) if args.json else _table(report)) + "\n")
    return 0
