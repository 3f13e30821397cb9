"""Scene text: an offline template-and-paraphrase generator and the sentence grammar that parses its
sentences back to tags.

Sentences (paper Appendix B.3) are of three kinds:

* ``action``: one agent's action tags, alone, combined ("... accelerate and turn left ..."), in a
  temporal transition ("..., then ..."), or shared by several agents ("<A1>, <A4> and <A7> ...");
* ``interaction``: a relation between two agents (follow, drive parallel, merge, overtake, yield);
* ``scene``: scene properties (agent counts, how many are parked, how busy the scene is).

Agents are written ``<A{i}>`` (index in ``scene.agents``) or ``<ego>`` (the SDC). Every time is a
number of seconds after the current step (one decimal, or spoken for whole and half seconds:
"two and a half seconds"), or counted back from the end of the label window ("for the last 2.0
seconds"), never beyond the label horizon.

Wording variety (all seeded by the caller's generator, so a seed gives the same text):

* sentence families: imperative with a lead ("Let / Have / Make <A1> ...", "Instruct / Tell / Get
  <A1> to ..."), third person ("<A1> slows down ..."), modal ("<A1> needs to / has to / must ...");
* word orders: the time after the verb phrase or in front ("From 2.0 s to 5.0 s, <A1> ...");
* synonyms: several verb phrases per tag (:data:`ACTION_PHRASES`, :data:`INTERACTION_PHRASES`),
  optional type nouns ("the cyclist <A3>"), "both" / "all" for groups;
* time phrases: about seven wordings per kind of interval (:func:`time_phrase`);
* transitions joined by ", then", "and then", ", after which it" or ", and after that";
* scene properties in two wordings each ("The scene has ..." / "There are ... in this scene").

The grammar (:func:`parse_sentence`) inverts every template: it returns the tags (with agent ids and
times) or the scene properties a sentence states. :func:`describe_prompts` words a given structured
prompt (every action and interaction tag once) in the same templates.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Callable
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
    _A.ACCELERATE: (
        ("accelerate", "accelerates"),
        ("speed up", "speeds up"),
        ("gain speed", "gains speed"),
        ("increase its speed", "increases its speed"),
        ("go faster", "goes faster"),
    ),
    _A.DECELERATE: (
        ("decelerate", "decelerates"),
        ("slow down", "slows down"),
        ("reduce its speed", "reduces its speed"),
        ("lower its speed", "lowers its speed"),
        ("get slower", "gets slower"),
    ),
    _A.KEEP_SPEED: (
        ("keep a steady speed", "keeps a steady speed"),
        ("maintain its speed", "maintains its speed"),
        ("hold a constant speed", "holds a constant speed"),
        ("keep the same speed", "keeps the same speed"),
        ("hold its current speed", "holds its current speed"),
    ),
    _A.STOPPING: (
        ("come to a stop", "comes to a stop"),
        ("stop", "stops"),
        ("stay stopped", "stays stopped"),
        ("brake to a standstill", "brakes to a standstill"),
        ("pull up and wait", "pulls up and waits"),
    ),
    _A.PARKED: (
        ("stay parked", "stays parked"),
        ("remain stationary", "remains stationary"),
        ("stand still", "stands still"),
        ("remain parked", "remains parked"),
        ("stay motionless", "stays motionless"),
    ),
    _A.LEFT_TURN: (
        ("turn left", "turns left"),
        ("make a left turn", "makes a left turn"),
        ("take a left turn", "takes a left turn"),
        ("turn to the left", "turns to the left"),
    ),
    _A.RIGHT_TURN: (
        ("turn right", "turns right"),
        ("make a right turn", "makes a right turn"),
        ("take a right turn", "takes a right turn"),
        ("turn to the right", "turns to the right"),
    ),
    _A.STRAIGHT: (
        ("drive straight", "drives straight"),
        ("go straight", "goes straight"),
        ("keep moving straight", "keeps moving straight"),
        ("continue straight ahead", "continues straight ahead"),
        ("head straight on", "heads straight on"),
    ),
    _A.LEFT_LANE_CHANGE: (
        ("change to the left lane", "changes to the left lane"),
        ("move into the left lane", "moves into the left lane"),
        ("do a left lane change", "does a left lane change"),
        ("switch to the lane on its left", "switches to the lane on its left"),
    ),
    _A.RIGHT_LANE_CHANGE: (
        ("change to the right lane", "changes to the right lane"),
        ("move into the right lane", "moves into the right lane"),
        ("do a right lane change", "does a right lane change"),
        ("switch to the lane on its right", "switches to the lane on its right"),
    ),
    _A.KEEP_LANE: (
        ("keep its lane", "keeps its lane"),
        ("stay in its lane", "stays in its lane"),
        ("remain in its lane", "remains in its lane"),
        ("not change lanes", "does not change lanes"),
    ),
}
_I = InteractionType
#: Interaction phrases: (imperative, third person), with {b} the second agent.
INTERACTION_PHRASES: dict[InteractionType, tuple[tuple[str, str], ...]] = {
    _I.FOLLOWING: (
        ("follow {b}", "follows {b}"),
        ("drive behind {b}", "drives behind {b}"),
        ("queue behind {b}", "queues behind {b}"),
    ),
    _I.PARALLEL_DRIVING: (
        ("drive parallel to {b} on its left", "drives parallel to {b} on its left"),
        ("drive alongside {b} on the left side", "drives alongside {b} on the left side"),
        (
            "drive side by side with {b}, staying on its left",
            "drives side by side with {b}, staying on its left",
        ),
    ),
    _I.MERGING: (
        ("merge into the lane of {b} ahead of it", "merges into the lane of {b} ahead of it"),
        ("cut in ahead of {b}", "cuts in ahead of {b}"),
        ("merge in front of {b}", "merges in front of {b}"),
    ),
    _I.BYPASSING: (
        ("overtake {b}", "overtakes {b}"),
        ("pass {b}", "passes {b}"),
        ("drive past {b}", "drives past {b}"),
    ),
    _I.YIELDING: (
        ("yield to {b}", "yields to {b}"),
        ("wait for {b} to cross", "waits for {b} to cross"),
        ("give {b} the right of way", "gives {b} the right of way"),
    ),
    _I.OVERTAKES: (
        ("overtake {b} and pull in ahead of it", "overtakes {b} and pulls in ahead of it"),
        ("pass {b} and return to its lane ahead of it", "passes {b} and returns to its lane ahead of it"),
        ("complete an overtake of {b}", "completes an overtake of {b}"),
    ),
    _I.CUTS_IN: (
        ("cut in front of {b}", "cuts in front of {b}"),
        ("cut in closely in front of {b}", "cuts in closely in front of {b}"),
        ("squeeze in just ahead of {b}", "squeezes in just ahead of {b}"),
    ),
}
#: Imperative leads followed by the bare verb ("Let <A1> stop") or by "to" ("Ask <A1> to stop").
LEADS = ("Let", "Have", "Make")
LEADS_TO = ("Instruct", "Command", "Direct", "Ask", "Tell", "Get")
#: Modal verbs after the subject: (singular, plural).
MODALS = (("needs to", "need to"), ("has to", "have to"), ("must", "must"))
TYPE_NOUNS = {
    int(AgentType.VEHICLE): ("vehicle", "car"),
    int(AgentType.PEDESTRIAN): ("pedestrian", "person on foot"),
    int(AgentType.CYCLIST): ("cyclist", "bicyclist"),
    int(AgentType.OTHER): ("agent",),
}
#: Nouns for the SDC (``<ego>``).
EGO_NOUNS = ("autonomous vehicle", "AV")
_ALL_NOUNS = sorted({n for ns in TYPE_NOUNS.values() for n in ns} | set(EGO_NOUNS), key=len, reverse=True)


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
_WORD_NUMBERS = {"one": 1, "two": 2, "three": 3, "four": 4, "five": 5, "six": 6, "seven": 7, "eight": 8}
_NUMBER_WORDS = {v: k for k, v in _WORD_NUMBERS.items()}


def _num(x: float) -> str:
    return f"{x:.1f}"


def _spoken(x: float) -> str | None:
    """``x`` seconds in words when it is a whole or half second in [1.5, 8] (not 1: "one seconds")."""
    twice = round(2 * x)
    if abs(2 * x - twice) > 1e-6 or not 3 <= twice <= 16:
        return None
    whole, half = divmod(twice, 2)
    return _NUMBER_WORDS[whole] + (" and a half" if half else "")


def _unspoken(text: str) -> float:
    """Inverse of :func:`_spoken` (digits pass through)."""
    t = text.lower()
    if t[0].isdigit():
        return float(t)
    half = t.endswith(" and a half")
    return _WORD_NUMBERS[t.removesuffix(" and a half")] + 0.5 * half


def time_phrase(t0: float, t1: float, horizon: float, rng: np.random.Generator) -> str:
    """A phrase for the interval ``[t0, t1]`` seconds (``horizon`` = the label horizon)."""
    start, end = t0 <= 1e-6, t1 >= horizon - 1e-6

    def sec(x: float) -> str:  # a number followed by "seconds": digits, or words half of the time
        words = _spoken(x)
        return words if words is not None and rng.random() < 0.5 else _num(x)

    if start and end:
        opts = [
            "throughout the scenario",
            f"for the whole {_num(horizon)} seconds",
            "from start to finish",
            "for the entire scenario",
            "during the whole scene",
        ]
    elif start:
        opts = [
            f"for the first {sec(t1)} seconds",
            f"until {_num(t1)} s",
            f"from the start until {_num(t1)} s",
            f"in the first {sec(t1)} seconds",
            f"during the first {_num(t1)} s",
            f"up to {_num(t1)} s",
            f"for the next {sec(t1)} seconds",
        ]
    elif end:
        opts = [
            f"from {_num(t0)} s until the end",
            f"after {sec(t0)} seconds",
            f"starting at {_num(t0)} s",
            f"from {_num(t0)} s onwards",
            f"once {sec(t0)} seconds have elapsed",
            f"for the last {sec(horizon - t0)} seconds",
        ]
    else:
        opts = [
            f"from {_num(t0)} s to {_num(t1)} s",
            f"between {_num(t0)} and {_num(t1)} seconds",
            f"in the window from {_num(t0)} s to {_num(t1)} s",
            f"starting at {_num(t0)} s and ending at {_num(t1)} s",
            f"from second {_num(t0)} to second {_num(t1)}",
        ]
    return opts[int(rng.integers(len(opts)))]


_F = r"(\d+(?:\.\d+)?)"
#: a number of seconds in digits or words ("two", "three and a half")
_W = r"(\d+(?:\.\d+)?|(?:one|two|three|four|five|six|seven|eight)(?: and a half)?)"
#: (pattern, kind): "all" = whole window, "first" = [0, g0], "last" = [g0, H], "tail" = [H - g0, H],
#: "both" = [g0, g1]. Longer patterns before the ones they end with.
_TIME_TABLE: tuple[tuple[str, str], ...] = (
    (r"throughout the scenario", "all"),
    (r"for the whole " + _F + r" seconds", "first"),
    (r"from start to finish", "all"),
    (r"for the entire scenario", "all"),
    (r"during the whole scene", "all"),
    (r"for the first " + _W + r" seconds", "first"),
    (r"from the start until " + _F + r" s", "first"),
    (r"until " + _F + r" s", "first"),
    (r"in the first " + _W + r" seconds", "first"),
    (r"during the first " + _F + r" s", "first"),
    (r"up to " + _F + r" s", "first"),
    (r"for the next " + _W + r" seconds", "first"),
    (r"from " + _F + r" s until the end", "last"),
    (r"after " + _W + r" seconds", "last"),
    (r"starting at " + _F + r" s and ending at " + _F + r" s", "both"),
    (r"starting at " + _F + r" s", "last"),
    (r"from " + _F + r" s onwards", "last"),
    (r"once " + _W + r" seconds have elapsed", "last"),
    (r"for the last " + _W + r" seconds", "tail"),
    (r"in the window from " + _F + r" s to " + _F + r" s", "both"),
    (r"from " + _F + r" s to " + _F + r" s", "both"),
    (r"between " + _F + r" and " + _F + r" seconds", "both"),
    (r"from second " + _F + r" to second " + _F, "both"),
)
_TIME_PATTERNS: tuple[tuple[re.Pattern[str], str], ...] = tuple(
    (re.compile(r"\s*,?\s+" + p + r"$", re.IGNORECASE), k) for p, k in _TIME_TABLE
)
#: the same phrases in front of the sentence, followed by a comma ("From 2.0 s to 5.0 s, ...")
_LEAD_TIME_PATTERNS: tuple[tuple[re.Pattern[str], str], ...] = tuple(
    (re.compile(r"^" + p + r",\s+", re.IGNORECASE), k) for p, k in _TIME_TABLE
)


def _interval(match: re.Match[str], kind: str, horizon: float) -> tuple[float, float]:
    g = [_unspoken(x) for x in match.groups()]
    if kind == "all":
        return (0.0, horizon)
    if kind == "first":
        return (0.0, g[0])
    if kind == "last":
        return (g[0], horizon)
    if kind == "tail":
        return (round(horizon - g[0], 6), horizon)
    return (g[0], g[1])


def _split_time(clause: str, horizon: float) -> tuple[str, tuple[float, float]] | None:
    for pat, kind in _TIME_PATTERNS:
        m = pat.search(clause)
        if m:
            return clause[: m.start()].strip(), _interval(m, kind, horizon)
    return None


def _lead_time(sentence: str, horizon: float) -> tuple[str, tuple[float, float]] | None:
    for pat, kind in _LEAD_TIME_PATTERNS:
        m = pat.match(sentence)
        if m:
            return sentence[m.end() :].strip(), _interval(m, kind, horizon)
    return None


# ------------------------------------------------------------------------------------------ refs
def _ref_list(refs: list[str]) -> str:
    return refs[0] if len(refs) == 1 else ", ".join(refs[:-1]) + " and " + refs[-1]


def _plural(phrase: str) -> str:
    return phrase.replace(" its ", " their ").replace(" its", " their")


def _normal(phrase: str) -> str:
    return " ".join(phrase.lower().replace(" their ", " its ").replace(" their", " its").split())


_PHRASE_TO_ACTION: dict[str, ActionType] = {}
for _t, _forms in ACTION_PHRASES.items():
    for _base, _third in _forms:
        _PHRASE_TO_ACTION[_normal(_base)] = _t
        _PHRASE_TO_ACTION[_normal(_third)] = _t

_REF = r"<(?:A_?\d+|ego)>"
_LEAD_RE = "|".join(LEADS + LEADS_TO)
_NOUN_RE = r"(?:(?:the\s+)?(?:" + "|".join(re.escape(n) for n in _ALL_NOUNS) + r")\s+)"
_MODAL_RE = (
    r"(?:" + "|".join(sorted({re.escape(m) for pair in MODALS for m in pair}, key=len, reverse=True)) + r")"
)
_INTERACTION_RES: list[tuple[re.Pattern[str], InteractionType]] = []
for _t, _forms in INTERACTION_PHRASES.items():
    for _pair in _forms:
        for _form in _pair:
            body = re.escape(_form).replace(re.escape("{b}"), r"(<[^>]+>)")
            _INTERACTION_RES.append(
                (
                    re.compile(
                        rf"^(?:(?:{_LEAD_RE})\s+)?{_NOUN_RE}?(<[^>]+>)\s+(?:to\s+|{_MODAL_RE}\s+)?"
                        + body
                        + r"$",
                        re.IGNORECASE,
                    ),
                    _t,
                )
            )
_SUBJECT = re.compile(
    rf"^(?:({_LEAD_RE})\s+)?({_NOUN_RE}?{_REF}(?:\s*(?:,|and)\s*{_NOUN_RE}?{_REF})*)"
    rf"\s+(?:to\s+|{_MODAL_RE}\s+)?(?:(?:both|all)\s+)?(.*)$",
    re.IGNORECASE,
)
_TRANSITION_SPLIT = re.compile(r",\s*then\s+|\s+and then\s+|,\s*after which it\s+|,\s*and after that\s+")


def ref_agent_id(ref: re.Match[str], scene: Scene) -> str | None:
    """The scene agent id an :data:`~prosim.prompts.AGENT_REF_PATTERN` match names (``<A{i}>`` =
    ``scene.agents.ids[i]``, ``<ego>`` = the SDC), or None for an index the scene does not have."""
    if ref.group(2):
        return str(scene.sdc_id)
    i = int(ref.group(1))
    return str(scene.agents.ids[i]) if i < scene.num_agents else None


def _resolve_refs(text: str, scene: Scene) -> list[str] | None:
    out = []
    for m in AGENT_REF_PATTERN.finditer(text):
        aid = ref_agent_id(m, scene)
        if aid is None:
            return None
        out.append(aid)
    return out


# ------------------------------------------------------------------------------------------ scene facts
_SCENE_RES = (
    (
        re.compile(r"^The scene has (\d+) vehicles?, (\d+) pedestrians? and (\d+) cyclists?$"),
        ("vehicles", "pedestrians", "cyclists"),
    ),
    (
        re.compile(
            r"^There (?:are|is) (\d+) vehicles?, (\d+) pedestrians? and (\d+) cyclists? in this scene$"
        ),
        ("vehicles", "pedestrians", "cyclists"),
    ),
    (
        re.compile(r"^(\d+) of the (\d+) prompted agents stay parked throughout the scenario$"),
        ("parked", "agents"),
    ),
    (
        re.compile(r"^Of the (\d+) prompted agents, (\d+) remain parked for the entire scenario$"),
        ("agents", "parked"),
    ),
    (
        re.compile(r"^This is a (busy|quiet) scene: (\d+) of (\d+) agents accelerate at some point$"),
        ("activity", "accelerating", "agents"),
    ),
    (
        re.compile(r"^A (busy|quiet) scene, with (\d+) of its (\d+) agents speeding up at some point$"),
        ("activity", "accelerating", "agents"),
    ),
    (
        re.compile(r"^(\d+) agents keep their lanes for the whole (\d+(?:\.\d+)?) seconds$"),
        ("keep_lane_all", "horizon"),
    ),
)


def _scene_sentences(
    scene: Scene, prompts: ScenePrompts, horizon: float, rng: np.random.Generator | None = None
) -> list[Sentence]:
    """Scene-property sentences; ``rng`` picks one of two wordings for each (None: the first)."""

    def alt() -> bool:
        return rng is not None and bool(rng.random() < 0.5)

    counts = scene.agents.counts_by_type()
    out = []
    v, p, c = counts["vehicle"], counts["pedestrian"], counts["cyclist"]
    listing = f"{v} vehicle{'s' * (v != 1)}, {p} pedestrian{'s' * (p != 1)} and {c} cyclist{'s' * (c != 1)}"
    out.append(
        Sentence(
            f"There {'is' if v == 1 else 'are'} {listing} in this scene."
            if alt()
            else f"The scene has {listing}.",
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
                f"Of the {n} prompted agents, {parked} remain parked for the entire scenario."
                if alt()
                else f"{parked} of the {n} prompted agents stay parked throughout the scenario.",
                "scene",
                properties=(("parked", parked), ("agents", n)),
            )
        )
        acc = sum(any(t.tag == ActionType.ACCELERATE for t in a.actions) for a in prompts.agents)
        busy = "busy" if acc * 3 >= n else "quiet"
        out.append(
            Sentence(
                f"A {busy} scene, with {acc} of its {n} agents speeding up at some point."
                if alt()
                else f"This is a {busy} scene: {acc} of {n} agents accelerate at some point.",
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
class _Writer:
    """Words tags of ``scene`` as sentences, drawing every choice from ``rng``."""

    def __init__(self, scene: Scene, rng: np.random.Generator, horizon: float) -> None:
        self.scene, self.rng, self.horizon = scene, rng, horizon
        self.index = {aid: i for i, aid in enumerate(scene.agents.ids)}
        self.sdc = scene.sdc_index

    def pick(self, options: tuple[Any, ...] | list[Any]) -> Any:
        return options[int(self.rng.integers(len(options)))]

    def ref(self, aid: str) -> str:
        return agent_ref(self.index[aid], self.sdc)

    def noun(self, aid: str) -> str:
        if self.rng.random() < 0.7:
            return ""
        i = self.index[aid]
        nouns = (
            EGO_NOUNS
            if self.sdc is not None and i == self.sdc
            else TYPE_NOUNS.get(int(self.scene.agents.types[i]), ("agent",))
        )
        return "the " + self.pick(nouns) + " "

    def time(self, t0: float, t1: float) -> str:
        return time_phrase(t0, t1, self.horizon, self.rng)

    def subject(self, aids: list[str]) -> tuple[str, str]:
        """``(subject, form)``: form ``"base"`` (imperative or modal: bare verb) or ``"third"``."""
        single = len(aids) == 1
        refs = _ref_list([(self.noun(a) if single else "") + self.ref(a) for a in aids])
        u = self.rng.random()
        if u < 0.3:
            return f"{self.pick(LEADS)} {refs}", "base"
        if u < 0.55:
            return f"{self.pick(LEADS_TO)} {refs} to", "base"
        if u < 0.7:
            return f"{refs} {self.pick(MODALS)[0 if single else 1]}", "base"
        if not single:
            return f"{refs} {'both' if len(aids) == 2 else 'all'}", "plural"
        return refs, "third"

    def vp(self, tag: ActionType, form: str) -> str:
        base, third = self.pick(ACTION_PHRASES[tag])
        if form == "third":
            return third
        return _plural(base) if form == "plural" else base

    def finish(self, body: str, time: str | None, kind: str, tags: tuple[ParsedTag, ...]) -> Sentence:
        """``body`` + ``time`` behind it, or the time in front (a quarter of the time)."""
        if time is not None and self.rng.random() < 0.25:
            text = f"{time[0].upper()}{time[1:]}, {body[0].lower()}{body[1:]}."
        else:
            text = f"{body} {time}." if time is not None else f"{body}."
            text = text[0].upper() + text[1:]
        return Sentence(text, kind, tags)

    # ---- sentence kinds
    def single(self, agent: str, t: Any) -> Sentence:
        subj, form = self.subject([agent])
        return self.finish(
            f"{subj} {self.vp(t.tag, form)}",
            self.time(t.t_start, t.t_end),
            "action",
            (ParsedTag(t.tag.value, (agent,), t.t_start, t.t_end),),
        )

    def combo(self, agent: str, x: Any, y: Any) -> Sentence:
        subj, form = self.subject([agent])
        return self.finish(
            f"{subj} {self.vp(x.tag, form)} and {self.vp(y.tag, form)}",
            self.time(x.t_start, x.t_end),
            "action",
            (
                ParsedTag(x.tag.value, (agent,), x.t_start, x.t_end),
                ParsedTag(y.tag.value, (agent,), y.t_start, y.t_end),
            ),
        )

    def transition(self, agent: str, x: Any, y: Any) -> Sentence:
        subj, form = self.subject([agent])
        if form == "third":
            join = self.pick((" and then ", ", then ", ", after which it "))
        else:
            join = self.pick((", then ", " and then ", ", and after that "))
        text = (
            f"{subj} {self.vp(x.tag, form)} {self.time(x.t_start, x.t_end)}"
            f"{join}{self.vp(y.tag, form)} {self.time(y.t_start, y.t_end)}."
        )
        return Sentence(
            text[0].upper() + text[1:],
            "action",
            (
                ParsedTag(x.tag.value, (agent,), x.t_start, x.t_end),
                ParsedTag(y.tag.value, (agent,), y.t_start, y.t_end),
            ),
        )

    def group(self, tag: ActionType, t0: float, t1: float, agents: list[str]) -> Sentence:
        subj, _ = self.subject(agents)
        return self.finish(
            f"{subj} {self.vp(tag, 'plural')}",
            self.time(t0, t1),
            "action",
            tuple(ParsedTag(tag.value, (a,), t0, t1) for a in agents),
        )

    def interaction(self, it: Any) -> Sentence:
        a, b = it.agents
        u = self.rng.random()
        pair = self.pick(INTERACTION_PHRASES[it.tag])
        if u < 0.4:
            body = f"{self.ref(a)} {pair[1].format(b=self.ref(b))}"
        elif u < 0.6:
            body = f"{self.pick(LEADS)} {self.ref(a)} {pair[0].format(b=self.ref(b))}"
        elif u < 0.8:
            body = f"{self.pick(LEADS_TO)} {self.ref(a)} to {pair[0].format(b=self.ref(b))}"
        else:
            body = f"{self.ref(a)} {self.pick(MODALS)[0]} {pair[0].format(b=self.ref(b))}"
        return self.finish(
            body,
            self.time(it.t_start, it.t_end),
            "interaction",
            (ParsedTag(it.tag.value, (a, b), it.t_start, it.t_end),),
        )


def _agent_facts(
    prompts: ScenePrompts,
) -> tuple[list[Any], list[Any], list[Any], dict[tuple[str, float, float], list[str]]]:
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
    return singles, transitions, combos, shared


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
    w = _Writer(scene, rng, horizon)
    out: list[Sentence] = []
    scene_sents = _scene_sentences(scene, prompts, horizon, rng)
    rng.shuffle(scene_sents)  # type: ignore[arg-type]
    out.extend(scene_sents[:2])

    inter = list(prompts.interactions)
    order = rng.permutation(len(inter)) if inter else []
    for k in list(order)[:4]:
        out.append(w.interaction(inter[int(k)]))

    singles, transitions, combos, shared = _agent_facts(prompts)
    groups = [(k, v) for k, v in shared.items() if len(v) >= 2]

    def emit_group(key: tuple[str, float, float], agents: list[str]) -> Sentence:
        return w.group(ActionType(key[0]), key[1], key[2], agents[:5])

    plan: tuple[tuple[list[Any], Callable[..., Sentence], int], ...] = (
        (transitions, w.transition, 4),
        (combos, w.combo, 3),
        (groups, emit_group, 3),
    )
    for facts, emit, quota in plan:
        if facts and len(out) < num_sentences:
            for k in rng.permutation(len(facts))[:quota]:
                if len(out) >= num_sentences:
                    break
                out.append(emit(*facts[int(k)]))
    if singles and len(out) < num_sentences:
        freq: dict[str, int] = {}
        for _, t in singles:
            freq[t.tag.value] = freq.get(t.tag.value, 0) + 1
        weights = np.array([1.0 / freq[t.tag.value] for _, t in singles])
        k = min(num_sentences - len(out), len(singles))
        for i in rng.choice(len(singles), size=k, replace=False, p=weights / weights.sum()):
            out.append(w.single(*singles[int(i)]))
    return [out[int(i)] for i in rng.permutation(len(out))]


def describe_prompts(
    scene: Scene, prompts: ScenePrompts, rng: np.random.Generator, *, horizon: float = 8.0
) -> list[Sentence]:
    """Template sentences that state every action and interaction tag of ``prompts`` exactly once.

    Tags shared by several agents (same tag and interval) become one group sentence (at most 5
    agents each); an agent's tags with the same interval pair into a combined sentence, consecutive
    tags of one group into a transition, the rest are single sentences. Goals and sketches are not
    worded. The parsed tags of the result (:func:`parse_sentence`) are exactly the prompt's tags.
    """
    w = _Writer(scene, rng, horizon)
    out: list[Sentence] = []
    used: set[tuple[str, int]] = set()  # (agent, position in its action list)
    pos = {(ap.agent, id(t)): j for ap in prompts.agents for j, t in enumerate(ap.actions)}
    shared: dict[tuple[str, float, float], list[tuple[str, Any]]] = {}
    for ap in prompts.agents:
        for t in ap.actions:
            shared.setdefault((t.tag.value, t.t_start, t.t_end), []).append((ap.agent, t))
    for (tag, t0, t1), members in shared.items():
        agents = list(dict.fromkeys(a for a, _ in members))
        if len(agents) < 2:
            continue
        for k in range(0, len(agents), 5):
            chunk = agents[k : k + 5]
            if len(chunk) == 1:
                continue
            out.append(w.group(ActionType(tag), t0, t1, chunk))
            for a, t in members:
                if a in chunk:
                    used.add((a, pos[(a, id(t))]))
    for ap in prompts.agents:
        rest = [t for j, t in enumerate(ap.actions) if (ap.agent, j) not in used]
        rest.sort(key=lambda t: (t.t_start, t.tag.value))
        while rest:
            x = rest.pop(0)
            same = next(
                (
                    y
                    for y in rest
                    if y.tag.group != x.tag.group
                    and abs(y.t_start - x.t_start) < 1e-6
                    and abs(y.t_end - x.t_end) < 1e-6
                ),
                None,
            )
            nxt = next((y for y in rest if y.tag.group == x.tag.group), None)
            if same is not None:
                rest.remove(same)
                out.append(w.combo(ap.agent, x, same))
            elif nxt is not None:
                rest.remove(nxt)
                out.append(w.transition(ap.agent, x, nxt))
            else:
                out.append(w.single(ap.agent, x))
    out.extend(w.interaction(it) for it in prompts.interactions)
    return out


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


def _parse_interaction(body: str, interval: tuple[float, float], text: str, scene: Scene) -> Sentence | None:
    for pat, tag in _INTERACTION_RES:
        m = pat.match(body)
        if m:
            refs = _resolve_refs(m.group(1) + m.group(2), scene)
            if refs is None or len(refs) != 2:
                return None
            return Sentence(text, "interaction", (ParsedTag(tag.value, (refs[0], refs[1]), *interval),))
    return None


def _parse_clause(body: str, interval: tuple[float, float], text: str, scene: Scene) -> Sentence | None:
    """One clause with no time phrase of its own (an interaction, or agents and a verb phrase), its tags
    over ``interval``."""
    inter = _parse_interaction(body, interval, text, scene)
    if inter is not None:
        return inter
    m = _SUBJECT.match(body)
    refs = _resolve_refs(m.group(2), scene) if m else None
    acts = _match_vp(m.group(3)) if m else None
    if not refs or acts is None:
        return None
    return Sentence(text, "action", tuple(ParsedTag(a.value, (r,), *interval) for r in refs for a in acts))


def parse_sentence(text: str, scene: Scene, horizon: float = 8.0) -> Sentence | None:
    """The tags (or scene properties) a sentence states, or None if the grammar does not cover it.

    Agents are resolved against ``scene`` (``<A{i}>`` = ``scene.agents.ids[i]``, ``<ego>`` = SDC).
    Covers every template of :func:`generate_text`: the time behind each verb phrase or once in
    front of the sentence, transitions ("X TIME, then Y TIME"), combined tags ("X and Y TIME") and
    several agents sharing a tag; a one-clause sentence without a time phrase ("<A3> keeps its lane")
    states its tags over the whole horizon.
    """
    s = clean_sentence(text).rstrip(".").strip()
    if not s:
        return None
    scene_s = _parse_scene(s)
    if scene_s is not None:
        return Sentence(text, "scene", properties=scene_s.properties)
    lead = _lead_time(s, horizon)
    if lead is not None:  # "TIME, <a> ...": one clause, no time behind it
        return _parse_clause(*lead, text, scene)
    split = _split_time(s, horizon)
    if split is None:  # no time at all: one clause over the whole horizon (transitions need their times)
        return None if _TRANSITION_SPLIT.search(s) else _parse_clause(s, (0.0, float(horizon)), text, scene)
    body, interval = split
    inter = _parse_interaction(body, interval, text, scene)
    if inter is not None:
        return inter
    m = _SUBJECT.match(s)
    if not m:
        return None
    refs = _resolve_refs(m.group(2), scene)
    if not refs:
        return None
    tags: list[ParsedTag] = []
    for clause in _TRANSITION_SPLIT.split(m.group(3)):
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


def read_sentence(text: str, scene: Scene, horizon: float = 8.0, free: bool = False) -> Sentence | None:
    """:func:`parse_sentence`, and with ``free`` :func:`prosim.labels.free_text.read_free_sentence` for a
    sentence the grammar does not cover."""
    parsed = parse_sentence(text, scene, horizon)
    if parsed is None and free:
        from prosim.labels.free_text import read_free_sentence

        parsed = read_free_sentence(clean_sentence(text), scene, horizon)
    return parsed


def parse_text(
    text: str, scene: Scene, horizon: float = 8.0, free: bool = False
) -> list[tuple[str, Sentence | None]]:
    """Read every line of ``text`` (:func:`read_sentence`): ``(line, read or None)``."""
    return [
        (line, read_sentence(line, scene, horizon, free))
        for line in text.splitlines()
        if clean_sentence(line)
    ]


# ------------------------------------------------------------------------------------------ interpretation
@dataclass(frozen=True)
class TextReading:
    """What :func:`interpret_text` read from one scene's text.

    Attributes:
        lines: per sentence (line) of the text, the line and the tags the grammar read from it, or None
            where it read none (a wording it does not cover, or a scene sentence).
        tags_added: the tags added to the structured prompts (duplicates, tags beyond an agent's
            ``max_actions`` and tags the simulation cannot take are not).
        free: the free-wording reader read the sentences the grammar does not cover (``interpret_text(free=True)``).
    """

    lines: tuple[tuple[str, tuple[ParsedTag, ...] | None], ...] = ()
    tags_added: int = 0
    free: bool = False

    @property
    def reader(self) -> str:
        """Who read the sentences as tags, in words."""
        return "the sentence grammar" + (" and the free-wording reader" if self.free else "")

    @property
    def sentences(self) -> int:
        return len(self.lines)

    @property
    def parsed(self) -> int:
        """Sentences read as tags."""
        return sum(tags is not None for _, tags in self.lines)


def interpret_text(
    prompts: ScenePrompts, scene: Scene, horizon: float = 8.0, max_actions: int = 8, free: bool = False
) -> tuple[ScenePrompts, TextReading]:
    """``prompts`` with the action and interaction tags its text states (:func:`parse_sentence`) added to
    its structured prompts; the text itself is kept. With ``free``, a sentence the grammar does not cover
    is read by :func:`prosim.labels.free_text.read_free_sentence` (free wording). Sentences neither
    reads and scene sentences add nothing, nor do tags of agents that are not valid at the current step
    (they are not simulated) or an interaction of an agent with itself. Times are clipped to
    ``[0, horizon]`` s.

    The model reads such sentences through its action and interaction encoders (trained on exactly these
    tags) besides its text module; :class:`prosim.model.text_config.TextInterpretation`.
    """
    from prosim.prompts import ActionTag, AgentPrompts, InteractionTag

    if not prompts.text:
        return prompts, TextReading(free=free)
    parsed_lines = parse_text(prompts.text, scene, horizon, free)
    reading = tuple(
        (line, s.tags if s is not None and s.kind != "scene" and s.tags else None) for line, s in parsed_lines
    )
    # only agents valid at the current step are simulated, so only they can take a structured prompt
    now = {str(a) for a, ok in zip(scene.agents.ids, scene.agents.valid[:, scene.current_index]) if ok}
    actions: dict[str, list[Any]] = {str(ap.agent): list(ap.actions) for ap in prompts.agents}
    order = [str(ap.agent) for ap in prompts.agents]
    interactions = list(prompts.interactions)

    def _span(t: ParsedTag) -> tuple[float, float]:
        t0 = min(max(float(t.t_start), 0.0), horizon)
        return t0, min(max(float(t.t_end), t0), horizon)

    added = 0
    for (_, sentence), (_, tags) in zip(parsed_lines, reading):
        if sentence is None or tags is None:
            continue
        for t in tags:
            t0, t1 = _span(t)
            if t1 <= t0:  # entirely past the horizon
                continue
            if len(t.agents) == 2:  # an interaction (a free-wording sentence may mix both kinds)
                key = (InteractionType(t.tag), tuple(t.agents))
                if len(set(key[1])) != 2 or not set(key[1]) <= now:  # e.g. "<A1> follows <A1>"
                    continue
                if any(
                    (it.tag, tuple(it.agents)) == key
                    and abs(it.t_start - t0) < 0.05
                    and abs(it.t_end - t1) < 0.05
                    for it in interactions
                ):
                    continue
                interactions.append(InteractionTag(tag=key[0], agents=key[1], t_start=t0, t_end=t1))
                added += 1
                continue
            agent, tag = str(t.agents[0]), ActionType(t.tag)
            if agent not in now:
                continue
            have = actions.setdefault(agent, [])
            if agent not in order:
                order.append(agent)
            if len(have) >= max_actions or any(
                a.tag == tag and abs(a.t_start - t0) < 0.05 and abs(a.t_end - t1) < 0.05 for a in have
            ):
                continue
            have.append(ActionTag(tag=tag, t_start=t0, t_end=t1))
            added += 1
    if not added:
        return prompts, TextReading(reading, 0, free)
    old = {str(ap.agent): ap for ap in prompts.agents}
    agents = tuple(
        old[a].model_copy(update={"actions": tuple(actions[a])})
        if a in old
        else AgentPrompts(agent=a, actions=tuple(actions[a]))
        for a in order
    )
    out = prompts.model_copy(update={"agents": agents, "interactions": tuple(interactions)})
    return out, TextReading(reading, added, free)
