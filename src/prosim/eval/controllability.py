"""Controllability metrics of the ProSim paper: ADE and % Gain (Section 5.2, Appendix B.4).

* **ADE** (``ADE(τ̂, τ)``): the mean L2 distance between simulated and logged agent positions over all
  valid agents and steps (metres). Valid = the log has the agent at that step (and the rollout has it,
  when a rollout validity is given). Pooled: every valid (rollout, agent, step) counts once, so a
  dataset ADE is accumulated with :class:`ADEAccumulator` rather than averaged per scene.
* **% Gain** = ``(ADE_uncond - ADE_prompted) / ADE_uncond × 100`` (paper eq. in Appendix B.4): the
  relative ADE improvement of the prompted rollout over the unconditional one.

Layouts: :data:`TABLE1` (the paper's Table 1: each prompt type alone, all without text, all types),
:data:`TABLE_A1` (Appendix Table A1 combinations) and the prompt-quantity ablation (sampling ratios
25/50/75/100 %, :func:`prompt_quantity_table`). A *condition* is a set of :class:`PromptType` (the empty
set is the unconditional rollout); its canonical string key is e.g. ``"goal+sketch"`` (``"none"`` for
unconditional), see :func:`condition_key`.

These functions take already computed rollouts / ADEs; they are CLI-free (``prosim eval`` drives them).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from prosim.errors import ProsimError
from prosim.utils.atomic import atomic_write_text
from prosim.utils.exact_sum import ExactSum


class PromptType(str, Enum):
    """Prompt modalities (paper Section 3): goal point, route sketch, action tag, text; and the
    interaction prompts ``Tag(a, b)`` (beyond the paper; not part of ``"all"``, which keeps the paper's
    four types)."""

    GOAL = "goal"
    SKETCH = "sketch"
    ACTION = "action"
    TEXT = "text"
    INTERACTION = "interaction"


_ORDER = (PromptType.GOAL, PromptType.SKETCH, PromptType.ACTION, PromptType.TEXT)
#: order of the types in a condition key (the paper's four, then interaction)
_KEY_ORDER = (*_ORDER, PromptType.INTERACTION)
UNCONDITIONAL = "none"

Condition = frozenset  # frozenset[PromptType]


def parse_condition(condition: str | Iterable[PromptType | str]) -> frozenset[PromptType]:
    """A condition from ``"goal+text"``, ``"all"``, ``"none"`` or an iterable of types/names."""
    if isinstance(condition, str):
        text = condition.strip().lower()
        if text in ("", UNCONDITIONAL, "uncond", "unconditional"):
            return frozenset()
        if text in ("all", "all_types"):
            return frozenset(_ORDER)
        parts = [p.strip() for p in text.replace(",", "+").split("+") if p.strip()]
    else:
        parts = list(condition)
    try:
        return frozenset(PromptType(p) for p in parts)
    except ValueError:
        raise ProsimError(
            f"unknown prompt type in condition {condition!r}; expected '+'-joined "
            f"{[t.value for t in _KEY_ORDER]} or 'none' / 'all'",
            field="condition",
        ) from None


def condition_key(condition: str | Iterable[PromptType | str]) -> str:
    """Canonical key: types in the order goal, sketch, action, text, interaction joined by ``+``;
    ``"none"`` if empty."""
    c = parse_condition(condition)
    return "+".join(t.value for t in _KEY_ORDER if t in c) or UNCONDITIONAL


@dataclass(frozen=True)
class Column:
    """One table column: its label in the paper and the prompt condition."""

    label: str
    condition: str


#: Paper Table 1 (columns left to right).
TABLE1: tuple[Column, ...] = (
    Column("Goal Point", "goal"),
    Column("Route Sketch", "sketch"),
    Column("Action Tag", "action"),
    Column("Text", "text"),
    Column("All w/o Text", "goal+sketch+action"),
    Column("All Types", "goal+sketch+action+text"),
)
#: Paper Appendix Table A1 (reading order).
TABLE_A1: tuple[Column, ...] = (
    Column("Goal + Sketch", "goal+sketch"),
    Column("Goal + Text", "goal+text"),
    Column("Sketch + Action", "sketch+action"),
    Column("Sketch + Text", "sketch+text"),
    Column("Goal + Action + Sketch", "goal+sketch+action"),
    Column("Goal + Action + Text", "goal+action+text"),
    Column("Text + Sketch + Action", "sketch+action+text"),
    Column("All Types", "goal+sketch+action+text"),
)
#: The paper's numbers (ADE m, % Gain) for side-by-side reporting (WOMD, 50 % of prompts).
PAPER_RESULTS: dict[str, tuple[float, float]] = {
    "goal": (0.3882, 59.12),
    "sketch": (0.5137, 45.91),
    "action": (0.6718, 29.26),
    "text": (0.6937, 26.96),
    "goal+sketch+action": (0.3635, 61.72),
    "goal+sketch+action+text": (0.2877, 69.71),
    "goal+sketch": (0.4845, 48.98),
    "goal+text": (0.5983, 37.00),
    "sketch+action": (0.5588, 41.16),
    "sketch+text": (0.5698, 40.00),
    "goal+action+text": (0.5663, 40.37),
    "sketch+action+text": (0.5311, 44.08),
}
#: Prompt sampling ratios of the prompt-quantity ablation (paper Fig. 4); 0.5 is the default.
PROMPT_RATIOS: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)
DEFAULT_PROMPT_RATIO = 0.5


def displacement_sums(
    pred: np.ndarray, gt: np.ndarray, valid: np.ndarray, pred_valid: np.ndarray | None = None
) -> tuple[float, int]:
    """``(Σ ||pred - gt||, #valid)`` over valid entries.

    Args:
        pred: ``[..., 2]`` simulated positions (metres, any frame shared with ``gt``), e.g.
            ``[B, M, A, T, 2]``.
        gt: ``[..., 2]`` logged positions, broadcastable to ``pred`` (e.g. ``[B, 1, A, T, 2]``).
        valid: ``[...]`` log validity, broadcastable to ``pred[..., 0]``.
        pred_valid: optional ``[...]`` rollout validity (an agent absent from the rollout is not scored).
    """
    p, g = np.asarray(pred, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if p.shape[-1] != 2 or g.shape[-1] != 2:
        raise ProsimError(
            f"positions must end in 2 (x, y); got {list(p.shape)} and {list(g.shape)}", field="position"
        )
    try:
        err = np.linalg.norm(p - g, axis=-1)
        mask = np.broadcast_to(np.asarray(valid, dtype=bool), err.shape)
        if pred_valid is not None:
            mask = mask & np.broadcast_to(np.asarray(pred_valid, dtype=bool), err.shape)
    except ValueError as exc:
        raise ProsimError(
            f"prediction {list(p.shape)}, log {list(g.shape)} and validity shapes do not broadcast ({exc})",
            field="position",
        ) from None
    return float(err[mask].sum()), int(mask.sum())


def ade(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray, pred_valid: np.ndarray | None = None) -> float:
    """ADE in metres over all valid agents and steps (NaN if nothing is valid). See :func:`displacement_sums`."""
    s, n = displacement_sums(pred, gt, valid, pred_valid)
    return s / n if n else float("nan")


class ADEAccumulator:
    """Pooled ADE per condition across batches of scenes.

    >>> acc = ADEAccumulator()
    >>> acc.add("none", np.zeros((1, 2, 2)), np.ones((1, 2, 2)), np.ones((1, 2), bool))
    >>> round(acc.ade("none"), 4)
    1.4142
    """

    def __init__(self) -> None:
        self._sum: dict[str, ExactSum] = {}  # exact: merging accumulators in any order gives the same ADE
        self._count: dict[str, int] = {}

    def add(
        self,
        condition: str | Iterable[PromptType | str],
        pred: np.ndarray,
        gt: np.ndarray,
        valid: np.ndarray,
        pred_valid: np.ndarray | None = None,
    ) -> None:
        key = condition_key(condition)
        s, n = displacement_sums(pred, gt, valid, pred_valid)
        self._sum.setdefault(key, ExactSum()).add(s)
        self._count[key] = self._count.get(key, 0) + n

    def merge(self, other: ADEAccumulator) -> None:
        """Pool ``other``'s sums into this one (exact sums: the order of merging does not matter)."""
        for key, s in other._sum.items():
            self._sum.setdefault(key, ExactSum()).merge(s)
            self._count[key] = self._count.get(key, 0) + other._count[key]

    def state(self) -> dict[str, tuple[list[float], int]]:
        """JSON-ready raw state: condition key -> (exact-sum partials, count); :meth:`from_state` rebuilds it."""
        return {k: (s.partials(), self._count[k]) for k, s in self._sum.items()}

    @classmethod
    def from_state(cls, state: Mapping[str, Sequence[Any]]) -> ADEAccumulator:
        acc = cls()
        for key, (partials, count) in state.items():
            acc._sum[key] = ExactSum(float(x) for x in partials)
            acc._count[key] = int(count)
        return acc

    def count(self, condition: str | Iterable[PromptType | str]) -> int:
        """Valid (rollout, agent, step) samples pooled for ``condition`` (0 if none)."""
        return self._count.get(condition_key(condition), 0)

    def ade(self, condition: str | Iterable[PromptType | str]) -> float:
        key = condition_key(condition)
        n = self._count.get(key, 0)
        return self._sum[key].value() / n if n else float("nan")

    def result(self) -> dict[str, float]:
        """Condition key -> ADE (metres)."""
        return {k: self.ade(k) for k in self._sum}


def percent_gain(ade_uncond: float, ade_prompted: float) -> float:
    """``(ADE_uncond - ADE_prompted) / ADE_uncond × 100`` (percent)."""
    if not (np.isfinite(ade_uncond) and ade_uncond > 0):
        raise ProsimError(
            f"unconditional ADE {ade_uncond!r} must be a positive number of metres", field="ade_uncond"
        )
    return float((ade_uncond - ade_prompted) / ade_uncond * 100.0)


@dataclass(frozen=True)
class TableRow:
    """One column of a controllability table (``None`` where the condition was not evaluated)."""

    label: str
    condition: str
    ade: float | None
    gain_percent: float | None
    paper_ade: float | None
    paper_gain_percent: float | None


def _normalise(ade_by_condition: Mapping[Any, float]) -> dict[str, float]:
    out: dict[str, float] = {}
    for k, v in ade_by_condition.items():
        out[condition_key(k)] = float(v)
    return out


def build_table(ade_by_condition: Mapping[Any, float], columns: Sequence[Column] = TABLE1) -> list[TableRow]:
    """Rows of a table layout from ``condition -> ADE`` (must contain the unconditional ``"none"``)."""
    ades = _normalise(ade_by_condition)
    if UNCONDITIONAL not in ades:
        raise ProsimError(
            "the ADE of the unconditional rollout ('none') is needed for % Gain", field="ade_by_condition"
        )
    base = ades[UNCONDITIONAL]
    rows = []
    for col in columns:
        key = condition_key(col.condition)
        a = ades.get(key)
        paper = PAPER_RESULTS.get(key)
        rows.append(
            TableRow(
                col.label,
                key,
                a,
                None if a is None else percent_gain(base, a),
                None if paper is None else paper[0],
                None if paper is None else paper[1],
            )
        )
    return rows


def all_combinations_table(ade_by_condition: Mapping[Any, float]) -> list[TableRow]:
    """Every evaluated non-empty condition (sorted by size, then type order) with its % Gain."""
    ades = _normalise(ade_by_condition)
    keys = [k for k in ades if k != UNCONDITIONAL]
    keys.sort(key=lambda k: (k.count("+"), [_KEY_ORDER.index(PromptType(p)) for p in k.split("+")]))
    cols = [Column(" + ".join(p.capitalize() for p in k.split("+")), k) for k in keys]
    return build_table(ades, cols)


def prompt_quantity_table(
    ade_by_ratio: Mapping[float, Mapping[Any, float]], ade_uncond: float | None = None
) -> dict[str, dict[str, float]]:
    """% Gain per condition per prompt sampling ratio (the paper's Fig. 4 data).

    Args:
        ade_by_ratio: ratio (0.25 ... 1.0) -> {condition -> ADE}. Each inner mapping may carry its own
            ``"none"``; otherwise ``ade_uncond`` is used (the unconditional rollout does not depend on
            the ratio).

    Returns:
        condition key -> {ratio as ``"25%"`` -> % Gain}, ratios ascending.
    """
    out: dict[str, dict[str, float]] = {}
    for ratio in sorted(ade_by_ratio):
        if not 0.0 < float(ratio) <= 1.0:
            raise ProsimError(f"prompt ratio {ratio!r} outside (0, 1]", field="ratio")
        ades = _normalise(ade_by_ratio[ratio])
        base = ades.get(UNCONDITIONAL, ade_uncond)
        if base is None:
            raise ProsimError(f"no unconditional ADE for ratio {ratio}", field="ade_uncond")
        for key, a in ades.items():
            if key == UNCONDITIONAL:
                continue
            out.setdefault(key, {})[f"{round(float(ratio) * 100):d}%"] = percent_gain(base, a)
    return out


def _fmt(v: float | None, pct: bool = False) -> str:
    if v is None or not np.isfinite(v):
        return "–"
    return f"{v:.2f}%" if pct else f"{v:.4f}"


def table_markdown(rows: Sequence[TableRow], title: str | None = None, with_paper: bool = True) -> str:
    """A Markdown table: one column per condition; rows ADE, % Gain (and the paper's, if asked)."""
    head = "| Prompt | " + " | ".join(r.label for r in rows) + " |"
    sep = "|---|" + "---:|" * len(rows)
    lines = [f"**{title}**", ""] if title else []
    lines += [
        head,
        sep,
        "| ADE (m) ↓ | " + " | ".join(_fmt(r.ade) for r in rows) + " |",
        "| % Gain ↑ | " + " | ".join(_fmt(r.gain_percent, True) for r in rows) + " |",
    ]
    if with_paper:
        lines += [
            "| paper ADE (m, WOMD) | " + " | ".join(_fmt(r.paper_ade) for r in rows) + " |",
            "| paper % Gain (WOMD) | " + " | ".join(_fmt(r.paper_gain_percent, True) for r in rows) + " |",
        ]
    return "\n".join(lines) + "\n"


def quantity_markdown(table: Mapping[str, Mapping[str, float]], title: str | None = None) -> str:
    """Markdown for :func:`prompt_quantity_table` output: one row per condition, one column per ratio."""
    ratios = sorted({r for v in table.values() for r in v}, key=lambda s: float(s.rstrip("%")))
    lines = [f"**{title}**", ""] if title else []
    lines += ["| Prompt | " + " | ".join(ratios) + " |", "|---|" + "---:|" * len(ratios)]
    for key, vals in table.items():
        lines.append(f"| {key} | " + " | ".join(_fmt(vals.get(r), True) for r in ratios) + " |")
    return "\n".join(lines) + "\n"


def controllability_report(
    ade_by_condition: Mapping[Any, float],
    quantity: Mapping[float, Mapping[Any, float]] | None = None,
    data_label: str = "",
) -> dict[str, Any]:
    """Everything the paper reports on controllability, as a JSON-ready dict.

    Keys: ``data`` (the label of the evaluation data, e.g. ``"held-out SUMO"``), ``ade`` (condition ->
    ADE), ``table1``, ``table_a1``, ``all_combinations`` (lists of row dicts) and ``prompt_quantity``.
    """
    ades = _normalise(ade_by_condition)
    report: dict[str, Any] = {
        "data": data_label,
        "ade": ades,
        "table1": [asdict(r) for r in build_table(ades, TABLE1)],
        "table_a1": [asdict(r) for r in build_table(ades, TABLE_A1)],
        "all_combinations": [asdict(r) for r in all_combinations_table(ades)],
    }
    if quantity is not None:
        report["prompt_quantity"] = prompt_quantity_table(quantity, ades.get(UNCONDITIONAL))
    return report


def report_markdown(report: Mapping[str, Any]) -> str:
    """Markdown for :func:`controllability_report` output (Table 1, Table A1, prompt quantity)."""
    label = f" ({report['data']})" if report.get("data") else ""
    parts = [
        table_markdown(
            [TableRow(**r) for r in report["table1"]], f"Table 1: realism and controllability{label}"
        ),
        table_markdown([TableRow(**r) for r in report["table_a1"]], f"Table A1: prompt combinations{label}"),
    ]
    if report.get("prompt_quantity"):
        parts.append(quantity_markdown(report["prompt_quantity"], f"Prompt quantity: % Gain by ratio{label}"))
    return "\n".join(parts)


def write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as indented JSON (atomic; NaN/inf written as null)."""

    def clean(x: Any) -> Any:
        if isinstance(x, float):
            return x if np.isfinite(x) else None
        if isinstance(x, (np.floating, np.integer)):
            return clean(x.item())
        if isinstance(x, Mapping):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x

    out = Path(path)
    atomic_write_text(out, json.dumps(clean(obj), indent=2, allow_nan=False) + "\n")
    return out


def write_markdown(path: str | os.PathLike[str], text: str) -> Path:
    """Write Markdown ``text`` atomically."""
    out = Path(path)
    atomic_write_text(out, text)
    return out
