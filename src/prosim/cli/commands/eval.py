"""``prosim eval``: realism (WOSAC-style), controllability (paper Table 1 / A1, prompt quantity) and runtime."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

from prosim.cli import scale_out
from prosim.errors import ConfigError, ProsimError

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "eval",
        help="evaluate a model or baseline: realism, controllability, runtime",
        description=(
            "Evaluate one or more policies on DATASET; write JSON + Markdown tables and PNG plots into --out.\n\n"
            "realism          M unconditional rollouts per scene, WOSAC 2024 meta-metric: composite, kinematic,\n"
            "                 interactive, map-based, every feature, minADE (paper Table 2)\n"
            "controllability  prompts labelled from the ground truth (seeded) and sampled at the prompt ratio\n"
            "                 (50% by default); a rollout per prompt type, every Table A1 combination and all\n"
            "                 types together; ADE and % Gain over the policy's unconditional rollout (Table 1,\n"
            "                 Table A1), the 25/50/75/100% ablation when several ratios are given, and\n"
            "                 prompt-following pass rates (baselines ignore prompts: % Gain 0)\n"
            "runtime          rollout throughput: scenes/s, scene-rollouts/s, agent-steps/s"
        ),
        epilog=(
            "examples:\n"
            "  prosim eval --model log-replay --model const-velocity --model idm --data womd/*.tfrecord "
            "--rollouts 32 --out runs/baselines\n"
            "  prosim eval --model ckpt.safetensors --data cache/ --prompts 25,50,75,100 --out runs/model --json\n"
            "  prosim eval --rollout-file rollouts.npz --data cache/ --out runs/file\n"
            "  prosim eval --model prosim --text-set tests/data/free_wording.yaml --out runs/text\n"
            "  prosim eval --model prosim --scenarios examples/scenarios/*.json --out runs/scenarios\n"
            "  srun --ntasks-per-node=8 --gpus-per-node=8 prosim eval --model prosim --data womd/validation/ \\\n"
            "      --out runs/val --devices 8 --accelerator gpu   (Lightning DDP: each rank its share, rank 0 merges)"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--model",
        "-m",
        action="append",
        default=[],
        metavar="CKPT|NAME",
        help="policy to evaluate: a checkpoint (.safetensors or a run dir), 'prosim' / 'default' (the "
        "shipped checkpoint), untrained, log-replay, const-velocity or idm; repeat or "
        "comma-separate for several",
    )
    parser.add_argument(
        "--data",
        "-d",
        nargs="+",
        default=[],
        metavar="DATASET",
        help="scene sources (native cache dir, WOMD tfrecord, trajdata cache, ...; a directory no "
        "reader recognises is expanded to its readable files); needed unless --text-set or --scenarios",
    )
    parser.add_argument(
        "--text-set",
        default=None,
        metavar="YAML",
        help="also score text following on a wording-robustness set (e.g. tests/data/free_wording.yaml): "
        "each free sentence, the template wording of the same prompt, and no text; writes "
        "text_set.json / text_set.md",
    )
    parser.add_argument(
        "--scenarios",
        nargs="+",
        default=[],
        metavar="FILE",
        help="also run the triggered-scenario benchmark (e.g. examples/scenarios/*.json): per scenario, "
        "--scenario-seeds episodes with the ego replaying its log; how often each trigger fired and each "
        "triggered prompt passed; writes scenarios.json / scenarios.md",
    )
    parser.add_argument(
        "--scenario-seeds",
        type=int,
        default=8,
        metavar="N",
        help="episodes per scenario for --scenarios (seeds 0..N-1; default 8)",
    )
    parser.add_argument(
        "--text-data",
        default=None,
        metavar="DIR",
        help="data root the --text-set scenes are relative to (default $PROSIM_TEST_DATA or ../shared/data)",
    )
    parser.add_argument(
        "--format", "-f", default=None, metavar="F", help="force this reader (default: detect)"
    )
    parser.add_argument("--out", "-o", required=True, metavar="DIR", help="output directory")
    parser.add_argument(
        "--prompts",
        default="50",
        metavar="PCT[,PCT...]",
        help="prompt sampling ratio(s) in percent (default 50); several, e.g. 25,50,75,100, add "
        "the prompt-quantity ablation (tables use 50%% if listed, else the smallest)",
    )
    parser.add_argument(
        "--rollouts",
        "-M",
        type=int,
        default=32,
        metavar="M",
        help="rollouts per scene for realism (default 32, as in WOSAC)",
    )
    parser.add_argument(
        "--control-rollouts",
        type=int,
        default=1,
        metavar="K",
        help="rollouts per scene and prompt condition for controllability (default 1)",
    )
    parser.add_argument(
        "--conditions",
        choices=["all", "paper", "table1"],
        default="all",
        help="prompt conditions at the main ratio: all 15 combinations, the 12 of Table 1 + A1, or "
        "the 6 of Table 1 (default all)",
    )
    parser.add_argument(
        "--interactions",
        action="store_true",
        help="also evaluate the interaction prompts (Tag(a, b), beyond the paper): their ADE, %% Gain and "
        "prompt-following pass rate against the unconditional rollout",
    )
    parser.add_argument(
        "--collision-guard",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="turn each model's collision guard on or off in every rollout (default: each model's own "
        "setting; the shipped model's is on)",
    )
    parser.add_argument(
        "--road-guard",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="turn each model's road guard (steer plans back onto the road) on or off in every rollout "
        "(default: each model's own setting)",
    )
    parser.add_argument(
        "--forward-only",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="keep each model's vehicles from starting to reverse, or let them (default: each model's own "
        "setting; the shipped model's is on)",
    )
    parser.add_argument("--max-scenes", type=int, default=None, metavar="N", help="only the first N scenes")
    parser.add_argument(
        "--held-out",
        type=int,
        default=None,
        metavar="N",
        help="only the last N scenes (the split `prosim train` holds out with data.holdout = N)",
    )
    parser.add_argument(
        "--batch-size", "-b", type=int, default=4, metavar="B", help="scenes per Simulator call (default 4)"
    )
    parser.add_argument(
        "--control-temperature",
        type=float,
        default=0.0,
        metavar="T",
        help="sampling temperature of the controllability rollouts (default 0: the most likely "
        "rollout; realism always samples at the model's own temperature)",
    )
    parser.add_argument(
        "--workers",
        "-j",
        type=int,
        default=0,
        metavar="N",
        help="processes scoring realism in parallel with the rollouts (default 0: in-process)",
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        metavar="N",
        help="torch CPU threads of this process (default: torch's, one per core); with several evaluations "
        "on one machine give each its share, or they slow each other down many times over",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of labels, prompt sampling and rollouts (default 0)"
    )
    parser.add_argument(
        "--realism",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="run the realism evaluation (default on)",
    )
    parser.add_argument(
        "--controllability",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="run the controllability evaluation (default on)",
    )
    parser.add_argument(
        "--challenge",
        choices=["2024", "2025"],
        default="2024",
        help="WOSAC config of the realism metric (default 2024, the paper's)",
    )
    parser.add_argument(
        "--device",
        default=None,
        help="torch device of the rollouts (cpu, cuda, cuda:1; default cpu; under --devices: each rank's)",
    )
    parser.add_argument(
        "--max-sim-agents",
        type=int,
        default=None,
        metavar="N",
        help="memory guard: skip scenes with more than N agents to simulate (default: no limit; "
        "every agent valid at the current step is simulated)",
    )
    parser.add_argument(
        "--rollout-file",
        action="append",
        default=[],
        metavar="NPZ",
        help="also score precomputed rollouts (prosim.sim.Rollout .npz) of DATASET scenes (realism only)",
    )
    parser.add_argument(
        "--submission",
        action="append",
        default=[],
        metavar="BINPROTO",
        help="also score a WOSAC SimAgentsChallengeSubmission against DATASET (realism only): a "
        ".binproto file, a `prosim submit` shard directory or its .tar.gz",
    )
    parser.add_argument(
        "--label",
        default=None,
        metavar="TEXT",
        help="how the data is named in the tables (default: the reader names, e.g. womd)",
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help="also print the summary as one JSON object on stdout (and nothing else)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    scale_out.add_arguments(
        parser.add_argument_group("scale-out (each rank evaluates its share of the scenes; rank 0 merges)")
    )
    parser.set_defaults(func=run)


def _models(values: list[str]) -> list[str]:
    out = []
    for v in values:
        out += [p.strip() for p in v.split(",") if p.strip()]
    return out


def _data_label(paths: list[str], fmt: str | None) -> str:
    from prosim.io.registry import expand_sources

    return "+".join(sorted({name for _, name in expand_sources(paths, fmt)}))


def _submission_name(path: str) -> str:
    """``runs/sub`` -> ``sub``; ``runs/sub/submission.tar.gz`` -> ``sub``; ``x.binproto`` -> ``x``."""
    p = Path(path)
    name = p.name.removesuffix(".gz").removesuffix(".tar").removesuffix(".binproto")
    if name == "submission" or name.startswith("submission.binproto-"):
        return p.resolve().parent.name or name
    return name


def _submission_eval(path: str, scenes: list[Any], config: Any, label: str) -> dict[str, Any]:
    from prosim.eval import wosac_io
    from prosim.eval.config import config_dict
    from prosim.eval.realism import RealismConfig, aggregate_results
    from prosim.eval.rollouts import PolicyEvaluation

    subs = wosac_io.read_submission(path)
    matched = [s for s in scenes if s.scenario_id in subs]
    if not matched:
        raise ProsimError(
            f"none of the submission's scenarios {sorted(subs)[:5]} is in the dataset",
            path=path,
            field="scenario_rollouts",
        )
    rconf = RealismConfig.for_challenge(config.challenge)
    results = wosac_io.score_submission(path, matched, rconf, subs)
    summary = aggregate_results(results, rconf)
    summary["num_rollouts"] = int(results[0].num_rollouts)
    summary["skipped_scenes"] = []
    per = []
    for r in results:
        d = r.to_dict()
        d.pop("per_object_log_likelihood", None)
        d["scene"] = r.scenario_id
        per.append(d)
    ev = PolicyEvaluation(
        f"submission-{_submission_name(path)}",
        path,
        label,
        len(matched),
        config_dict(config),
        realism=summary,
        realism_scenes=per,
        notes=[f"WOSAC submission file scored on {len(matched)} of its {len(subs)} scenarios"],
    )
    ev.runtime = {"device": None, "batch_size": None, "total": None}
    return ev.to_dict()


def run(args: argparse.Namespace) -> int:
    from prosim.eval.plots import write_plots
    from prosim.eval.report import realism_rows, write_outputs
    from prosim.eval.runner import (
        EvalConfig,
        build_prompt_pools,
        evaluate,
        evaluate_rollout_file,
        parse_ratios,
        resolve_policy,
    )

    if args.threads is not None:
        if args.threads < 1:
            raise ConfigError(f"--threads must be >= 1, got {args.threads}", field="--threads")
        import torch

        torch.set_num_threads(int(args.threads))
    models = _models(args.model)
    if not args.data and not args.text_set and not args.scenarios:
        raise ConfigError(
            "nothing to evaluate on: pass --data DATASET, --text-set YAML and/or --scenarios FILE",
            field="--data",
        )
    if not args.data:
        return _without_data(args, models)
    if not models and not args.rollout_file and not args.submission:
        raise ConfigError(
            "nothing to evaluate: pass --model (a checkpoint, prosim, log-replay, const-velocity or "
            "idm), --rollout-file or --submission",
            field="--model",
        )
    if not args.realism and not args.controllability:
        raise ConfigError(
            "both --no-realism and --no-controllability: nothing to evaluate", field="--realism"
        )
    out_dir = Path(args.out)
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError("exists and is not a directory", path=out_dir, field="--out")
    shard, args.device = scale_out.launch(args)
    config = EvalConfig(
        rollouts=args.rollouts,
        control_rollouts=args.control_rollouts,
        prompt_ratios=parse_ratios(args.prompts),
        conditions=args.conditions,
        batch_size=args.batch_size,
        seed=args.seed,
        realism=args.realism,
        controllability=args.controllability,
        challenge=args.challenge,
        device=args.device,
        progress=not args.no_progress,
        workers=args.workers,
        max_sim_agents=args.max_sim_agents,
        control_temperature=args.control_temperature,
        interactions=args.interactions,
        collision_guard=args.collision_guard,
        road_guard=args.road_guard,
        forward_only=args.forward_only,
    )
    specs = [resolve_policy(m, args.device) for m in models]  # fail fast on a bad --model
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ConfigError(f"two models have the same name {names}; rename a checkpoint", field="--model")
    from prosim.eval.screen import screened_dataset, skip_notes

    # unreadable / oversized scenes are skipped here, one logged line each, before any rollout
    scenes, skipped = screened_dataset(
        args.data,
        args.max_scenes,
        args.format,
        held_out=args.held_out,
        cache_size=max(16, 2 * args.batch_size),
        max_sim_agents=args.max_sim_agents,
    )
    label = args.label or _data_label(args.data, args.format)
    log.info("evaluating %s on %d scenes (%s)", names, len(scenes), label)

    evals: dict[str, dict[str, Any]] = {}
    if shard.world_size > 1:  # each rank its share of the scenes; rank 0 merges (prosim.eval.distributed)
        from prosim.eval.distributed import evaluate_sharded, shard_prompt_pools

        mine = shard_prompt_pools(scenes, config, shard) if (config.controllability and specs) else None
        for spec in specs:
            ev_or_none = evaluate_sharded(spec, scenes, config, label, out_dir, shard, mine)
            if ev_or_none is not None:
                evals[spec.name] = ev_or_none.to_dict()
        if shard.rank != 0:
            return 0
    pools = (
        build_prompt_pools(scenes, config.seed)
        if (config.controllability and specs and shard.world_size == 1)
        else None
    )
    for spec in specs:
        if spec.name not in evals:
            evals[spec.name] = evaluate(spec, scenes, config, label, pools).to_dict()
    for path in args.rollout_file:
        ev = evaluate_rollout_file(path, scenes, config, label).to_dict()
        evals[ev["name"]] = ev
    for path in args.submission:
        ev = _submission_eval(path, scenes, config, label)
        evals[ev["name"]] = ev

    if pools is not None:  # (a sharded run merged them in evaluate_sharded)
        from prosim.eval.text_tokens import text_token_stats, token_line

        for spec in specs:
            stats = text_token_stats(spec.policy, pools, config.prompt_ratios, scenes)
            if stats is not None and evals[spec.name].get("controllability"):
                evals[spec.name]["controllability"]["text_tokens"] = stats
                log.info("%s", token_line(spec.name, stats))
    text_set = _text_set(args, specs, out_dir) if args.text_set else None
    scenarios = _scenarios(args, specs, out_dir) if args.scenarios else None

    for ev in evals.values():
        ev["notes"] = list(ev.get("notes") or []) + skip_notes(skipped)
    per_scene = {name: ev.pop("realism_scenes") for name, ev in evals.items()}
    summary: dict[str, Any] = {
        "prosim_eval": 1,
        "data": [str(p) for p in args.data],
        "data_label": label,
        "num_scenes": len(scenes),
        "skipped_scenes": [s.to_dict() for s in skipped],
        "config": evals[next(iter(evals))]["config"],
        "models": evals,
        "realism_table": realism_rows(evals),
    }
    if text_set is not None:
        summary["text_set"] = text_set
    if scenarios is not None:
        summary["scenarios"] = scenarios
    paths = write_outputs(out_dir, summary, per_scene)
    paths.update(write_plots(out_dir, summary))
    if text_set is not None:
        paths.update(text_set_json=str(out_dir / "text_set.json"), text_set_md=str(out_dir / "text_set.md"))
    if scenarios is not None:
        paths.update(
            scenarios_json=str(out_dir / "scenarios.json"), scenarios_md=str(out_dir / "scenarios.md")
        )
    if args.json:
        text = Path(paths["summary_json"]).read_text()
        sys.stdout.write(json.dumps(json.loads(text), separators=(",", ":")) + "\n")
    else:
        from prosim.eval.report import realism_markdown

        if summary["realism_table"]:
            sys.stdout.write(realism_markdown(summary["realism_table"]) + "\n")
        for name, ev in evals.items():
            ctrl = ev.get("controllability")
            if ctrl:
                gains = {r["condition"]: r["gain_percent"] for r in ctrl["table1"]}
                shown = ", ".join(f"{k} {'–' if v is None else f'{v:.1f}%'}" for k, v in gains.items())
                sys.stdout.write(
                    f"{name}: ADE uncond {ctrl['ade'].get('none', float('nan')):.3f} m; % Gain {shown}\n"
                )
                if ctrl.get("parked"):
                    from prosim.eval.report import parked_line

                    sys.stdout.write(f"{name}: parked agents: {parked_line(ctrl['parked'])}\n")
                if ctrl.get("text_tokens"):
                    from prosim.eval.text_tokens import token_line

                    sys.stdout.write(token_line(name, ctrl["text_tokens"]) + "\n")
        if text_set is not None:
            sys.stdout.write(_text_set_lines(text_set))
        if scenarios is not None:
            sys.stdout.write(_scenario_lines(scenarios))
        sys.stdout.write(f"wrote {len(paths)} files to {out_dir}\n")
    return 0


def _text_set(args: argparse.Namespace, specs: list[Any], out_dir: Path) -> dict[str, Any]:
    """Run the text-set evaluation of every policy; write text_set.json / text_set.md; return the summaries."""
    from prosim.eval.text_set import TextSetConfig, evaluate_text_set, load_text_set, text_set_markdown
    from prosim.utils.atomic import atomic_write_text
    from prosim.utils.data import test_data_root

    entries = load_text_set(args.text_set)
    root = Path(args.text_data) if args.text_data else test_data_root()
    cfg = TextSetConfig(seed=args.seed, device=args.device, batch_size=max(1, 2 * args.batch_size))
    reports = {}
    for spec in specs:
        log.info("text set %s: %d sentences with %s", args.text_set, len(entries), spec.name)
        reports[spec.name] = evaluate_text_set(spec.policy, entries, root, cfg, name=spec.name)
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {"text_set": str(args.text_set), "models": reports}
    atomic_write_text(out_dir / "text_set.json", json.dumps(doc, indent=1, default=float) + "\n")
    atomic_write_text(out_dir / "text_set.md", "\n".join(text_set_markdown(r) for r in reports.values()))
    return {name: {k: v for k, v in r.items() if k != "entries"} for name, r in reports.items()}


def _scenarios(args: argparse.Namespace, specs: list[Any], out_dir: Path) -> dict[str, Any]:
    """Run the triggered-scenario benchmark of every policy; write scenarios.json / scenarios.md; return the
    per-policy summaries (without the episodes)."""
    from prosim.eval.scenarios import ScenarioBenchConfig, evaluate_scenarios, scenarios_markdown
    from prosim.utils.atomic import atomic_write_text

    if args.scenario_seeds < 1:
        raise ConfigError(
            f"expected --scenario-seeds >= 1, got {args.scenario_seeds}", field="--scenario-seeds"
        )
    cfg = ScenarioBenchConfig(seeds=args.scenario_seeds, device=args.device or "cpu")
    reports = {}
    for spec in specs:
        log.info("scenarios: %d files, %d episodes each, with %s", len(args.scenarios), cfg.seeds, spec.name)
        reports[spec.name] = evaluate_scenarios(args.scenarios, spec.policy, cfg, name=spec.name)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(
        out_dir / "scenarios.json", json.dumps({"models": reports}, indent=1, default=float) + "\n"
    )
    atomic_write_text(out_dir / "scenarios.md", "\n".join(scenarios_markdown(r) for r in reports.values()))
    return {
        name: {
            "seeds": r["seeds"],
            "scenarios": [{k: v for k, v in sc.items() if k != "episodes"} for sc in r["scenarios"]],
        }
        for name, r in reports.items()
    }


def _scenario_lines(summaries: dict[str, Any]) -> str:
    lines = []
    for name, r in summaries.items():
        for sc in r["scenarios"]:
            lines.append(
                f"{name}: scenario {sc['name']}: triggers fired {100 * sc['fired']:.0f} %, every triggered "
                f"prompt passed {100 * sc['all_passed']:.0f} % of {r['seeds']} episodes"
            )
    return "".join(x + "\n" for x in lines)


def _text_set_lines(summaries: dict[str, Any]) -> str:
    lines = []
    for name, r in summaries.items():
        cells = ", ".join(f"{c} {100 * s['pass_rate']:.1f} %" for c, s in r["summary"].items())
        lines.append(
            f"{name}: text set ({r['num_entries']} sentences, {r['skipped_entries']} skipped) passed: {cells}"
        )
    return "".join(x + "\n" for x in lines)


def _without_data(args: argparse.Namespace, models: list[str]) -> int:
    """``--text-set`` and / or ``--scenarios`` without ``--data``: only those, in one process."""
    from prosim.eval.runner import resolve_policy

    chosen = [n for n, v in (("text_set", args.text_set), ("scenarios", args.scenarios)) if v]
    what = " and ".join("--" + n.replace("_", "-") for n in chosen)
    if not models:
        raise ConfigError(f"{what} needs a --model to roll out", field="--model")
    if scale_out.is_distributed(args):
        raise ConfigError(
            f"--devices/--num-nodes share the scenes of --data; {what} alone runs in one process",
            field="--devices",
        )
    args.device = args.device or "cpu"
    if args.rollout_file or args.submission:
        raise ConfigError("--rollout-file and --submission need --data", field="--data")
    out_dir = Path(args.out)
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError("exists and is not a directory", path=out_dir, field="--out")
    specs = [resolve_policy(m, args.device) for m in models]
    doc: dict[str, Any] = {"prosim_eval": 1}
    text = ""
    if args.text_set:
        doc["text_set"] = _text_set(args, specs, out_dir)
        text += _text_set_lines(doc["text_set"])
    if args.scenarios:
        doc["scenarios"] = _scenarios(args, specs, out_dir)
        text += _scenario_lines(doc["scenarios"])
    if args.json:
        sys.stdout.write(json.dumps(doc, separators=(",", ":"), default=float) + "\n")
    else:
        files = " and ".join(f"{n}.json / {n}.md" for n in chosen)
        sys.stdout.write(text + f"wrote {files} to {out_dir}\n")
    return 0
