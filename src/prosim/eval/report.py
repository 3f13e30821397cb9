"""Tables and files of ``prosim eval``: the JSON summary, the Markdown report, the per-scene realism scores.

Output files (all written atomically into the output directory):

* ``summary.json``: one JSON object, ``{"prosim_eval": 1, "data": [...], "num_scenes", "config", "models":
  {name: PolicyEvaluation without per-scene rows}, "realism_table": [...], "sample_submission": ...}``.
  NaN / inf are written as ``null``.
* ``summary.md``: the realism comparison (our runs beside the paper's Table 2, labelled by data), then per
  model Table 1, Table A1, all combinations, the prompt-quantity ablation, prompt-following pass rates and
  the rollout throughput.
* ``realism_scenes.json``: per model, the per-scene realism results.
* PNG plots from :mod:`prosim.eval.plots`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from prosim.eval.control_pass import PARKED_LOG_RADIUS_M
from prosim.eval.controllability import (
    TableRow,
    quantity_markdown,
    table_markdown,
    write_json,
    write_markdown,
)
from prosim.eval.realism import WOSAC_2024_FEATURES

#: Paper Table 2 (WOSAC 2024 leaderboard, Waymo test split, 32 rollouts): composite, kinematic,
#: interactive, map-based. Source: ProSim paper (CoRL 2024), Table "WOMD Sim Agents Challenge 2024".
PAPER_TABLE2: dict[str, tuple[float, float, float, float]] = {
    "ConstVel": (0.399, 0.225, 0.433, 0.453),
    "TrafficBots": (0.699, 0.430, 0.711, 0.836),
    "MTR+++": (0.700, 0.329, 0.713, 0.692),
    "VPD-Prior": (0.708, 0.448, 0.728, 0.831),
    "MTR-E": (0.716, 0.426, 0.747, 0.841),
    "VBD": (0.720, 0.417, 0.782, 0.814),
    "Trajeglish": (0.735, 0.479, 0.783, 0.820),
    "SMART-large": (0.756, 0.477, 0.799, 0.862),
    "ProSim (paper)": (0.718, 0.401, 0.778, 0.822),
}
#: the rows of :data:`PAPER_TABLE2` shown next to our runs by default
PAPER_ROWS_SHOWN: tuple[str, ...] = ("ConstVel", "SMART-large", "ProSim (paper)")

FEATURES: tuple[str, ...] = tuple(f.name for f in WOSAC_2024_FEATURES)
_SHORT = {
    "linear_speed": "lin spd",
    "linear_acceleration": "lin acc",
    "angular_speed": "ang spd",
    "angular_acceleration": "ang acc",
    "distance_to_nearest_object": "dist obj",
    "collision_indication": "collision",
    "time_to_collision": "TTC",
    "distance_to_road_edge": "dist edge",
    "offroad_indication": "offroad",
    "traffic_light_violation": "red light",
}


def _f(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{float(v):.{digits}f}"


def realism_rows(models: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per evaluated model: name, data, scenes, rollouts, composite, buckets, minADE, features."""
    rows = []
    for name, ev in models.items():
        r = ev.get("realism")
        if not r:
            continue
        rows.append(
            {
                "model": name,
                "data": ev.get("data", ""),
                "num_scenes": r["num_scenes"],
                "num_rollouts": r.get("num_rollouts"),
                "composite": r["metametric"],
                "kinematic": r["buckets"]["kinematic"],
                "interactive": r["buckets"]["interactive"],
                "map_based": r["buckets"]["map_based"],
                "min_ade": r["min_ade"],
                "ade": r["ade"],
                "likelihoods": dict(r["likelihoods"]),
                "rates": dict(r.get("rates", {})),
            }
        )
    return rows


def realism_markdown(
    rows: Sequence[Mapping[str, Any]],
    paper_rows: Sequence[str] = PAPER_ROWS_SHOWN,
    title: str = "Realism (WOSAC 2024 meta-metric)",
) -> str:
    """The comparison table (ours, then the paper's Table 2 rows, labelled by data) and the per-feature table."""
    lines = [
        f"**{title}**",
        "",
        "| Method | Data | Scenes | M | Composite ↑ | Kinematic ↑ | Interactive ↑ | Map-based ↑ | minADE (m) ↓ |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['model']} | {r['data']} | {r['num_scenes']} | {r['num_rollouts']} | {_f(r['composite'])} | "
            f"{_f(r['kinematic'])} | {_f(r['interactive'])} | {_f(r['map_based'])} | {_f(r['min_ade'], 3)} |"
        )
    for name in paper_rows:
        c, k, i, m = PAPER_TABLE2[name]
        lines.append(
            f"| {name} | paper Table 2 (WOSAC 2024 test) | – | 32 | {c:.3f} | {k:.3f} | {i:.3f} | {m:.3f} | – |"
        )
    if rows:
        feats = [f for f in FEATURES if all(f in r["likelihoods"] for r in rows)]
        extra = sorted({f for r in rows for f in r["likelihoods"]} - set(feats))
        feats += [f for f in extra if all(f in r["likelihoods"] for r in rows)]
        lines += [
            "",
            "**Realism per feature (likelihood of the log under the rollouts, ↑)**",
            "",
            "| Method | "
            + " | ".join(_SHORT.get(f, f) for f in feats)
            + " | collision rate | offroad rate |",
            "|---|" + "---:|" * (len(feats) + 2),
        ]
        for r in rows:
            lines.append(
                f"| {r['model']} | " + " | ".join(_f(r["likelihoods"][f]) for f in feats) + " | "
                f"{_f(r['rates'].get('collision'))} | {_f(r['rates'].get('offroad'))} |"
            )
    return "\n".join(lines) + "\n"


def _condition_label(cond: str) -> str:
    """A prompt-following row / column label: the unconditional rollout is scored against all types."""
    return "none (scored against all types)" if cond == "none" else cond


def following_markdown(follow: Mapping[str, Mapping[str, Mapping[str, float]]], title: str) -> str:
    """Prompt-following pass rates: one row per rollout condition, one column per prompt kind (``n``)."""
    kinds = [k for k in ("goal", "sketch", "action", "text", "all") if any(k in v for v in follow.values())]
    lines = [
        f"**{title}**",
        "",
        "| Rollout condition | " + " | ".join(kinds) + " |",
        "|---|" + "---:|" * len(kinds),
    ]
    for cond, per in follow.items():
        label = _condition_label(cond)
        cells = [f"{per[k]['pass_rate'] * 100:.1f}% (n={per[k]['n']})" if k in per else "–" for k in kinds]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def following_by_tag_markdown(by_tag: Mapping[str, Mapping[str, Mapping[str, float]]], title: str) -> str:
    """Pass rates per action / interaction tag: one row per tag, one column per rollout condition."""
    conds = [c for c, per in by_tag.items() if per]
    tags = sorted({t for c in conds for t in by_tag[c]})
    if not tags:
        return ""
    lines = [
        f"**{title}**",
        "",
        "| Tag | " + " | ".join(_condition_label(c) for c in conds) + " |",
        "|---|" + "---:|" * len(conds),
    ]
    for tag in tags:
        cells = [
            f"{by_tag[c][tag]['pass_rate'] * 100:.1f}% (n={by_tag[c][tag]['n']})" if tag in by_tag[c] else "–"
            for c in conds
        ]
        lines.append(f"| {tag} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def runtime_markdown(models: Mapping[str, Mapping[str, Any]]) -> str:
    lines = [
        "**Rollout throughput (Simulator.rollout wall time only)**",
        "",
        "| Method | Part | Device | Batch | Scenes/s | Scene-rollouts/s | Agent-steps/s | Seconds |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for name, ev in models.items():
        rt = ev.get("runtime") or {}
        for part in ("realism", "controllability", "total"):
            t = rt.get(part)
            if not t:
                continue
            lines.append(
                f"| {name} | {part} | {rt.get('device')} | {rt.get('batch_size')} | {_f(t['scenes_per_s'], 2)} | "
                f"{_f(t['scene_rollouts_per_s'], 2)} | {_f(t['agent_steps_per_s'], 0)} | {_f(t['seconds'], 2)} |"
            )
    return "\n".join(lines) + "\n"


def controllability_markdown(name: str, ctrl: Mapping[str, Any], data: str) -> str:
    """Table 1, Table A1, all combinations, prompt quantity and pass rates of one model."""
    pct = round(ctrl["data_ratio"] * 100)
    label = f"{name}, {data}, {pct}% of prompts, {ctrl['control_rollouts']} rollout(s)"
    parts = [
        table_markdown(
            [TableRow(**r) for r in ctrl["table1"]], f"Table 1: realism and controllability ({label})"
        ),
        table_markdown([TableRow(**r) for r in ctrl["table_a1"]], f"Table A1: prompt combinations ({label})"),
    ]
    if ctrl.get("all_combinations"):
        parts.append(
            table_markdown(
                [TableRow(**r) for r in ctrl["all_combinations"]],
                f"All evaluated combinations ({label})",
                with_paper=False,
            )
        )
    if ctrl.get("prompt_quantity"):
        parts.append(
            quantity_markdown(
                ctrl["prompt_quantity"], f"Prompt quantity: % Gain by sampling ratio ({name}, {data})"
            )
        )
    if ctrl.get("prompt_following"):
        parts.append(following_markdown(ctrl["prompt_following"], f"Prompt following: pass rates ({label})"))
    if ctrl.get("prompt_following_by_tag"):
        table = following_by_tag_markdown(
            ctrl["prompt_following_by_tag"], f"Prompt following by tag: pass rates ({label})"
        )
        if table:
            parts.append(table)
    if ctrl.get("parked"):
        parts.append(parked_markdown(ctrl["parked"], f"Parked agents ({label})"))
    if ctrl.get("prompted_split"):
        parts.append(split_markdown(ctrl["prompted_split"], f"Prompted and unprompted agents ({label})"))
    if ctrl.get("by_agent_class"):
        parts.append(class_markdown(ctrl["by_agent_class"], f"ADE by agent class ({label})"))
    counts = ctrl.get("prompts_per_scene") or {}
    if counts:
        parts.append(
            "Prompts given per scene at this ratio (mean): "
            + ", ".join(f"{k} {v:.1f}" for k, v in counts.items())
            + "\n"
        )
    return "\n".join(parts)


def parked_line(parked: Mapping[str, Any]) -> str:
    """One line per condition: ``none: 12 parked, max drift 0.000 m, 0.0 % beyond 0.2 m``."""
    parts = []
    for cond, p in parked.items():
        if not p["n"]:
            parts.append(f"{cond}: no parked agents")
            continue
        parts.append(
            f"{cond}: {p['n']} parked, max drift {p['max_drift_m']:.3f} m, "
            f"{100 * p['share_drifted']:.1f} % beyond {p['drift_limit_m']:g} m"
        )
    return "; ".join(parts)


def split_markdown(split: Mapping[str, Mapping[str, float]], title: str) -> str:
    """ADE of the agents each condition prompts and of the others, in its rollout and in the unconditional one
    (:class:`prosim.eval.control_pass.PromptedSplit`), and the % Gain ceiling that the unprompted agents'
    error leaves."""
    lines = [
        f"**{title}** (ADE in metres, unconditional -> prompted rollout; the ceiling is the % Gain if every "
        "prompted agent followed its log exactly and the others drove as unprompted)\n",
        "| Condition | prompted agent-steps | prompted agents | unprompted agents | % Gain ceiling |",
        "|---|---:|---:|---:|---:|",
    ]
    for cond, v in split.items():
        lines.append(
            f"| {cond} | {100 * v['prompted_share']:.1f} % | {_f(v['uncond_ade_prompted'])} -> "
            f"{_f(v['ade_prompted'])} | {_f(v['uncond_ade_unprompted'])} -> {_f(v['ade_unprompted'])} | "
            f"{_f(v['gain_ceiling_percent'], 1)} |"
        )
    return "\n".join(lines) + "\n"


def class_markdown(by_class: Mapping[str, Mapping[str, Mapping[str, float]]], title: str) -> str:
    """The unconditional and all-types ADE by agent class (type / speed at the current step,
    :class:`prosim.eval.control_pass.AgentClassADE`): each class's ADE, its share of the agent-steps and its
    part of the pooled ADE (which the parts sum to)."""
    conds = list(by_class)
    classes = sorted({c for v in by_class.values() for c in v})
    head = " | ".join(f"{c}: ADE / share / part of pooled" for c in conds)
    lines = [
        f"**{title}** (metres; speed class at the current step: still < 0.5 m/s, slow < 5 m/s, fast)\n",
        f"| class | {head} |",
        "|---|" + "---:|" * len(conds),
    ]
    for cls in classes:
        cells = []
        for c in conds:
            v = by_class[c].get(cls)
            cells.append(
                "–" if v is None else f"{_f(v['ade'])} / {100 * v['share']:.1f} % / {_f(v['contribution_m'])}"
            )
        lines.append(f"| {cls} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def parked_markdown(parked: Mapping[str, Any], title: str) -> str:
    """The parked-agent table: agents the log keeps within :data:`PARKED_LOG_RADIUS_M` of their current
    position over the whole future, and how far the rollouts of each condition move them (the largest over
    rollouts and steps)."""
    lines = [
        f"**{title}** (logged within {PARKED_LOG_RADIUS_M:g} m of the current position over the whole future)\n",
        "| Rollout condition | parked agents | largest drift (m) | beyond the limit |",
        "|---|---:|---:|---:|",
    ]
    for cond, p in parked.items():
        share = "–" if not p["n"] else f"{100 * p['share_drifted']:.1f} % (> {p['drift_limit_m']:g} m)"
        lines.append(f"| {cond} | {p['n']} | {p['max_drift_m']:.3f} | {share} |")
    return "\n".join(lines) + "\n"


def summary_markdown(summary: Mapping[str, Any]) -> str:
    """The whole Markdown report of one ``prosim eval`` run."""
    models = summary["models"]
    data = ", ".join(summary.get("data", []))
    out = [
        f"# prosim eval\n\nData: {data} ({summary['num_scenes']} scenes). Seed {summary['config']['seed']}.\n"
    ]
    rows = summary.get("realism_table") or []
    if rows:
        out.append(realism_markdown(rows))
    sub = summary.get("sample_submission")
    if sub:
        out.append(
            f"Waymo sample submission (scenario {sub['scenario_id']}, {sub['num_rollouts']} rollouts): composite "
            f"{_f(sub['metametric'], 4)}, kinematic {_f(sub['buckets']['kinematic'], 4)}, interactive "
            f"{_f(sub['buckets']['interactive'], 4)}, map-based {_f(sub['buckets']['map_based'], 4)}, "
            f"minADE {_f(sub['min_ade'], 3)} m.\n"
        )
    for name, ev in models.items():
        if ev.get("controllability"):
            out.append(f"## {name}: controllability\n")
            out.append(controllability_markdown(name, ev["controllability"], ev.get("data", "")))
    out.append(runtime_markdown(models))
    notes = [f"* {name}: {n}" for name, ev in models.items() for n in ev.get("notes", [])]
    if notes:
        out.append("**Notes**\n\n" + "\n".join(notes) + "\n")
    return "\n".join(out)


def write_outputs(
    out_dir: str | Path, summary: Mapping[str, Any], per_scene: Mapping[str, Any]
) -> dict[str, Path]:
    """Write ``summary.json``, ``summary.md`` and ``realism_scenes.json`` (atomic); returns their paths."""
    out = Path(out_dir)
    paths = {
        "summary_json": write_json(out / "summary.json", summary),
        "summary_md": write_markdown(out / "summary.md", summary_markdown(summary)),
    }
    if any(per_scene.values()):
        paths["realism_scenes"] = write_json(out / "realism_scenes.json", per_scene)
    return paths
