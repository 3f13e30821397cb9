"""PNG plots of ``prosim eval`` (matplotlib, Agg backend, written atomically).

* :func:`plot_realism`: per-feature likelihoods and the composite/buckets of every evaluated model.
* :func:`plot_gain`: % Gain per prompt condition (ours beside the paper's, where it reports one).
* :func:`plot_prompt_quantity`: the prompt-quantity ablation, % Gain per prompt type for each sampling
  ratio (the paper's Figure "Prompt quantity analysis").
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from prosim.utils.atomic import atomic_write_bytes


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    _pyplot().close(fig)
    out = Path(path)
    atomic_write_bytes(out, buf.getvalue())
    return out


def _num(v: Any) -> float:
    return float(v) if v is not None and math.isfinite(float(v)) else float("nan")


def plot_realism(rows: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """Grouped bars: composite, buckets and each feature's likelihood (y in [0, 1]) per model."""
    plt = _pyplot()
    feats = [f for f in rows[0]["likelihoods"]] if rows else []
    labels = ["composite", "kinematic", "interactive", "map_based"] + feats
    fig, ax = plt.subplots(figsize=(max(8.0, 0.7 * len(labels) * max(1, len(rows)) / 2 + 4), 4.2))
    width = 0.8 / max(1, len(rows))
    for k, r in enumerate(rows):
        vals = [r["composite"], r["kinematic"], r["interactive"], r["map_based"]] + [
            r["likelihoods"][f] for f in feats
        ]
        xs = [i + (k - (len(rows) - 1) / 2) * width for i in range(len(labels))]
        ax.bar(xs, [_num(v) for v in vals], width=width, label=f"{r['model']} ({r['data']})")
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, rotation=35, ha="right", fontsize=8)
    ax.set_ylim(0, 1)
    ax.set_ylabel("likelihood / score")
    ax.set_title("Realism (WOSAC-style)")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def plot_gain(rows: Sequence[Mapping[str, Any]], path: str | Path, title: str) -> Path:
    """Bars of % Gain per condition (``TableRow`` dicts); the paper's % Gain beside where known."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(rows) + 2), 4.0))
    xs = list(range(len(rows)))
    ours = [_num(r.get("gain_percent")) for r in rows]
    paper = [_num(r.get("paper_gain_percent")) for r in rows]
    ax.bar([x - 0.2 for x in xs], ours, width=0.4, label="this run")
    if any(math.isfinite(p) for p in paper):
        ax.bar([x + 0.2 for x in xs], paper, width=0.4, label="paper (WOMD)", alpha=0.6)
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_xticks(xs)
    ax.set_xticklabels([r["label"] for r in rows], rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("% Gain over unconditional ADE")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def plot_prompt_quantity(table: Mapping[str, Mapping[str, float]], path: str | Path, title: str) -> Path:
    """Grouped bars: for each condition, one bar per sampling ratio (left to right ascending)."""
    plt = _pyplot()
    conds = [c for c, v in table.items() if len(v) > 1]
    ratios = sorted({r for c in conds for r in table[c]}, key=lambda s: float(s.rstrip("%")))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.2 * len(conds) + 2), 4.0))
    width = 0.8 / max(1, len(ratios))
    for k, r in enumerate(ratios):
        xs = [i + (k - (len(ratios) - 1) / 2) * width for i in range(len(conds))]
        ax.bar(xs, [_num(table[c].get(r)) for c in conds], width=width, label=r)
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_xticks(range(len(conds)))
    ax.set_xticklabels(conds, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("% Gain")
    ax.set_title(title, fontsize=10)
    ax.legend(title="prompts", fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def write_plots(out_dir: str | Path, summary: Mapping[str, Any]) -> dict[str, Path]:
    """Every plot of a run into ``out_dir``: ``realism.png``, ``gain_<model>.png``, ``prompt_quantity_<model>.png``."""
    out = Path(out_dir)
    paths: dict[str, Path] = {}
    rows = summary.get("realism_table") or []
    if rows:
        paths["realism_png"] = plot_realism(rows, out / "realism.png")
    for name, ev in summary["models"].items():
        ctrl = ev.get("controllability")
        if not ctrl:
            continue
        slug = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)
        cols = {r["condition"]: r for r in ctrl["table1"] + ctrl["table_a1"]}
        if any(r.get("gain_percent") is not None for r in cols.values()):
            paths[f"gain_{slug}"] = plot_gain(
                list(cols.values()),
                out / f"gain_{slug}.png",
                f"% Gain per prompt condition ({name}, {ev.get('data', '')})",
            )
        if ctrl.get("prompt_quantity"):
            paths[f"prompt_quantity_{slug}"] = plot_prompt_quantity(
                ctrl["prompt_quantity"],
                out / f"prompt_quantity_{slug}.png",
                f"Prompt quantity analysis ({name}, {ev.get('data', '')})",
            )
    return paths
