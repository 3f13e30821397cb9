"""A tolerant reader for sentences in free wording: the tags a person's sentence states.

:func:`prosim.labels.text.parse_sentence` inverts the labeler's templates exactly and reads nothing else.
People write "after a couple of seconds <A3> should hang a left, then pull over", "<A1> and <A2> both
slow down while <ego> keeps going straight" or "<A4> is to stay behind <A2> for the first 3 s". This
reader finds in such a sentence

* the agents (``<A{i}>`` / ``<ego>``): the ones that act in a clause are the references before its verb
  (or the previous clause's, for "then it stops"); a reference after an interaction verb is its second
  agent ("<A1> follows <A2>"; "<A2> is followed by <A1>" reads the same);
* the clauses: sequence words (then, afterwards, after that, before, followed by, finally, ...) and
  new subjects (", while <A2> ...", "; <A3> ...") start a new one;
* per clause the actions and interactions, by word patterns per tag (synonyms, either word order, simple
  negation: "without changing lanes" is KeepLane, "never stops" states nothing);
* per clause the interval: absolute ("from 2 to 5 s", "until second 4", "in the last 3 seconds"),
  relative ("after a couple of seconds", "a second later", "for three seconds", "right away",
  "towards the end", "halfway through"), or, without one, the next part of the horizon: a sentence of
  ``n`` clauses without times splits it into ``n`` equal parts, in order.

Numbers are digits or words up to twelve ("a couple" = 2, "a few" / "several" = 3, "half a second" = 0.5).
Scene sentences (agent counts) are the grammar's only. A sentence with no agent reference or no
recognised action reads as nothing (None), never as a guess.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

from prosim.labels.text import ParsedTag, Sentence, ref_agent_id
from prosim.prompts import AGENT_REF_PATTERN, ActionType, InteractionType
from prosim.scene import Scene

_A = ActionType
_I = InteractionType

# ------------------------------------------------------------------------------------------ numbers
_NUMBER_WORDS = {
    "zero": 0.0,
    "one": 1.0,
    "a": 1.0,
    "an": 1.0,
    "two": 2.0,
    "a couple of": 2.0,
    "a couple": 2.0,
    "couple of": 2.0,
    "three": 3.0,
    "a few": 3.0,
    "few": 3.0,
    "several": 3.0,
    "four": 4.0,
    "five": 5.0,
    "six": 6.0,
    "seven": 7.0,
    "eight": 8.0,
    "nine": 9.0,
    "ten": 10.0,
    "eleven": 11.0,
    "twelve": 12.0,
}
_NUM = (
    r"(half an?|"
    + "|".join(sorted((re.escape(w) for w in _NUMBER_WORDS), key=len, reverse=True))
    + r"|\d+(?:\.\d+)?)(?:\s+and\s+a\s+half)?"
)
_SEC = r"\s*(?:seconds?|secs?|s)\b"
_APPROX = r"(?:(?:about|around|roughly|approximately|some|just\s+over|just\s+under|maybe)\s+)?"
#: a number that needs no unit after it to be one ("at 3", "until second four"; not "at a steady pace")
_NUM_BARE = (
    r"(\d+(?:\.\d+)?|one|two|three|four|five|six|seven|eight|nine|ten|eleven|twelve)(?:\s+and\s+a\s+half)?"
)


def _number(text: str) -> float:
    """Seconds of a number phrase: digits or words ("a couple of" = 2, "half a" = 0.5)."""
    t = " ".join(text.lower().split())
    if t.startswith("half a"):
        return 0.5
    return _NUMBER_WORDS[t] if t in _NUMBER_WORDS else float(t)


def _n(m: re.Match[str], group: int) -> float:
    """The number of ``group``, including a trailing "and a half" inside the match."""
    end = m.end(group)
    tail = m.string[end : end + 11].lower()
    value = _number(m.group(group))
    return value + 0.5 if tail.startswith(" and a half") and not m.group(group).startswith("half") else value


# ------------------------------------------------------------------------------------------ times
@dataclass(frozen=True)
class _When:
    """A clause's time: an absolute interval, or ``relative`` to the previous clause's end (``start`` /
    ``end`` then offsets from it; ``end`` None = open)."""

    start: float | None
    end: float | None
    relative: bool = False


_Rule = tuple[re.Pattern[str], Callable[[re.Match[str]], "_When"]]


def _time_rules(h: float) -> list[_Rule]:
    """(pattern, maker(match) -> _When) in order; longer phrases first."""
    sec = _SEC
    num = _APPROX + _NUM
    bare = _APPROX + _NUM_BARE
    rules: list[tuple[str, Callable[[re.Match[str]], _When]]] = [
        (
            rf"\b(?:from|between)\s+(?:second\s+|t\s*=\s*)?{bare}(?:{sec})?\s+(?:to|and|until|till|through)\s+"
            rf"(?:second\s+|t\s*=\s*)?{bare}(?:{sec})?",
            lambda m: _When(_n(m, 1), _n(m, 2)),
        ),
        (rf"\b{num}\s*(?:-|–|to)\s*{num}{sec}", lambda m: _When(_n(m, 1), _n(m, 2))),
        (
            rf"\b(?:for|in|during|over|within)\s+the\s+(?:last|final|closing)\s+{num}{sec}",
            lambda m: _When(max(h - _n(m, 1), 0.0), h),
        ),
        (
            rf"\b(?:for|in|during|over|within)\s+the\s+(?:first|opening|initial)\s+{num}{sec}",
            lambda m: _When(0.0, _n(m, 1)),
        ),
        (
            rf"\b(?:for|in|during|over|within)\s+the\s+(?:next|coming|following)\s+{num}{sec}",
            lambda m: _When(0.0, _n(m, 1), relative=True),
        ),
        (
            rf"\b(?:for|during)\s+(?:about\s+|roughly\s+|around\s+)?{num}{sec}",
            lambda m: _When(0.0, _n(m, 1), True),
        ),
        (
            rf"\b{num}{sec}\s+(?:later|afterwards|after\s+that|on)\b",
            lambda m: _When(_n(m, 1), None, relative=True),
        ),
        (
            rf"\b(?:after|once|when)\s+(?:about\s+|roughly\s+|around\s+)?{num}{sec}(?:\s+(?:have|has)\s+"
            r"(?:passed|elapsed|gone\s+by))?",
            lambda m: _When(_n(m, 1), None),
        ),
        (rf"\b{num}{sec}\s+in(?:to\s+the\s+(?:scene|scenario|clip))?\b", lambda m: _When(_n(m, 1), None)),
        (
            rf"\b(?:starting|beginning|from|at|as\s+of)\s+(?:about\s+|around\s+|roughly\s+)?(?:second\s+|t\s*=\s*)?"
            rf"{bare}(?:{sec})?"
            r"(?:\s+(?:on|onwards|onward))?",
            lambda m: _When(_n(m, 1), None),
        ),
        (
            rf"\b(?:until|till|up\s+to|before|by)\s+(?:about\s+|around\s+|roughly\s+)?(?:second\s+|t\s*=\s*)?"
            rf"{bare}(?:{sec})?",
            lambda m: _When(0.0, _n(m, 1)),
        ),
        (rf"\bwithin\s+{num}{sec}", lambda m: _When(0.0, _n(m, 1))),
        (
            rf"\b(?:before|until|till|up\s+to|by)\s+the\s+{bare}[- ]?(?:seconds?|s)[- ]mark\b",
            lambda m: _When(0.0, _n(m, 1)),
        ),
        (
            rf"\b(?:at|around|about|by|near)\s+the\s+{bare}[- ]?(?:seconds?|s)[- ]mark\b",
            lambda m: _When(_n(m, 1), None),
        ),
        (rf"\bin\s+{num}{sec}", lambda m: _When(_n(m, 1), None)),
        (
            r"\b(?:the\s+whole\s+(?:time|way|scene|scenario|clip)|throughout|all\s+the\s+(?:time|way)|"
            r"the\s+entire\s+(?:time|scene|scenario|clip)|from\s+start\s+to\s+(?:finish|end)|the\s+whole\s+"
            r"\d+(?:\.\d+)?\s*seconds?)\b",
            lambda m: _When(0.0, h),
        ),
        (r"\b(?:half\s*way|midway)(?:\s+(?:through|in))?\b", lambda m: _When(h / 2, None)),
        (
            r"\b(?:towards?|near|at|by|around)\s+the\s+(?:very\s+)?end\b|\bat\s+the\s+last\s+moment\b|"
            r"\blate\s+in\s+the\s+(?:scene|scenario|clip)\b",
            lambda m: _When(max(h - 2.0, 0.0), h),
        ),
        (
            r"\b(?:right\s+away|straight\s+away|immediately|at\s+once|at\s+the\s+(?:start|beginning)|"
            r"from\s+the\s+(?:start|beginning|get-go|outset)|right\s+now|now)\b",
            lambda m: _When(0.0, None),
        ),
        (
            r"\b(?:a\s+(?:moment|bit|little|while)|shortly|soon)\s+(?:later|after(?:wards)?|after\s+that)\b",
            lambda m: _When(1.0, None, relative=True),
        ),
    ]
    return [(re.compile(p, re.IGNORECASE), f) for p, f in rules]


_RULES_CACHE: dict[float, list[_Rule]] = {}


def _find_time(clause: str, horizon: float) -> tuple[str, _When | None]:
    """The clause without its time phrases and the time they state (the first one wins)."""
    rules = _RULES_CACHE.setdefault(horizon, _time_rules(horizon))
    when: _When | None = None
    for pat, make in rules:
        m = pat.search(clause)
        if m is None:
            continue
        if when is None:
            when = make(m)
        clause = clause[: m.start()] + " " + clause[m.end() :]
    return " ".join(clause.split()), when


# ------------------------------------------------------------------------------------------ actions
_NEG = r"(?<!\bnot\s)(?<!n't\s)(?<!\bnever\s)(?<!\bno\s)"


def _lane_change(side: str) -> str:
    """The pattern of a lane change to ``side`` ("left" / "right")."""
    return (
        r"\b(?:chang\w*|switch\w*|mov\w*|shift\w*|merg\w*|get|gets|go|goes|pull\w*|slid\w*|hop\w*|"
        r"cross\w*|swerv\w*|steer\w*|drift\w*|ease\w*|nudg\w*)\s+(?:over\s+)?(?:in)?(?:to|into)?\s*(?:the\s+|a\s+)?"
        rf"(?:lane\s+(?:on|to)\s+(?:its|their|the)\s+{side}|{side}(?:-hand)?\s+lane|lane\s+to\s+the\s+{side})"
        rf"|\b{side}\s+lane\s+change\b|\blane\s+change\s+(?:to\s+the\s+)?{side}\b"
        rf"|\bchang\w*\s+lanes?\s+(?:to\s+the\s+|to\s+its\s+|to\s+their\s+)?{side}\b"
        rf"|\bmov\w*\s+(?:over\s+)?(?:one\s+lane\s+)?(?:to\s+the\s+)?{side}\b(?!\s+turn)"
    )


def _turn(side: str) -> str:
    """The pattern of a turn to ``side`` ("left" / "right"); "<side> lane" is a lane change's."""
    return (
        r"\b(?:turn\w*|hang\w*|tak\w*|took|mak\w*|made|go\w*|went|swing\w*|head\w*|bear\w*|veer\w*|do\w*)\s+"
        rf"(?:a\s+|the\s+)?(?:next\s+|first\s+|second\s+)?(?:sharp\s+|hard\s+|wide\s+)?{side}\b(?!\s*-?\s*lane)"
        rf"|\b{side}(?:-hand)?\s+turn\b|\bturn\w*\s+(?:to\s+)?(?:the\s+)?{side}\b"
    )


# (tag, pattern), most specific first; a span matched by one tag is not read again by a later one
_ACTION_RULES: tuple[tuple[ActionType, str], ...] = (
    (
        _A.KEEP_LANE,
        r"\b(?:stay|stays|staying|keep|keeps|keeping|remain|remains|remaining|hold|holds|holding|stick|sticks)"
        r"\s+(?:in\s+|to\s+|within\s+)?(?:its|their|his|her|the\s+same|the\s+current|its\s+own|their\s+own|"
        r"the|own|current|same)\s+(?:own\s+|current\s+)?lanes?\b"
        r"|(?:\bnot|n't|\bnever|\bwithout|\bno)\s+(?:\w+\s+){0,2}(?:chang\w*|switch\w*|leav\w*)\s+(?:its\s+|their\s+|the\s+)?lanes?\b"
        r"|\bno\s+lane\s+changes?\b|\blane[- ]keeping\b",
    ),
    (_A.LEFT_LANE_CHANGE, _lane_change("left")),
    (_A.RIGHT_LANE_CHANGE, _lane_change("right")),
    (_A.LEFT_TURN, _turn("left")),
    (_A.RIGHT_TURN, _turn("right")),
    (_A.STRAIGHT, rf"{_NEG}\b(?:straight|without\s+turning|not\s+turn\w*|no\s+turns?)\b"),
    (
        _A.PARKED,
        r"\b(?:parked|stay\w*\s+put|stationary|motionless|immobile|stand\w*\s+still|remain\w*\s+still|"
        r"stay\w*\s+still|stay\w*\s+where\s+(?:it|they|he|she)\s+(?:is|are)|not\s+mov\w*|n't\s+mov\w*|never\s+mov\w*|without\s+moving|does\s+not\s+budge|"
        r"(?:not|n't)\s+budge)\b",
    ),
    (
        _A.STOPPING,
        rf"{_NEG}\b(?:stop|stops|stopped|stopping|halt\w*|standstill|come\w*\s+to\s+(?:a\s+)?(?:full\s+)?"
        r"(?:rest|stop)|came\s+to\s+(?:a\s+)?(?:full\s+)?(?:rest|stop)|pull\w*\s+(?:up|over)|wait\w*|"
        r"brak\w*\s+to\s+(?:a\s+)?(?:stop|halt|standstill)|stand\w*\s+and\s+wait\w*|"
        r"(?:stay|stays|remain|remains)\s+stopped)\b(?!\s+(?:sign|line))",
    ),
    (
        _A.DECELERATE,
        rf"{_NEG}\b(?:slow\w*|decelerat\w*|brak\w*|eas\w*\s+off|lets?\s+off\s+the\s+gas|"
        r"(?:reduc|lower|drop|cut|shed|los|bleed)\w*\s+(?:its\s+|their\s+|some\s+)?(?:speed|pace)|"
        r"los\w*\s+speed|gets?\s+slower|less\s+speed)\b",
    ),
    (
        _A.KEEP_SPEED,
        r"\b(?:steady|constant|same|current|unchanged|even|present)\s+(?:speed|pace|velocity)\b"
        r"|\b(?:maintain\w*|keep\w*|hold\w*|hold)\s+(?:its\s+|their\s+|a\s+|the\s+)?(?:speed|pace|velocity)\b"
        r"|\bcruis\w*\b|\b(?:hold\w*|stay\w*|keep\w*|remain\w*|driv\w*|go\w*|mov\w*)\s+steady\b|\b(?:neither|not)\s+(?:speed\w*\s+up|accelerat\w*)\s+(?:n?or)\s+(?:slow\w*|brak\w*)\b"
        r"|\bat\s+(?:a\s+)?(?:steady|constant|even)\s+(?:speed|pace|rate)\b",
    ),
    (
        _A.ACCELERATE,
        rf"{_NEG}\b(?:accelerat\w*|speed\w*\s+up|set\w*\s+off|pull\w*\s+away|driv\w*\s+off|mov\w*\s+off|"
        r"get\w*\s+going|start\w*\s+(?:moving|again|off|up)|resum\w*|sped\s+up|go\w*\s+faster|went\s+faster|faster|"
        r"pick\w*\s+up\s+(?:the\s+)?(?:speed|pace)|gain\w*\s+speed|increas\w*\s+(?:its\s+|their\s+)?(?:speed|pace)|"
        r"step\w*\s+on\s+it|floor\w*\s+it|put\w*\s+(?:its|their|the)\s+foot\s+down|rais\w*\s+(?:its\s+)?speed)\b",
    ),
)
_ACTION_RES = tuple((tag, re.compile(p, re.IGNORECASE)) for tag, p in _ACTION_RULES)

_R = r"(R\d+)"
# (tag, pattern with the second agent's placeholder as group 1), most specific first
_INTERACTION_RULES: tuple[tuple[InteractionType, str], ...] = (
    (_I.OVERTAKES, rf"\bOVERTAKES_FULLY\s+{_R}"),
    (
        _I.CUTS_IN,
        rf"\b(?:cut\w*|squeez\w*|swerv\w*|dart\w*|jump\w*)\s+(?:in\s+|into\s+)?(?:closely\s+|sharply\s+|tightly\s+|"
        rf"right\s+|just\s+)?(?:in\s+)?(?:front\s+of|ahead\s+of|before)\s+{_R}|\bcut\w*\s+{_R}\s+off\b",
    ),
    (
        _I.MERGING,
        rf"\bmerg\w*\s+(?:into\s+(?:the\s+)?lane\s+of\s+{_R}|in\s+(?:front\s+of|ahead\s+of)\s+{_R}|"
        rf"(?:into\s+)?(?:the\s+)?(?:same\s+)?lane\s+(?:of|as)\s+{_R}|ahead\s+of\s+{_R}|in\s+before\s+{_R}|"
        rf"(?:in\s+)?(?:behind|after)\s+{_R}|next\s+to\s+{_R}|with\s+{_R})"
        rf"|\b(?:join\w*|enter\w*|mov\w*\s+into)\s+{_R}'s\s+lane",
    ),
    (
        _I.YIELDING,
        rf"\b(?:yield\w*|giv\w*\s+way|gave\s+way)\s+(?:to\s+)?{_R}|\bgiv\w*\s+{_R}\s+(?:the\s+)?(?:right\s+of\s+way|priority)"
        rf"|\blet\w*\s+{_R}\s+(?:go|pass|cross|through|merge|in|ahead|by|cut\s+in)|\bwait\w*\s+(?:for|on|until)\s+{_R}",
    ),
    (
        _I.BYPASSING,
        rf"\b(?:overtak\w*|pass\w*|get\w*\s+past|go\w*\s+past|driv\w*\s+past|mov\w*\s+past|zoom\w*\s+past|"
        rf"overt\w*)\s+{_R}",
    ),
    (
        _I.PARALLEL_DRIVING,
        rf"\b(?:alongside|parallel\s+(?:to|with)|side\s+by\s+side\s+with|abreast\s+of|next\s+to|beside)\s+{_R}",
    ),
    (
        _I.FOLLOWING,
        rf"\b(?:follow\w*|tail\w*|trail\w*|shadow\w*|queue\w*\s+(?:up\s+)?behind|(?:stay|stays|keep|keeps|"
        rf"remain|remains|driv\w*|travel\w*|mov\w*|go\w*|sit\w*|wait\w*)\s+(?:right\s+|just\s+|directly\s+)?"
        rf"behind|behind)\s+{_R}",
    ),
)
_INTERACTION_RES = tuple((tag, re.compile(p, re.IGNORECASE)) for tag, p in _INTERACTION_RULES)
# "<A2> is followed / overtaken / passed by <A1>": the roles swap
_PASSIVE = re.compile(
    r"\b(?:is|are|gets|get|will\s+be|should\s+be|to\s+be)\s+(followed|tailed|overtaken|passed|yielded\s+to)"
    rf"\s+by\s+{_R}",
    re.IGNORECASE,
)
_PASSIVE_TAG = {
    "followed": _I.FOLLOWING,
    "tailed": _I.FOLLOWING,
    "overtaken": _I.BYPASSING,
    "passed": _I.BYPASSING,
    "yielded to": _I.YIELDING,
}

# ------------------------------------------------------------------------------------------ clauses
_SEQUENCE = re.compile(
    r"\s*(?:[,;]\s*)?\b(?:and\s+)?(?:then|afterwards|afterward|after\s+that|after\s+this|after\s+which(?:\s+it)?|"
    r"followed\s+by|before\s+finally|and\s+finally|finally|subsequently|eventually)\b\s*,?\s*"
    r"|\s*(?:[,;]\s*|\s+and\s+)(?:later|next)\b\s*,?\s*",
    re.IGNORECASE,
)
# a new subject: ", while R ...", "; R ...", ", and R ...", " but R ..." (R followed by a word, not "and R")
_NEW_SUBJECT = re.compile(
    r"\s*(?:,\s*(?:and\s+|while\s+|whereas\s+|but\s+|as\s+|meanwhile\s*,?\s*)?|\s+(?:while|whereas|but|"
    r"meanwhile|and)\s+)(?=(?:the\s+\w+\s+)?R\d+(?:\s*(?:,|and)\s*(?:the\s+\w+\s+)?R\d+)*\s+(?!and\b|,|R\d))",
    re.IGNORECASE,
)
_BEFORE_GERUND = re.compile(r"\s+before\s+(?=\w+ing\b)", re.IGNORECASE)
_AFTER_GERUND = re.compile(r"^(.*?)\s+after\s+(\w+ing\b.*)$", re.IGNORECASE)
_LEADING_AFTER = re.compile(r"^\s*after\s+(\w+ing\b.*?),\s*(.*)$", re.IGNORECASE)
_AGENT_PLACEHOLDER = re.compile(r"\bR\d+\b")
_ONLY_REFS = re.compile(r"^\s*(?:(?:both\s+|the\s+\w+\s+)?R\d+\s*,?\s*)+$", re.IGNORECASE)


# "passes R1 and (then) pulls back in ahead of it": one Overtakes, before the sentence is cut into clauses
_OVERTAKE_FULLY = re.compile(
    r"\b(?:overtak\w*|pass\w*|get\w*\s+past|go\w*\s+past)\s+(R\d+)\b[^;.]{0,40}?\b(?:pull\w*|cut\w*|get\w*|"
    r"mov\w*|return\w*|merg\w*|tuck\w*|slot\w*|come\w*|slid\w*)\s+(?:back\s+)?(?:in|into|to)\b"
    r"(?:\s+(?:its|their|the|R\d+'s)\s+(?:own\s+)?lane)?(?:\s+(?:ahead|in\s+front)(?:\s+of\s+(?:it|them|him|her|"
    r"R\d+))?)?",
    re.IGNORECASE,
)


def _placeholders(text: str, scene: Scene) -> tuple[str, list[str]] | None:
    """``text`` with each agent reference replaced by ``R{k}`` and the scene ids ``[k]``; None if one names
    an agent the scene does not have."""
    text = re.sub(r"(?i)\b(r)(\d+)\b", r"\1-\2", text)  # a literal "R1" is no placeholder
    ids: list[str] = []
    out: list[str] = []
    last = 0
    for m in AGENT_REF_PATTERN.finditer(text):
        aid = ref_agent_id(m, scene)
        if aid is None:
            return None
        out.append(text[last : m.start()])
        out.append(f" R{len(ids)} ")
        ids.append(aid)
        last = m.end()
    out.append(text[last:])
    return " ".join("".join(out).split()), ids


def _clauses(text: str) -> list[str]:
    """Split a sentence (placeholders in) into clauses, in time order."""
    m = _LEADING_AFTER.match(text)  # "After slowing down, R1 turns left" -> "R1 slows down", then the rest
    if m and re.search(r"R\d+", m.group(2)):  # (its agents come from the clause after it)
        return _clauses(m.group(1)) + _clauses(m.group(2))
    parts = [p for part in text.split(";") for p in _SEQUENCE.split(part) if p and p.strip(" ,;")]
    out: list[str] = []
    for p in parts:
        for q in _BEFORE_GERUND.split(p):  # "slow down before turning left": in that order
            am = _AFTER_GERUND.match(q)  # "turn left after slowing down": the other order
            if am and not _AGENT_PLACEHOLDER.search(am.group(2)):
                out.extend([am.group(2), am.group(1)])
            else:
                segs = [s for s in _NEW_SUBJECT.split(q) if s and s.strip(" ,;")]
                segs = [x for seg in segs for x in _comma_list(seg)]
                for seg in segs:  # "R1 and R2 slow down": a segment of agents only joins the next one
                    if out and _ONLY_REFS.match(out[-1]) and seg is not segs[0]:
                        out[-1] = out[-1] + " and " + seg
                    else:
                        out.append(seg)
    return [c.strip(" ,;") for c in out]


def _comma_list(clause: str) -> list[str]:
    """ "slows a little, waits, and sets off" -> its parts, where every part states an action."""
    parts = [p for p in re.split(r"\s*,\s*(?:and\s+)?", clause) if p.strip()]
    if len(parts) > 1 and all(_actions(p) for p in parts):
        return parts
    return [clause]


def _actions(clause: str) -> list[tuple[int, ActionType]]:
    """``(position, tag)`` of the actions a clause states, in order of position; each span read once."""
    clause = _AGENT_PLACEHOLDER.sub(lambda m: " " * len(m.group()), clause)  # agents state no action
    taken: list[tuple[int, int]] = []
    found: list[tuple[int, ActionType]] = []
    for tag, pat in _ACTION_RES:
        for m in pat.finditer(clause):
            if any(m.start() < e and s < m.end() for s, e in taken):
                continue
            if tag is not ActionType.KEEP_LANE and re.search(
                r"(?:\bnot|n't|\bnever|\bwithout|\bno)\s+(?:\w+\s+)?$", clause[: m.start()]
            ):
                if tag not in (ActionType.PARKED, ActionType.STRAIGHT):
                    continue
            taken.append(m.span())
            found.append((m.start(), tag))
    found.sort()
    out: list[tuple[int, ActionType]] = []
    for pos, tag in found:
        if all(t is not tag for _, t in out):
            out.append((pos, tag))
    return out


def _interactions(clause: str) -> list[tuple[int, InteractionType, int, bool]]:
    """``(position, tag, placeholder index of the other agent, passive)`` in the clause."""
    out: list[tuple[int, InteractionType, int, bool]] = []
    taken: list[tuple[int, int]] = []
    for m in _PASSIVE.finditer(clause):
        tag = _PASSIVE_TAG[" ".join(m.group(1).lower().split())]
        out.append((m.start(), tag, int(m.group(2)[1:]), True))
        taken.append(m.span())
    for tag, pat in _INTERACTION_RES:
        for m in pat.finditer(clause):
            if any(m.start() < e and s < m.end() for s, e in taken):
                continue
            other = next(g for g in m.groups() if g)
            out.append((m.start(), tag, int(other[1:]), False))
            taken.append(m.span())
    out.sort()
    return out


@dataclass
class _Clause:
    subjects: list[int]  # placeholder indices of the acting agents
    own_subjects: bool  # named in this clause (a new subject starts a new chain of clauses)
    when: _When | None
    actions: list[ActionType]
    interactions: list[tuple[InteractionType, int, bool]]  # (tag, other agent, passive)


def _read_clauses(s: str, h: float) -> list[_Clause]:
    out: list[_Clause] = []
    pending: _When | None = None  # a time phrase standing alone ("Towards the end, ...")
    for clause in _clauses(s):
        rest, when = _find_time(clause, h)
        inter = _interactions(rest)
        acts = [t for _, t in _actions(rest)]
        first_verb = min([p for p, *_ in inter] + [len(rest)])
        objects = {o for _, _, o, passive in inter if not passive}
        lead = [int(x[1:]) for x in _AGENT_PLACEHOLDER.findall(rest[:first_verb])]
        lead = [r for r in dict.fromkeys(lead) if r not in objects]
        if not inter and not acts:
            if when is not None and pending is None:
                pending = when
            if lead and out and not out[-1].own_subjects:
                out[-1].subjects, out[-1].own_subjects = lead, True
            elif lead:  # "<A1>, after a second, ..." -- the subject stands alone: the next clause's
                out.append(_Clause(lead, True, None, [], []))
            continue
        if when is None:
            when, pending = pending, None
        out.append(_Clause(lead, bool(lead), when, acts, [(t, o, p) for _, t, o, p in inter]))
    # a bare subject clause lends its agents to the clause after it
    merged: list[_Clause] = []
    for c in out:
        if merged and not merged[-1].actions and not merged[-1].interactions and not c.own_subjects:
            c.subjects, c.own_subjects = merged[-1].subjects, True
            merged[-1] = c
        else:
            merged.append(c)
    merged = [c for c in merged if c.actions or c.interactions]
    # clauses without their own agents act with the previous clause's, else the next one's
    for k, c in enumerate(merged):
        if c.subjects:
            continue
        prev = next((d.subjects for d in reversed(merged[:k]) if d.subjects), None)
        nxt = next((d.subjects for d in merged[k + 1 :] if d.subjects), None)
        c.subjects = list(prev or nxt or [])
        if prev is None and nxt is not None:  # "After slowing down, <A1> turns left": one chain, in order
            c.own_subjects = True
            if k + 1 < len(merged) and merged[k + 1].subjects == nxt:
                merged[k + 1].own_subjects = False
    return [c for c in merged if c.subjects]


def read_free_sentence(text: str, scene: Scene, horizon: float = 8.0) -> Sentence | None:
    """The action and interaction tags a free-wording sentence states (module doc), or None.

    Agents are resolved against ``scene`` (``<A{i}>`` = ``scene.agents.ids[i]``, ``<ego>`` = SDC); times are
    seconds after the current step, clipped to ``[0, horizon]``.
    """
    h = float(horizon)
    body = text.strip().rstrip(".!").strip()
    placed = _placeholders(body, scene)
    if placed is None:
        return None
    s, ids = placed
    if not ids:
        return None
    s = re.sub(
        r"\b(?:the\s+)?(?:ego|av|autonomous\s+vehicle|self-driving\s+car)\s+(?=R\d+\b)", "", s, flags=re.I
    )
    s = _OVERTAKE_FULLY.sub(lambda m: f"OVERTAKES_FULLY {m.group(1)}", s)
    clauses = _read_clauses(s, h)
    if not clauses:
        return None
    # chains: a clause naming its own agents starts one; the clauses after it (then, afterwards) continue it
    chains: list[list[_Clause]] = []
    for c in clauses:
        if c.own_subjects or not chains:
            chains.append([c])
        else:
            chains[-1].append(c)
    tags: list[ParsedTag] = []
    for chain in chains:
        for c, (t0, t1) in zip(chain, _intervals([c.when for c in chain], h)):
            if t1 <= t0:
                continue
            for a in c.subjects:
                for act in c.actions:
                    tags.append(ParsedTag(act.value, (ids[a],), t0, t1))
                for tag, other, passive in c.interactions:
                    pair = (ids[other], ids[a]) if passive else (ids[a], ids[other])
                    if pair[0] != pair[1]:
                        tags.append(ParsedTag(tag.value, pair, t0, t1))
    if not tags:
        return None
    kind = "interaction" if all(len(t.agents) == 2 for t in tags) else "action"
    return Sentence(text, kind, tuple(dict.fromkeys(tags)))


def _intervals(whens: list[_When | None], h: float) -> list[tuple[float, float]]:
    """``[t0, t1]`` per clause of one chain, in seconds: stated times as stated; a relative one counted from
    the previous clause's end; an open end closed by the next stated start (else the horizon); clauses
    without a time (and an open-ended one before them) share what is left of the span equally."""
    n = len(whens)
    out: list[tuple[float, float]] = []
    prev_end = 0.0
    i = 0
    while i < n:
        w = whens[i]
        if w is None:
            t0, t1, j = prev_end, None, i
        else:
            t0 = prev_end + (w.start or 0.0) if w.relative else (w.start if w.start is not None else prev_end)
            t0 = min(max(t0, 0.0), h)
            t1 = None if w.end is None else min(max((t0 + w.end) if w.relative else w.end, t0), h)
            j = i + 1
        if t1 is not None:
            out.append((t0, t1))
            prev_end, i = t1, j
            continue
        k = j
        while k < n and whens[k] is None:  # the untimed clauses that share the open span
            k += 1
        stop = h
        if k < n and not whens[k].relative and whens[k].start is not None:  # type: ignore[union-attr]
            stop = float(whens[k].start)  # type: ignore[union-attr, arg-type]
        if stop <= t0:
            stop = h
        parts = k - i
        step = (stop - t0) / parts
        for m in range(parts):
            out.append((t0 + m * step, t0 + (m + 1) * step))
        prev_end, i = stop, k
    return [(round(a, 6), round(b, 6)) for a, b in out]
