"""Text following on a wording-robustness set: free sentences beside the labeler's template sentences.

A *text set* (e.g. ``tests/data/free_wording.yaml``) is a YAML file of entries, each a sentence in free
wording written by a person and the structured prompt it means::

    version: 1
    entries:
    - id: fw001
      scene: womd/motion_data_one_scenario.tfrecord#637f20cafde22ff8   # or embedded#13
      text: <ego> should stay put and not move at all during the scenario.
      features: [ego, synonym]                                         # free labels, for breakdowns
      prompt: {agents: [{agent: '2406', actions: [{tag: Parked, t_start: 0.0, t_end: 8.0}]}]}

``scene`` is ``PATH#scenario_id`` (or ``PATH#index``) relative to a data root (``PROSIM_TEST_DATA``, default
``../shared/data``) or ``embedded#N``. ``prompt`` is a :class:`prosim.prompts.ScenePrompts` (agents by scene
id; only action and interaction tags are scored). Every agent the prompt names must be referenced in the
text (``<A{i}>`` = ``scene.agents[i]``, ``<ego>`` = the SDC) and the other way round.

:func:`evaluate_text_set` rolls out, per entry, with nothing but text as the prompt:

* ``free``: the entry's sentence;
* ``template``: :func:`prosim.labels.text.describe_prompts`, the labeler's template wording of the same
  structured prompt (seeded by ``seed`` and the entry id);
* ``unconditional``: no text, the reference a policy reaches without being told;

and scores each rollout against the entry's structured prompt with :func:`prosim.labels.score_rollout`.
An entry *passes* when every tag of its prompt passes (the rule the text prompts of ``score_rollout`` use);
the tag-level pass rate and the mean score are reported too, overall and per feature. Every rollout names
all agents valid at the current step (empty prompts), so the three conditions see the same agent slots;
the three conditions of a chunk of entries are three ``Simulator.rollout`` calls with the same seed and
the entry in the same row (common random numbers: a policy that ignores text scores identically in all
three). It also reports how many tokens each text is for the model's text
module (and how many were cut off by its ``max_text_tokens``) and whether the sentence grammar
(:func:`prosim.labels.parse_sentence`) reads the free sentence back to the same tags.
"""

from __future__ import annotations

import logging
import math
import os
import time
import zlib
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from prosim.errors import ConfigError, FormatError, PromptValidationError
from prosim.prompts import AGENT_REF_PATTERN, AgentPrompts, ScenePrompts
from prosim.scene import Scene

log = logging.getLogger(__name__)

#: The conditions rolled out per entry, in report order.
CONDITIONS = ("free", "template", "unconditional")
EMBEDDED_PREFIX = "embedded"


@dataclass(frozen=True)
class TextSetEntry:
    """One sentence of a text set.

    Attributes:
        id: unique name of the entry (``fw001``).
        scene: ``PATH#scenario_id`` relative to the data root, or ``embedded#N``.
        text: the free-wording sentence (``<A{i}>`` / ``<ego>`` references).
        prompt: the structured prompt it means (action / interaction tags; agents by scene id).
        features: labels such as ``synonym``, ``relative-time``, ``multi-agent``, ``ego``.
    """

    id: str
    scene: str
    text: str
    prompt: ScenePrompts
    features: tuple[str, ...] = ()

    @property
    def num_tags(self) -> int:
        return sum(len(a.actions) for a in self.prompt.agents) + len(self.prompt.interactions)


@dataclass(frozen=True)
class TextSetConfig:
    """Settings of :func:`evaluate_text_set`.

    Attributes:
        seed: rollout seed (all rollouts of a scene use it) and seed of the template wording.
        device: torch device of the rollouts.
        batch_size: entries of one scene per ``Simulator.rollout`` call (one call per condition).
        horizon_s: label / score window in seconds.
        max_agents: agent slots of the collate config; caps only the log-context agents (every agent valid
            at the current step is simulated, however many).
    """

    seed: int = 0
    device: str = "cpu"
    batch_size: int = 8
    horizon_s: float = 8.0
    max_agents: int = 128

    def __post_init__(self) -> None:
        for name in ("batch_size", "max_agents"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"expected a positive integer, got {v!r}", field=f"TextSetConfig.{name}")


# --------------------------------------------------------------------------------------------------
# Reading and checking
# --------------------------------------------------------------------------------------------------


def load_text_set(path: str | os.PathLike[str]) -> list[TextSetEntry]:
    """Read a text-set YAML file. Raises :class:`FormatError` naming the file, the entry and the field."""
    import yaml

    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf-8"))
    except OSError as err:
        raise FormatError(f"cannot read the text set: {err.strerror or err}", path=p) from None
    except yaml.YAMLError as err:
        raise FormatError(f"not valid YAML: {str(err).splitlines()[0]}", path=p) from None
    if not isinstance(doc, Mapping) or not isinstance(doc.get("entries"), list):
        raise FormatError("expected a mapping with a list `entries`", path=p, field="entries")
    if doc.get("version", 1) != 1:
        raise FormatError(
            f"unsupported text-set version {doc.get('version')!r}; expected 1", path=p, field="version"
        )
    out: list[TextSetEntry] = []
    seen: set[str] = set()
    for k, raw in enumerate(doc["entries"]):
        where = f"entries[{k}]"
        if not isinstance(raw, Mapping):
            raise FormatError("expected a mapping", path=p, record=k, field=where)
        for key in ("id", "scene", "text", "prompt"):
            if key not in raw:
                raise FormatError(f"missing `{key}`", path=p, record=k, field=f"{where}.{key}")
        for key in ("id", "scene", "text"):
            if not isinstance(raw[key], str) or not raw[key].strip():
                raise FormatError(
                    f"`{key}` must be a non-empty string, got {raw[key]!r}",
                    path=p,
                    record=k,
                    field=f"{where}.{key}",
                )
        if raw["id"] in seen:
            raise FormatError(f"entry id {raw['id']!r} appears twice", path=p, record=k, field=f"{where}.id")
        seen.add(raw["id"])
        try:
            prompt = ScenePrompts.model_validate(raw["prompt"])
        except PromptValidationError as err:
            raise FormatError(
                err.message,
                path=p,
                record=k,
                field=f"{where}.prompt" + (f".{err.field}" if err.field else ""),
            ) from None
        if prompt.text:
            raise FormatError(
                "the structured prompt must not carry text (the entry's `text` is the sentence)",
                path=p,
                record=k,
                field=f"{where}.prompt.text",
            )
        feats = raw.get("features", []) or []
        if not isinstance(feats, list) or not all(isinstance(f, str) for f in feats):
            raise FormatError(
                "`features` must be a list of strings", path=p, record=k, field=f"{where}.features"
            )
        entry = TextSetEntry(str(raw["id"]), str(raw["scene"]), str(raw["text"]), prompt, tuple(feats))
        if entry.num_tags == 0:
            raise FormatError(
                "the structured prompt has no action or interaction tag to score",
                path=p,
                record=k,
                field=f"{where}.prompt",
            )
        out.append(entry)
    if not out:
        raise FormatError("the text set has no entries", path=p, field="entries")
    return out


def scene_path(spec: str, data_root: str | os.PathLike[str]) -> Path | None:
    """The data file of a scene spec (None for ``embedded#N``)."""
    if spec == EMBEDDED_PREFIX or spec.startswith(EMBEDDED_PREFIX + "#"):
        return None
    return Path(data_root) / spec.partition("#")[0]


def load_entry_scene(spec: str, data_root: str | os.PathLike[str]) -> Scene:
    """Load the scene of a spec: ``embedded#N`` or ``PATH#fragment`` relative to ``data_root``."""
    from prosim.api import load_scene

    path = scene_path(spec, data_root)
    if path is None:
        return load_scene(spec)
    frag = spec.partition("#")[2]
    return load_scene(f"{path}#{frag}" if frag else str(path))


def check_entry(entry: TextSetEntry, scene: Scene, horizon: float = 8.0) -> None:
    """Check an entry against its scene: prompt valid for the scene, every text reference names an agent of
    the scene that is valid at the current step, and the text names exactly the prompt's agents.

    Raises :class:`PromptValidationError` whose message starts with the entry id.
    """
    try:
        entry.prompt.validate_for(scene, horizon)
    except PromptValidationError as err:
        raise PromptValidationError(f"{entry.id}: {err.message}", field=err.field) from None
    named: set[str] = set()
    cur = scene.current_index
    for m in AGENT_REF_PATTERN.finditer(entry.text):
        if m.group(2):
            if scene.sdc_index is None:
                raise PromptValidationError(
                    f"{entry.id}: the text names <ego> but scene {scene.scenario_id} has no SDC", field="text"
                )
            i = int(scene.sdc_index)
        else:
            i = int(m.group(1))
            if i >= scene.num_agents:
                raise PromptValidationError(
                    f"{entry.id}: the text names {m.group(0)} but scene "
                    f"{scene.scenario_id} has {scene.num_agents} agents",
                    field="text",
                )
        if not bool(scene.agents.valid[i, cur]):
            raise PromptValidationError(
                f"{entry.id}: {m.group(0)} is not valid at the current step of scene "
                f"{scene.scenario_id}, so it is not simulated",
                field="text",
            )
        named.add(scene.agents.ids[i])
    prompted = {a.agent for a in entry.prompt.agents if a.actions}
    prompted |= {a for it in entry.prompt.interactions for a in it.agents}
    if named != prompted:
        parts = []
        if named - prompted:
            parts.append(f"the text names agents {sorted(named - prompted)} that the prompt has no tag for")
        if prompted - named:
            parts.append(f"the prompt tags agents {sorted(prompted - named)} that the text does not name")
        raise PromptValidationError(
            f"{entry.id}: {' and '.join(parts)}; expected the same agents", field="text"
        )


# --------------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------------


def template_text(entry: TextSetEntry, scene: Scene, seed: int, horizon: float) -> str:
    """The labeler's template wording of the entry's structured prompt (one sentence per line)."""
    from prosim.labels.text import describe_prompts

    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(entry.id.encode())])
    return "\n".join(s.text for s in describe_prompts(scene, entry.prompt, rng, horizon=horizon))


def _read_tags(text: str, scene: Scene, horizon: float, free: bool) -> list[tuple[Any, ...]] | None:
    """The tag keys the sentence grammar (and with ``free`` the free-wording reader, for the sentences the
    grammar does not cover) reads from every line, or None when a line reads as nothing."""
    from prosim.labels.text import read_sentence

    got = []
    for line in text.splitlines():
        parsed = read_sentence(line, scene, horizon, free)
        if parsed is None:
            return None
        got += [t.key() for t in parsed.tags]
    return got


def _entry_tags(entry: TextSetEntry) -> list[tuple[Any, ...]]:
    want = [
        (t.tag.value, (a.agent,), round(t.t_start, 1), round(t.t_end, 1))
        for a in entry.prompt.agents
        for t in a.actions
    ]
    want += [
        (it.tag.value, tuple(it.agents), round(it.t_start, 1), round(it.t_end, 1))
        for it in entry.prompt.interactions
    ]
    return want


def _same_tags(text: str, entry: TextSetEntry, scene: Scene, horizon: float) -> bool:
    """Whether the sentence grammar reads ``text`` back to exactly the entry's tags (agents and times to 0.1 s)."""
    return _read_back(text, entry, scene, horizon, free=False)[0]


def _read_back(text: str, entry: TextSetEntry, scene: Scene, horizon: float, free: bool) -> tuple[bool, bool]:
    """Whether ``text`` reads back to exactly the entry's tags, and to its tags and agents whatever their
    times."""
    got, want = _read_tags(text, scene, horizon, free), _entry_tags(entry)
    if got is None:
        return False, False
    return sorted(got) == sorted(want), sorted(g[:2] for g in got) == sorted(w[:2] for w in want)


def _text_module(policy: Any) -> Any:
    return getattr(getattr(policy, "generator", None), "text", None)


def _token_count(module: Any, text: str) -> tuple[int | None, bool]:
    """``(tokens, truncated)`` of ``text`` for the text module (``(None, False)`` without one)."""
    if module is None or not text:
        return None, False
    tokens, read = module.tokens_read(text)
    return tokens, read < tokens


def _simulator(policy: Any, scene: Scene, config: TextSetConfig) -> Any:
    """A Simulator that keeps every agent valid at the current step (see :func:`prosim.eval.screen.eval_simulator`)."""
    from prosim.eval.screen import eval_simulator

    return eval_simulator(policy, config.device, config.max_agents)


def _score(
    scene: Scene, entry: TextSetEntry, ro: Any, b: int, lane_index: Any, horizon: float
) -> dict[str, Any]:
    from prosim.labels import ScoreConfig, score_rollout

    ids = [str(a) for a in ro.agent_ids[b]]
    keep = [j for j, a in enumerate(ids) if a not in ("", "None")]
    rep = score_rollout(
        scene,
        entry.prompt,
        ro.position[b, 0][keep],
        ro.heading[b, 0][keep],
        ro.valid[b, 0][keep],
        agent_ids=[ids[j] for j in keep],
        config=ScoreConfig(horizon_s=horizon),
        lane_index=lane_index,
    )
    scores = list(rep.scores)
    n = len(scores)
    return {
        "passed": bool(n == entry.num_tags and all(s.passed for s in scores)),
        "tags_passed": int(sum(s.passed for s in scores)),
        "tags": entry.num_tags,
        "mean_score": float(np.mean([s.score for s in scores])) if scores else 0.0,
    }


def evaluate_text_set(
    policy: Any,
    entries: Sequence[TextSetEntry],
    data_root: str | os.PathLike[str],
    config: TextSetConfig = TextSetConfig(),
    name: str = "",
) -> dict[str, Any]:
    """Roll out and score every entry in the three :data:`CONDITIONS` (see the module doc).

    Entries whose data file is not under ``data_root`` are skipped (counted, with the missing paths in
    ``notes``); an entry that does not fit its scene raises :class:`PromptValidationError`.

    Returns a JSON-ready dict: ``summary`` (per condition: ``n``, ``pass_rate``, ``tag_pass_rate``,
    ``mean_score``), ``by_feature`` (the same per feature and condition), ``tokens`` (per condition: mean and
    max tokens of the text, and how many texts were truncated), ``grammar_reads_free`` (fraction of free
    sentences :func:`prosim.labels.parse_sentence` reads back to the entry's tags), ``entries`` (per entry
    results and both texts), ``runtime_s``, ``notes``.
    """
    from prosim.eval.realism import sim_agent_indices
    from prosim.labels import ScoreConfig
    from prosim.labels.lanes import LaneIndex

    by_scene: dict[str, list[TextSetEntry]] = defaultdict(list)
    for e in entries:
        by_scene[e.scene].append(e)
    module = _text_module(policy)
    max_tokens = getattr(module, "token_limit", None)
    notes: list[str] = []
    missing: list[str] = []
    skipped = 0
    results: list[dict[str, Any]] = []
    t_roll = 0.0
    t0 = time.perf_counter()
    if module is None:
        notes.append(
            "the policy has no text module: the free and template rollouts equal the unconditional one"
        )
    for spec, group in by_scene.items():
        path = scene_path(spec, data_root)
        if path is not None and not path.exists():
            missing.append(str(path))
            skipped += len(group)
            continue
        scene = load_entry_scene(spec, data_root)
        horizon = config.horizon_s
        for e in group:
            check_entry(e, scene, horizon)
        live = [scene.agents.ids[k] for k in sim_agent_indices(scene)]
        base = tuple(AgentPrompts(agent=a) for a in live)
        texts = {
            e.id: {
                "free": e.text,
                "template": template_text(e, scene, config.seed, horizon),
                "unconditional": None,
            }
            for e in group
        }
        sim = _simulator(policy, scene, config)
        lane_index = LaneIndex.build(scene.map, ScoreConfig().thresholds)
        for start in range(0, len(group), config.batch_size):
            chunk = group[start : start + config.batch_size]
            per: dict[str, dict[str, Any]] = {
                e.id: {"id": e.id, "scene": spec, "features": list(e.features)} for e in chunk
            }
            # one call per condition with the same seed: entry k is row k of each, so its three rollouts draw
            # the same noise (common random numbers) and differ only by the text
            for cond in CONDITIONS:
                prompts = [
                    ScenePrompts(scenario_id=scene.scenario_id, agents=base, text=texts[e.id][cond])
                    for e in chunk
                ]
                t1 = time.perf_counter()
                ro = sim.rollout([scene] * len(chunk), prompts, num_rollouts=1, seed=config.seed)
                t_roll += time.perf_counter() - t1
                for b, e in enumerate(chunk):
                    res = _score(scene, e, ro, b, lane_index, horizon)
                    text = texts[e.id][cond]
                    if text is not None:
                        tokens, truncated = _token_count(module, text)
                        res.update(text=text, tokens=tokens, truncated=truncated)
                    if cond == "template":
                        res["grammar_reads"] = _same_tags(text or "", e, scene, horizon)
                    per[e.id][cond] = res
            for e in chunk:
                per[e.id]["grammar_reads_free"] = _same_tags(e.text, e, scene, horizon)
                exact, tags = _read_back(e.text, e, scene, horizon, free=True)
                per[e.id]["reader_reads_free"], per[e.id]["reader_reads_free_tags"] = exact, tags
                results.append(per[e.id])
    if missing:
        notes.append(
            f"skipped {skipped} entries whose data is missing under {data_root}: {sorted(set(missing))[:5]}"
        )
    bad_template = [r["id"] for r in results if not r["template"].get("grammar_reads", True)]
    if bad_template:
        notes.append(f"the grammar does not read the template text of {bad_template[:5]} back to its prompt")
    return {
        "name": name,
        "data_root": str(data_root),
        "num_entries": len(results),
        "skipped_entries": len(entries) - len(results),
        "config": {
            "seed": config.seed,
            "device": config.device,
            "batch_size": config.batch_size,
            "horizon_s": config.horizon_s,
        },
        "max_text_tokens": max_tokens,
        "summary": _summarise(results),
        "by_feature": _by_feature(results),
        "tokens": _tokens(results),
        **{
            key: float(np.mean([r[key] for r in results])) if results else math.nan
            for key in ("grammar_reads_free", "reader_reads_free", "reader_reads_free_tags")
        },
        "entries": results,
        "runtime_s": {"rollouts": t_roll, "total": time.perf_counter() - t0},
        "notes": notes,
    }


def _summarise(results: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for c in CONDITIONS:
        rs = [r[c] for r in results if c in r]
        if not rs:
            continue
        tags = sum(x["tags"] for x in rs)
        out[c] = {
            "n": len(rs),
            "pass_rate": float(np.mean([x["passed"] for x in rs])),
            "tag_pass_rate": float(sum(x["tags_passed"] for x in rs) / tags) if tags else math.nan,
            "mean_score": float(np.mean([x["mean_score"] for x in rs])),
        }
    return out


def _by_feature(results: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    feats = sorted({f for r in results for f in r["features"]})
    return {f: _summarise([r for r in results if f in r["features"]]) for f in feats}


def _tokens(results: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for c in ("free", "template"):
        toks = [r[c]["tokens"] for r in results if r.get(c, {}).get("tokens") is not None]
        if toks:
            out[c] = {
                "mean": float(np.mean(toks)),
                "max": int(max(toks)),
                "truncated": int(sum(r[c]["truncated"] for r in results)),
            }
    return out


def text_set_markdown(report: Mapping[str, Any]) -> str:
    """The summary and per-feature tables of a :func:`evaluate_text_set` report as Markdown."""
    title = (
        f"### Text following on the wording-robustness set ({report.get('name') or 'policy'}, "
        f"{report['num_entries']} sentences)"
    )
    lines = [title, "", "| Rollout | sentences passed | tags passed | mean score |", "|---|---:|---:|---:|"]
    for c, s in report["summary"].items():
        lines.append(
            f"| {c} | {100 * s['pass_rate']:.1f} % | {100 * s['tag_pass_rate']:.1f} % | "
            f"{s['mean_score']:.3f} |"
        )
    lines += ["", "| Feature | n | free | template | unconditional |", "|---|---:|---:|---:|---:|"]
    for f, s in report["by_feature"].items():
        cells = [f"{100 * s[c]['pass_rate']:.1f} %" if c in s else "–" for c in CONDITIONS]
        lines.append(f"| {f} | {s.get('free', {}).get('n', 0)} | " + " | ".join(cells) + " |")
    tok = report.get("tokens") or {}
    if tok:
        lines += [
            "",
            "Tokens per text: "
            + "; ".join(
                f"{c} mean {v['mean']:.1f}, max {v['max']}, truncated {v['truncated']}"
                for c, v in tok.items()
            )
            + f" (max_text_tokens {report.get('max_text_tokens')}).",
        ]
    lines.append(
        f"The sentence grammar reads {100 * report['grammar_reads_free']:.1f} % of the free sentences back "
        "to their tags; with the free-wording reader (`text.interpret: free`) "
        f"{100 * report.get('reader_reads_free', math.nan):.1f} % (the same tags and agents whatever their "
        f"times: {100 * report.get('reader_reads_free_tags', math.nan):.1f} %)."
    )
    for n in report.get("notes", []):
        lines.append(f"Note: {n}")
    return "\n".join(lines) + "\n"


__all__ = [
    "CONDITIONS",
    "TextSetConfig",
    "TextSetEntry",
    "check_entry",
    "evaluate_text_set",
    "load_entry_scene",
    "load_text_set",
    "scene_path",
    "template_text",
    "text_set_markdown",
]
