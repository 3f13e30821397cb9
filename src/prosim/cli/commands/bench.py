"""``prosim bench``: rollout latency of the ProSim model in the layout of the paper's Tables A2-A4."""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys

from prosim.errors import ConfigError
from prosim.utils.atomic import atomic_write_text


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "bench",
        help="benchmark 8 s closed-loop rollouts (latency, FLOPs, memory)",
        description=(
            "Time full 8 s (80-step) closed-loop rollouts of the paper-sized ProSim model (D=128, 6 encoder "
            "layers, 8 heads, K=32, k=10; untrained weights: latency does not depend on them) over batch "
            "size 1/4/8/16 x agents 16/32/64/128/192/256 x {unconditional, prompts, prompts+text} x prompt "
            "quantity 25-100%, plus a target row (batch 1, unconditional, ~60 agents and ~1500 map "
            "segments, or the real scene given with --data). Each cell: one warm-up run, then the median "
            "of --repeats runs. Also reports parameter counts, FLOPs per rollout and peak memory. With "
            "--model: instead, the latency of that checkpoint's unconditional Simulator.rollout on --data "
            "(default embedded#3) with its guards as configured, without them, with the collision guard "
            "only, and a scene's first rollout (which builds its road field), interleaved."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="where to run")
    parser.add_argument(
        "--quick",
        action="store_true",
        help="reduced grid on a 128-segment map with a tiny random LM (CI smoke run, < 1 min)",
    )
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object on stdout")
    parser.add_argument("--markdown", action="store_true", help="print Markdown tables (as in the README)")
    parser.add_argument(
        "--out", default=None, metavar="FILE", help="also write the JSON to FILE (atomically)"
    )
    parser.add_argument(
        "--repeats", type=int, default=None, help="timed runs per cell (>= 5; median reported; default 5)"
    )
    parser.add_argument(
        "--warmup", type=int, default=None, help="untimed runs per cell before timing (default 1; --model: 2)"
    )
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default 2)")
    parser.add_argument("--segments", type=int, default=1536, help="map segments of the synthetic scenes")
    parser.add_argument(
        "--data",
        default=None,
        metavar="SCENE",
        help="real scene for the target row, e.g. "
        "/work/shared/data/prosim_demo/trajdata_cache#3 (any prosim.io.load_scene spec)",
    )
    parser.add_argument(
        "--lm",
        default=None,
        metavar="PATH",
        help="LM of the text module (TextConfig.lm_path; default SmolLM2-135M, --quick: builtin:tiny)",
    )
    parser.add_argument(
        "--model",
        default=None,
        metavar="CKPT|NAME",
        help="time this policy's Simulator.rollout instead of the paper-sized grid: 'default' (the shipped "
        "checkpoint) or a checkpoint path; --data is the scene (default embedded#3), --threads defaults to "
        "1, --repeats to 10 and --warmup to 2 here",
    )
    parser.add_argument("--no-text", action="store_true", help="skip the prompts+text condition")
    parser.add_argument("--no-flops", action="store_true", help="skip FLOP counting")
    parser.add_argument("--seed", type=int, default=0, help="scene and sampling seed")
    parser.add_argument(
        "--tables",
        default=None,
        metavar="T[,T...]",
        help="run only these tables: batch_size, num_agents, prompt_quantity (default: all; the "
        "target row always runs)",
    )
    parser.add_argument(
        "--spin",
        action="store_true",
        help="keep OpenMP's default busy-waiting (by default the CPU benchmark re-runs itself "
        "with OMP_WAIT_POLICY=PASSIVE, which avoids 10x slow-downs on a shared machine)",
    )
    parser.set_defaults(func=run)


def _forward_argv(args: argparse.Namespace) -> list[str]:
    out = [
        "bench",
        "--device",
        args.device,
        "--segments",
        str(args.segments),
        "--seed",
        str(args.seed),
    ]
    for flag, on in (
        ("--quick", args.quick),
        ("--json", args.json),
        ("--markdown", args.markdown),
        ("--no-text", args.no_text),
        ("--no-flops", args.no_flops),
    ):
        if on:
            out.append(flag)
    for flag, value in (
        ("--repeats", None if args.repeats is None else str(args.repeats)),
        ("--warmup", None if args.warmup is None else str(args.warmup)),
        ("--threads", None if args.threads is None else str(args.threads)),
        ("--model", args.model),
        ("--out", args.out),
        ("--data", args.data),
        ("--lm", args.lm),
        ("--tables", args.tables),
    ):
        if value is not None:
            out += [flag, value]
    return out


def run(args: argparse.Namespace) -> int:
    if args.device == "cpu" and not args.spin and "OMP_WAIT_POLICY" not in os.environ:
        # OpenMP reads its wait policy when torch loads, so it has to be set for a fresh process.
        env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
        return subprocess.run([sys.executable, "-m", "prosim", *_forward_argv(args)], env=env).returncode

    from prosim.eval.bench import BenchSettings, run_benchmark, run_model_latency

    if args.model is not None:
        if args.device != "cpu":
            raise ConfigError(
                "the model latency runs on the CPU (the issue's laptop budget)", field="--device"
            )
        latency = run_model_latency(
            args.model,
            args.data or "embedded#3",
            repeats=10 if args.repeats is None else args.repeats,
            warmup=2 if args.warmup is None else args.warmup,
            threads=1 if args.threads is None else args.threads,
            seed=args.seed,
        )
        text = json.dumps(latency, indent=None if args.json else 2)
        if args.out:
            atomic_write_text(args.out, text + "\n")
        sys.stdout.write(text + "\n" if args.json else _latency_table(latency))
        return 0
    logging.getLogger("prosim.eval.bench").setLevel(logging.INFO if not args.json else logging.WARNING)
    settings = BenchSettings(
        device=args.device,
        quick=args.quick,
        repeats=5 if args.repeats is None else args.repeats,
        warmup=1 if args.warmup is None else args.warmup,
        threads=2 if args.threads is None else args.threads,
        segments=args.segments,
        data=args.data,
        lm_path=args.lm,
        text=not args.no_text,
        flops=not args.no_flops,
        seed=args.seed,
        tables=tuple(t.strip() for t in (args.tables or "").split(",") if t.strip()),
    )
    result = run_benchmark(settings)
    text = json.dumps(result, indent=None if args.json else 2, sort_keys=False)
    if args.out:
        atomic_write_text(args.out, text + "\n")
    if args.json:
        sys.stdout.write(text + "\n")
    elif args.markdown:
        sys.stdout.write(markdown(result))
    else:
        sys.stdout.write(_table(result))
    return 0


def _latency_table(result: dict) -> str:
    lines = [
        f"{result['model']} on {result['scene']}: {result['agents']} agents, unconditional 8 s rollout, "
        f"{result['threads']} thread(s), {result['device']}",
        "  setting            median_ms  x no guards",
    ]
    for name, cell in result["settings"].items():
        lines.append(f"  {name:<18} {1000 * cell['latency_s']:>9.1f}  {result['ratios'][name]:>10.2f}")
    lines.append(f"target: within {result['target_ratio']:g} x the rollout without guards")
    return "\n".join(lines) + "\n"


def _table(result: dict) -> str:
    lines = [f"device: {result['device']}  threads: {result['threads']}  params: {result['parameters']}"]
    t = result["target"]
    lines.append(
        f"target: {t['scene']} agents={t['agents']} segments={t['segments']} "
        f"latency={t['latency_s']:.3f}s (target {t['target_s']}s, meets={t['meets_target']})"
    )
    for name, rows in result["tables"].items():
        lines.append(f"\n[{name}]  batch agents condition prompts  latency_s per_scene_s GFLOPs")
        for r in rows:
            gf = "-" if r["flops"] is None else f"{r['flops'] / 1e9:.1f}"
            lines.append(
                f"  {r['batch']:>5} {r['agents']:>6} {r['condition']:<13} {r['prompt_fraction']:>5.0%} "
                f"{r['latency_s']:>9.3f} {r['per_scene_s']:>11.3f} {gf:>6}"
            )
    lines.append(f"\nchecks: {result['checks']}")
    return "\n".join(lines) + "\n"


def markdown(result: dict) -> str:
    """Markdown tables of a benchmark result (Tables A2-A4 layout: latency in seconds per rollout)."""
    t = result["target"]
    out = [
        f"Device: {result['device']}, threads: {result['threads']}, torch {result['torch']}; "
        f"parameters: {result['parameters']}.",
        "",
        f"Target row ({t['scene']}, {t['agents']} agents, {t['segments']} map segments, batch 1, "
        f"unconditional): **{t['latency_s']:.3f} s** per 8 s rollout (median; CPU time "
        f"{t.get('cpu_s', float('nan')):.3f} s; target {t['target_s']} s).",
        "",
    ]
    titles = {
        "batch_size": "Batch size (agents {agents}, 50 % prompts)",
        "num_agents": "Agents per scene (batch 1, 50 % prompts)",
        "prompt_quantity": "Prompt quantity (batch 1, {agents} agents)",
    }
    for name, rows in result["tables"].items():
        key = "batch" if name == "batch_size" else "agents" if name == "num_agents" else "prompt_fraction"
        conds = list(dict.fromkeys(r["condition"] for r in rows))
        keys = list(dict.fromkeys(r[key] for r in rows))
        note = " (per scene in brackets)" if name == "batch_size" else ""
        out.append("**" + titles[name].format(agents=rows[0]["agents"]) + "**: seconds per rollout" + note)
        out.append("")
        out.append(f"| {key} | " + " | ".join(conds) + " |")
        out.append("|---" * (len(conds) + 1) + "|")
        for k in keys:
            cells = []
            for c in conds:
                r = next((r for r in rows if r[key] == k and r["condition"] == c), None)
                if r is None:
                    cells.append("-")
                elif name == "batch_size":
                    cells.append(f"{r['latency_s']:.3f} ({r['per_scene_s']:.3f})")
                else:
                    cells.append(f"{r['latency_s']:.3f}")
            label = f"{k:.0%}" if key == "prompt_fraction" else str(k)
            out.append(f"| {label} | " + " | ".join(cells) + " |")
        out.append("")
    out.append(f"Checks: {result['checks']}")
    return "\n".join(out) + "\n"
