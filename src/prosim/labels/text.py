"""Scene text: an offline template-and-paraphrase generator and the sentence grammar that parses its
sentences back to tags.

Sentences (paper Appendix B.3) are of three kinds:

* ``action``: one agent's action tags, alone, combined ("... accelerate and turn left ..."), in a
  temporal transition ("..., then ..."), or shared by several agents ("<A1>, <A4> and <A7> ...");
* ``interaction``: a relation between two agents (follow, drive parallel, merge, overtake, yield);
* ``scene``: scene properties (agent counts, how many are parked, how busy the scene is).

Agents are written ``<A{i}>`` (index in ``scene.agents``) or ``<ego>`` (the SDC). Every time is stated
in seconds after the current step, with one decimal, never beyond the label horizon. The grammar
(:func:`parse_sentence`) inverts every template: it returns the tags (with agent ids and times) or
the scene properties a sentence states.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from prosim.prompts import (
    AGENT_REF_PATTERN,
    ActionType,
    InteractionType,
    ScenePrompts,
    agent_ref,
)
from prosim.scene import AgentType, Scene

_A = ActionType
#: Verb phrases per action: (imperative / plural form, third-person singular form).
ACTION_PHRASES: dict[ActionType, tuple[tuple[str, str], ...]] = {
    _A.ACCELERATE: (("accelerate", "accelerates"), ("speed up", "speeds up"), ("gain speed", "gains speed")),
    _A.DECELERATE: (
        ("decelerate", "decelerates"),
        ("slow down", "slows down"),
        ("reduce its speed", "reduces its speed"),
    ),
    _A.KEEP_SPEED: (
        ("keep a steady speed", "keeps a steady speed"),
        ("maintain its speed", "maintains its speed"),
        ("hold a constant speed", "holds a constant speed"),
    ),
    _A.STOPPING: (
        ("come to a stop", "comes to a stop"),
        ("stop", "stops"),
        ("stay stopped", "stays stopped"),
    ),
    _A.PARKED: (
        ("stay parked", "stays parked"),
        ("remain stationary", "remains stationary"),
        ("stand still", "stands still"),
    ),
    _A.LEFT_TURN: (("turn left", "turns left"), ("make a left turn", "makes a left turn")),
    _A.RIGHT_TURN: (("turn right", "turns right"), ("make a right turn", "makes a right turn")),
    _A.STRAIGHT: (
        ("drive straight", "drives straight"),
        ("go straight", "goes straight"),
        ("keep moving straight", "keeps moving straight"),
    ),
    _A.LEFT_LANE_CHANGE: (
        ("change to the left lane", "changes to the left lane"),
        ("move into the left lane", "moves into the left lane"),
        ("do a left lane change", "does a left lane change"),
    ),
    _A.RIGHT_LANE_CHANGE: (
        ("change to the right lane", "changes to the right lane"),
        ("move into the right lane", "moves into the right lane"),
        ("do a right lane change", "does a right lane change"),
    ),
    _A.KEEP_LANE: (("keep its lane", "keeps its lane"), ("stay in its lane", "stays in its lane")),
}
_I = InteractionType
#: Interaction phrases: (imperative, third person), with {a} and {b} the agents.
INTERACTION_PHRASES: dict[InteractionType, tuple[tuple[str, str], ...]] = {
    _I.FOLLOWING: (("follow {b}", "follows {b}"), ("drive behind {b}", "drives behind {b}")),
    _I.PARALLEL_DRIVING: (
        ("drive parallel to {b} on its left", "drives parallel to {b} on its left"),
        ("drive alongside {b} on the left side", "drives alongside {b} on the left side"),
    ),
    _I.MERGING: (
        ("merge into the lane of {b} ahead of it", "merges into the lane of {b} ahead of it"),
        ("cut in ahead of {b}", "cuts in ahead of {b}"),
    ),
    _I.BYPASSING: (("overtake {b}", "overtakes {b}"), ("pass {b}", "passes {b}")),
    _I.YIELDING: (("yield to {b}", "yields to {b}"), ("wait for {b} to cross", "waits for {b} to cross")),
}
LEADS = ("Let", "Have", "Make")
LEADS_TO = ("Instruct", "Command", "Direct", "Ask")
TYPE_NOUNS = {
    int(AgentType.VEHICLE): ("vehicle", "car"),
    int(AgentType.PEDESTRIAN): ("pedestrian",),
    int(AgentType.CYCLIST): ("cyclist",),
    int(AgentType.OTHER): ("agent",),
}


@dataclass(frozen=True)
class ParsedTag:
    """A tag stated by a sentence: ``tag`` name, ``agents`` (scene ids; one for actions, two for
    interactions), interval in seconds."""

    tag: str
    agents: tuple[str, ...]
    t_start: float
    t_end: float

    def key(self) -> tuple[str, tuple[str, ...], float, float]:
        return (self.tag, self.agents, round(self.t_start, 1), round(self.t_end, 1))


@dataclass(frozen=True)
class Sentence:
    """A generated or parsed sentence: ``kind`` (``action``/``interaction``/``scene``), its ``tags``
    and, for scene sentences, its ``properties``."""

    text: str
    kind: str
    tags: tuple[ParsedTag, ...] = ()
    properties: tuple[tuple[str, Any], ...] = field(default=())

    def same_content(self, other: Sentence) -> bool:
        """Same kind, same tags (times to 0.1 s) and same properties."""
        return (
            self.kind == other.kind
            and sorted(t.key() for t in self.tags) == sorted(t.key() for t in other.tags)
            and dict(self.properties) == dict(other.properties)
        )


# ------------------------------------------------------------------------------------------ times
def _num(x: float) -> str:
    return f"{x:.1f}"


def time_phrase(t0: float, t1: float, horizon: float, rng: np.random.Generator) -> str:
    """A phrase for the interval ``[t0, t1]`` seconds (``horizon`` = the label horizon)."""
    start, end = t0 <= 1e-6, t1 >= horizon - 1e-6
    if start and end:
        opts = ["throughout the scenario", f"for the whole {_num(horizon)} seconds", "from start to finish"]
    elif start:
        opts = [
            f"for the first {_num(t1)} seconds",
            f"until {_num(t1)} s",
            f"from the start until {_num(t1)} s",
        ]
    elif end:
        opts = [f"from {_num(t0)} s until the end", f"after {_num(t0)} seconds", f"starting at {_num(t0)} s"]
    else:
        opts = [f"from {_num(t0)} s to {_num(t1)} s", f"between {_num(t0)} and {_num(t1)} seconds"]
    return opts[int(rng.integers(len(opts)))]


_F = r"(\d+(?:\.\d+)?)"
_TIME_PATTERNS: tuple[tuple[re.Pattern[str], str], ...] = tuple(
    (re.compile(r"\s*,?\s+" + p + r"$"), k)
    for p, k in (
        (r"throughout the scenario", "all"),
        (r"for the whole " + _F + r" seconds", "first"),
        (r"from start to finish", "all"),
        (r"for the first " + _F + r" seconds", "first"),
        (r"from the start until " + _F + r" s", "first"),
        (r"until " + _F + r" s", "first"),
        (r"from " + _F + r" s until the end", "last"),
        (r"after " + _F + r" seconds", "last"),
        (r"starting at " + _F + r" s", "last"),
        (r"from " + _F + r" s to " + _F + r" s", "both"),
        (r"between " + _F + r" and " + _F + r" seconds", "both"),
    )
)


def _split_time(clause: str, horizon: float) -> tuple[str, tuple[float, float]] | None:
    for pat, kind in _TIME_PATTERNS:
        m = pat.search(clause)
        if m:
            g = [float(x) for x in m.groups()]
            if kind == "all":
                interval = (0.0, horizon)
            elif kind == "first":
                interval = (0.0, g[0])
            elif kind == "last":
                interval = (g[0], horizon)
            else:
                interval = (g[0], g[1])
            return clause[: m.start()].strip(), interval
    return None


# ------------------------------------------------------------------------------------------ refs
def _ref_list(refs: list[str]) -> str:
    return refs[0] if len(refs) == 1 else ", ".join(refs[:-1]) + " and " + refs[-1]


def _noun(scene: Scene, idx: int, rng: np.random.Generator) -> str:
    if rng.random() < 0.7:
        return ""
    nouns = TYPE_NOUNS.get(int(scene.agents.types[idx]), ("agent",))
    return nouns[int(rng.integers(len(nouns)))] + " "


def _plural(phrase: str) -> str:
    return phrase.replace(" its ", " their ").replace(" its", " their")


def _normal(phrase: str) -> str:
    return " ".join(phrase.lower().replace(" their ", " its ").replace(" their", " its").split())


_PHRASE_TO_ACTION: dict[str, ActionType] = {}
for _t, _forms in ACTION_PHRASES.items():
    for _base, _third in _forms:
        _PHRASE_TO_ACTION[_normal(_base)] = _t
        _PHRASE_TO_ACTION[_normal(_third)] = _t
_INTERACTION_RES: list[tuple[re.Pattern[str], InteractionType]] = []
for _t, _forms in INTERACTION_PHRASES.items():
    for _pair in _forms:
        for _form in _pair:
            body = re.escape(_form).replace(re.escape("{b}"), r"(<[^>]+>)")
            _INTERACTION_RES.append(
                (
                    re.compile(
                        r"^(?:(?:Let|Have|Make)\s+)?(?:the\s+)?(?:\w+\s+)?(<[^>]+>)\s+(?:to\s+)?"
                        + body
                        + r"$",
                        re.IGNORECASE,
                    ),
                    _t,
                )
            )

_REF = r"<(?:A_?\d+|ego)>"
_SUBJECT = re.compile(
    r"^(?:(Let|Have|Make|Instruct|Command|Direct|Ask)\s+)?((?:(?:the\s+)?(?:vehicle|car|pedestrian|cyclist|agent)\s+)?"
    + _REF
    + r"(?:\s*(?:,|and)\s*(?:(?:the\s+)?(?:vehicle|car|pedestrian|cyclist|agent)\s+)?"
    + _REF
    + r")*)\s+(?:to\s+)?(.*)$",
    re.IGNORECASE,
)


def _resolve_refs(text: str, scene: Scene) -> list[str] | None:
    out = []
    for m in AGENT_REF_PATTERN.finditer(text):
        if m.group(2):
            out.append(scene.sdc_id)
        else:
            i = int(m.group(1))
            if i >= scene.num_agents:
                return None
            out.append(scene.agents.ids[i])
    return out


# ------------------------------------------------------------------------------------------ scene facts
_SCENE_RES = (
    (
        re.compile(r"^The scene has (\d+) vehicles?, (\d+) pedestrians? and (\d+) cyclists?$"),
        ("vehicles", "pedestrians", "cyclists"),
    ),
    (
        re.compile(r"^(\d+) of the (\d+) prompted agents stay parked throughout the scenario$"),
        ("parked", "agents"),
    ),
    (
        re.compile(r"^This is a (busy|quiet) scene: (\d+) of (\d+) agents accelerate at some point$"),
        ("activity", "accelerating", "agents"),
    ),
    (
        re.compile(r"^(\d+) agents keep their lanes for the whole (\d+(?:\.\d+)?) seconds$"),
        ("keep_lane_all", "horizon"),
    ),
)


def _scene_sentences(scene: Scene, prompts: ScenePrompts, horizon: float) -> list[Sentence]:
    counts = scene.agents.counts_by_type()
    out = []
    v, p, c = counts["vehicle"], counts["pedestrian"], counts["cyclist"]
    out.append(
        Sentence(
            f"The scene has {v} vehicle{'s' * (v != 1)}, {p} pedestrian{'s' * (p != 1)} and "
            f"{c} cyclist{'s' * (c != 1)}.",
            "scene",
            properties=(("vehicles", v), ("pedestrians", p), ("cyclists", c)),
        )
    )
    n = len(prompts.agents)
    if n:
        parked = sum(
            any(
                t.tag == ActionType.PARKED and t.t_start <= 1e-6 and t.t_end >= horizon - 1e-6
                for t in a.actions
            )
            for a in prompts.agents
        )
        out.append(
            Sentence(
                f"{parked} of the {n} prompted agents stay parked throughout the scenario.",
                "scene",
                properties=(("parked", parked), ("agents", n)),
            )
        )
        acc = sum(any(t.tag == ActionType.ACCELERATE for t in a.actions) for a in prompts.agents)
        busy = "busy" if acc * 3 >= n else "quiet"
        out.append(
            Sentence(
                f"This is a {busy} scene: {acc} of {n} agents accelerate at some point.",
                "scene",
                properties=(("activity", busy), ("accelerating", acc), ("agents", n)),
            )
        )
    return out


def _parse_scene(text: str) -> Sentence | None:
    for pat, names in _SCENE_RES:
        m = pat.match(text)
        if m:
            vals = [
                g if not g.replace(".", "").isdigit() else (float(g) if "." in g else int(g))
                for g in m.groups()
            ]
            return Sentence(text, "scene", properties=tuple(zip(names, vals)))
    return None


# ------------------------------------------------------------------------------------------ generator
def generate_text(
    scene: Scene,
    prompts: ScenePrompts,
    rng: np.random.Generator,
    *,
    horizon: float = 8.0,
    num_sentences: int = 20,
) -> list[Sentence]:
    """About ``num_sentences`` sentences describing ``prompts`` (tags of ``scene``), seeded by ``rng``.

    Mixes scene properties, interactions, temporal transitions, combined and shared actions and
    single actions, preferring rarer tags; every sentence names only agents of ``scene``.
    """
    index = {aid: i for i, aid in enumerate(scene.agents.ids)}
    sdc = scene.sdc_index

    def ref(aid: str) -> str:
        return agent_ref(index[aid], sdc)

    def pick(options: tuple[Any, ...]) -> Any:
        return options[int(rng.integers(len(options)))]

    def subject(aids: list[str], third: bool) -> str:
        refs = [(_noun(scene, index[a], rng) if len(aids) == 1 else "") + ref(a) for a in aids]
        if third:
            return _ref_list(refs)
        if rng.random() < 0.5:
            return f"{pick(LEADS)} {_ref_list(refs)}"
        return f"{pick(LEADS_TO)} {_ref_list(refs)} to"

    def vp(tag: ActionType, third: bool, plural: bool = False) -> str:
        base, third_form = pick(ACTION_PHRASES[tag])
        return _plural(base) if plural else (third_form if third else base)

    out: list[Sentence] = []
    scene_sents = _scene_sentences(scene, prompts, horizon)
    rng.shuffle(scene_sents)  # type: ignore[arg-type]
    out.extend(scene_sents[:2])

    inter = list(prompts.interactions)
    order = rng.permutation(len(inter)) if inter else []
    for k in list(order)[:4]:
        it = inter[int(k)]
        third = bool(rng.random() < 0.5)
        a, b = it.agents
        form = pick(INTERACTION_PHRASES[it.tag])[1 if third else 0]
        lead = "" if third else f"{pick(LEADS)} "
        text = f"{lead}{ref(a)} {form.format(b=ref(b))} {time_phrase(it.t_start, it.t_end, horizon, rng)}."
        out.append(
            Sentence(
                text[0].upper() + text[1:],
                "interaction",
                (ParsedTag(it.tag.value, (a, b), it.t_start, it.t_end),),
            )
        )

    # per-agent facts
    singles: list[tuple[str, Any]] = []
    transitions: list[tuple[str, Any, Any]] = []
    combos: list[tuple[str, Any, Any]] = []
    shared: dict[tuple[str, float, float], list[str]] = {}
    for ap in prompts.agents:
        tags = sorted(ap.actions, key=lambda t: (t.t_start, t.tag.value))
        for t in tags:
            singles.append((ap.agent, t))
            shared.setdefault((t.tag.value, t.t_start, t.t_end), []).append(ap.agent)
        for g in ("speed", "turn", "lane"):
            seq = [t for t in tags if t.tag.group == g]
            for x, y in itertools.pairwise(seq):
                transitions.append((ap.agent, x, y))
        for i, x in enumerate(tags):
            for y in tags[i + 1 :]:
                if (
                    x.tag.group != y.tag.group
                    and abs(x.t_start - y.t_start) < 1e-6
                    and abs(x.t_end - y.t_end) < 1e-6
                ):
                    combos.append((ap.agent, x, y))
    groups = [(k, v) for k, v in shared.items() if len(v) >= 2]

    def emit_transition(agent: str, x: Any, y: Any) -> Sentence:
        third = bool(rng.random() < 0.5)
        join = " and then " if third else ", then "
        text = (
            f"{subject([agent], third)} {vp(x.tag, third)} {time_phrase(x.t_start, x.t_end, horizon, rng)}"
            f"{join}{vp(y.tag, third)} {time_phrase(y.t_start, y.t_end, horizon, rng)}."
        )
        return Sentence(
            text[0].upper() + text[1:],
            "action",
            (
                ParsedTag(x.tag.value, (agent,), x.t_start, x.t_end),
                ParsedTag(y.tag.value, (agent,), y.t_start, y.t_end),
            ),
        )

    def emit_combo(agent: str, x: Any, y: Any) -> Sentence:
        third = bool(rng.random() < 0.5)
        text = f"{subject([agent], third)} {vp(x.tag, third)} and {vp(y.tag, third)} {time_phrase(x.t_start, x.t_end, horizon, rng)}."
        return Sentence(
            text[0].upper() + text[1:],
            "action",
            (
                ParsedTag(x.tag.value, (agent,), x.t_start, x.t_end),
                ParsedTag(y.tag.value, (agent,), y.t_start, y.t_end),
            ),
        )

    def emit_group(key: tuple[str, float, float], agents: list[str]) -> Sentence:
        agents = agents[:5]
        tag = ActionType(key[0])
        text = f"{subject(agents, False)} {vp(tag, False, plural=True)} {time_phrase(key[1], key[2], horizon, rng)}."
        return Sentence(
            text[0].upper() + text[1:],
            "action",
            tuple(ParsedTag(tag.value, (a,), key[1], key[2]) for a in agents),
        )

    def emit_single(agent: str, t: Any) -> Sentence:
        third = bool(rng.random() < 0.5)
        text = (
            f"{subject([agent], third)} {vp(t.tag, third)} {time_phrase(t.t_start, t.t_end, horizon, rng)}."
        )
        return Sentence(
            text[0].upper() + text[1:], "action", (ParsedTag(t.tag.value, (agent,), t.t_start, t.t_end),)
        )

    for facts, emit, quota in (
        (transitions, emit_transition, 4),
        (combos, emit_combo, 3),
        (groups, emit_group, 3),
    ):
        if facts and len(out) < num_sentences:
            for k in rng.permutation(len(facts))[:quota]:
                if len(out) >= num_sentences:
                    break
                out.append(emit(*facts[int(k)]))
    if singles and len(out) < num_sentences:
        freq: dict[str, int] = {}
        for _, t in singles:
            freq[t.tag.value] = freq.get(t.tag.value, 0) + 1
        w = np.array([1.0 / freq[t.tag.value] for _, t in singles])
        k = min(num_sentences - len(out), len(singles))
        for i in rng.choice(len(singles), size=k, replace=False, p=w / w.sum()):
            out.append(emit_single(*singles[int(i)]))
    return [out[int(i)] for i in rng.permutation(len(out))]


# ------------------------------------------------------------------------------------------ parser
_NUMBERING = re.compile(r"^\s*\d+\.\s*")


def clean_sentence(line: str) -> str:
    """Strip numbering (``3.``), quotes and surrounding whitespace."""
    return _NUMBERING.sub("", line).strip().strip('"').strip()


def _match_vp(phrase: str) -> list[ActionType] | None:
    p = _normal(phrase)
    if p in _PHRASE_TO_ACTION:
        return [_PHRASE_TO_ACTION[p]]
    if " and " in p:
        parts = p.split(" and ")
        for i in range(1, len(parts)):
            left, right = " and ".join(parts[:i]), " and ".join(parts[i:])
            if left in _PHRASE_TO_ACTION and right in _PHRASE_TO_ACTION:
                return [_PHRASE_TO_ACTION[left], _PHRASE_TO_ACTION[right]]
    return None


def parse_sentence(text: str, scene: Scene, horizon: float = 8.0) -> Sentence | None:
    """The tags (or scene properties) a sentence states, or None if the grammar does not cover it.

    Agents are resolved against ``scene`` (``<A{i}>`` = ``scene.agents.ids[i]``, ``<ego>`` = SDC).
    """
    s = clean_sentence(text).rstrip(".").strip()
    if not s:
        return None
    scene_s = _parse_scene(s)
    if scene_s is not None:
        return Sentence(text, "scene", properties=scene_s.properties)
    split = _split_time(s, horizon)
    if split is None:
        return None
    # interactions: "<a> follows <b> TIME"
    body, interval = split
    for pat, tag in _INTERACTION_RES:
        m = pat.match(body)
        if m:
            refs = _resolve_refs(m.group(1) + m.group(2), scene)
            if refs is None or len(refs) != 2:
                return None
            return Sentence(text, "interaction", (ParsedTag(tag.value, (refs[0], refs[1]), *interval),))
    # actions, maybe a transition "X TIME, then Y TIME" / "X TIME and then Y TIME"
    m = _SUBJECT.match(s)
    if not m:
        return None
    refs = _resolve_refs(m.group(2), scene)
    if not refs:
        return None
    rest = m.group(3)
    clauses = re.split(r",\s*then\s+|\s+and then\s+", rest)
    tags: list[ParsedTag] = []
    for clause in clauses:
        sp = _split_time(clause, horizon)
        if sp is None:
            return None
        vp, (t0, t1) = sp
        acts = _match_vp(vp)
        if acts is None:
            return None
        for a in refs:
            for act in acts:
                tags.append(ParsedTag(act.value, (a,), t0, t1))
    return Sentence(text, "action", tuple(tags))


def parse_text(text: str, scene: Scene, horizon: float = 8.0) -> list[tuple[str, Sentence | None]]:
    """Parse every line of ``text``: ``(line, parsed or None)``."""
    return [
        (line, parse_sentence(line, scene, horizon)) for line in text.splitlines() if clean_sentence(line)
    ]
