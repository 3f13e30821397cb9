"""``prosim synth``: generate scenes with Eclipse SUMO into a native cache, or print corpus statistics."""

from __future__ import annotations

import argparse
import json
import logging
import os

from prosim.errors import ProsimError

log = logging.getLogger(__name__)

_DESCRIPTION = """\
Generate realistic multi-agent scenes with Eclipse SUMO (needs `pip install prosim[sumo]`) and write
them into a native cache that every other command reads like WOMD. Each simulation draws a network
template (signalised 4-way intersection with turn pockets, T-junction with stop / all-way stop /
signal / priority control, arterial or highway with an on-ramp merge, netgenerate grid / spider /
random), sidewalks, crosswalks, bike lanes and kerbside parking, mixed traffic (cars, trucks, buses,
motorcycles, cyclists, pedestrians, parked cars) and driver types (speed factor, sigma, tau, LC2013 or
sublane SL2015), and yields several 9.1 s scenes at 10 Hz (current_index 10).

The same --seed gives bit-identical scenes whatever --workers is. Rerunning an interrupted command
with the same arguments resumes it (complete shards are kept).

  prosim synth --n 200 --out synth_cache --seed 1 --workers 2
  prosim synth --n 50 --out merges --kinds merge,tjunction
  prosim synth --n 400 --out events --seed 21 --events   # hard stops, brisk lane changes, joggers
  prosim synth --stats synth_cache
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "synth",
        help="generate scenes with SUMO, or print corpus statistics",
        description=_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--n", type=int, default=None, metavar="N", help="number of scenes to generate")
    p.add_argument("--out", metavar="DIR", help="output native-cache directory (created; resumed if present)")
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    p.add_argument(
        "--workers", type=int, default=1, help="parallel SUMO processes (default 1; 0 = all cores)"
    )
    p.add_argument(
        "--kinds",
        nargs="+",
        default=None,
        metavar="KIND",
        help="network templates to use in turn: intersection tjunction merge grid spider random "
        "(space- or comma-separated; default all)",
    )
    p.add_argument("--windows", type=int, default=4, help="scenes (9.1 s windows) per simulation (default 4)")
    p.add_argument("--warmup", type=float, default=100.0, help="simulated seconds before the first window")
    p.add_argument(
        "--radius", type=float, default=120.0, help="record agents within this many metres of the SDC"
    )
    p.add_argument(
        "--events",
        action="store_true",
        help="inject scripted manoeuvres into each simulation: hard stops (4.5-8 m/s^2), brisk lane changes "
        "(1.2-2.5 s) and jogging pedestrians (2-3.5 m/s) near each window's SDC, the behaviour triggered AV-test "
        "prompts ask for and plain SUMO driving rarely shows (scene ids get '-events')",
    )
    p.add_argument("--shard-size", type=int, default=64, help="scenes per cache shard (default 64)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--stats",
        metavar="DIR",
        default=None,
        help="print behaviour statistics of the scenes in DIR (any readable source) and exit",
    )
    p.add_argument("--limit", type=int, default=None, help="with --stats: only the first N scenes")
    p.add_argument("--json", action="store_true", help="with --stats: print JSON")
    p.add_argument(
        "--check",
        action="store_true",
        help="with --stats: exit 1 unless every behaviour is present, fewer than 1%% of vehicle "
        "agent-steps overlap another vehicle by > 0.5 m^2, no vehicle heading changes by "
        "more than 0.35 rad in one step and no vehicle decelerates harder than 12 m/s^2 between two steps",
    )
    p.set_defaults(func=run)


def _stats(args: argparse.Namespace) -> int:
    from prosim.io import open_source
    from prosim.synth.record import MAX_VEHICLE_DECEL
    from prosim.synth.stats import corpus_stats, format_stats

    reader = open_source(args.stats)
    n = len(reader) if args.limit is None else min(len(reader), max(0, args.limit))
    stats = corpus_stats(reader.load(i) for i in range(n))
    print(json.dumps(stats.as_dict(), indent=2) if args.json else format_stats(stats))
    if args.check:
        problems = [f"missing {m}" for m in stats.missing_behaviours()]
        if stats.overlap_rate >= 0.01:
            problems.append(f"overlap rate {100 * stats.overlap_rate:.2f}% >= 1%")
        if stats.max_vehicle_heading_step > 0.35:
            problems.append(f"vehicle heading step {stats.max_vehicle_heading_step:.3f} rad > 0.35")
        if stats.accel_range[0] < -MAX_VEHICLE_DECEL:
            problems.append(
                f"vehicle deceleration {-stats.accel_range[0]:.1f} m/s^2 > {MAX_VEHICLE_DECEL:g} (stopped dead)"
            )
        if problems:
            log.error("corpus check failed: %s", "; ".join(problems))
            print("check failed: " + "; ".join(problems))
            return 1
        print("check passed")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.stats is not None:
        return _stats(args)
    if args.n is None or args.out is None:
        raise ProsimError("expected --n N and --out DIR (or --stats DIR)", field="--n/--out")
    if args.n < 1:
        raise ProsimError(f"--n must be >= 1, got {args.n}", field="--n")
    if args.windows < 1:
        raise ProsimError(f"--windows must be >= 1, got {args.windows}", field="--windows")
    if args.workers < 0:
        raise ProsimError(f"--workers must be >= 0, got {args.workers}", field="--workers")
    from prosim.synth.generate import SynthConfig, parse_kinds, synthesize_to_cache
    from prosim.synth.record import EventConfig, RecordConfig
    from prosim.synth.sumo_env import sumo_home

    sumo_home()  # a clear error when SUMO is missing
    workers = args.workers or (os.cpu_count() or 1)
    config = SynthConfig(
        seed=args.seed,
        kinds=parse_kinds(args.kinds),
        record=RecordConfig(warmup_s=args.warmup, windows=args.windows, radius=args.radius),
        events=EventConfig() if args.events else None,
    )
    report = synthesize_to_cache(
        args.n, args.out, config, workers=workers, shard_size=args.shard_size, progress=not args.no_progress
    )
    print(
        f"wrote {report.scenes} scenes to {args.out} ({report.resumed} resumed, {report.jobs} simulations, "
        f"{report.seconds:.1f} s, {report.scenes_per_hour:.0f} scenes/h with {workers} worker(s))"
    )
    return 0
