"""The prompt schema (ProSim-Instruct): goal points, route sketches, action tags, interactions, text.

Conventions
-----------
* **Agents** are named by their scene agent id (``scene.agents.ids[i]``, a string).
* **Text** refers to agents as ``<A{i}>`` (also accepted: ``<A_{i}>``), where ``i`` is the agent's
  index in ``scene.agents`` (the documented ordering: the order of the source's tracks, the same order
  as ``scene.agents.ids``); ``<ego>`` is an alias for the SDC (``scene.sdc_index``).
* **Positions** are in the scene frame (metres; the SDC at ``current_index`` is the origin, axes not
  rotated).
* **Times** are seconds after the current step (``scene.current_index``): step ``k`` after the
  current one is ``k * dt`` seconds. Goal times lie in ``(0, horizon]``, tag intervals in
  ``[0, horizon]``; the horizon is 8.0 s by default (80 steps at 10 Hz).

Every model raises :class:`prosim.errors.PromptValidationError` (never a bare pydantic error) whose
``field`` is the dotted path of the offending value, e.g. ``agents[2].actions[0].t_end``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from enum import Enum
from typing import TYPE_CHECKING, Any, ClassVar

from pydantic import (
    AliasChoices,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from prosim.errors import PromptValidationError

if TYPE_CHECKING:  # pragma: no cover
    from prosim.scene import Scene

#: Version of this schema written into every :class:`ScenePrompts`. Readers accept any ``1.x``.
SCHEMA_VERSION = "1.0"
#: Default prompt horizon in seconds (WOMD: 80 future steps at 10 Hz).
DEFAULT_HORIZON_S = 8.0
#: A route sketch whose points all lie within this many metres of each other is degenerate.
MIN_SKETCH_EXTENT_M = 0.01
#: Slack (seconds) when comparing times with the horizon, absorbing float rounding of ``k * dt``.
TIME_TOLERANCE_S = 1e-6

#: Agent references in text: ``<A3>``, ``<A_3>`` (group 1 = index, at most 9 digits) or ``<ego>`` (group 2).
AGENT_REF_PATTERN = re.compile(r"<(?:A_?(\d{1,9})|(ego))>")
#: An agent reference whose index has too many digits to be one (refused by :class:`ScenePrompts`).
_LONG_REF = re.compile(r"<A_?\d{10,}>")


class ActionType(str, Enum):
    """Single-agent action tags (paper Section 5; ProSim-Instruct ``V_Action``)."""

    ACCELERATE = "Accelerate"
    DECELERATE = "Decelerate"
    KEEP_SPEED = "KeepSpeed"
    STOPPING = "Stopping"
    PARKED = "Parked"
    LEFT_TURN = "LeftTurn"
    RIGHT_TURN = "RightTurn"
    STRAIGHT = "Straight"
    LEFT_LANE_CHANGE = "LeftLaneChange"
    RIGHT_LANE_CHANGE = "RightLaneChange"
    KEEP_LANE = "KeepLane"

    @property
    def group(self) -> str:
        """``"speed"``, ``"turn"`` or ``"lane"``."""
        return _ACTION_GROUP[self]


_ACTION_GROUP = {
    ActionType.ACCELERATE: "speed",
    ActionType.DECELERATE: "speed",
    ActionType.KEEP_SPEED: "speed",
    ActionType.STOPPING: "speed",
    ActionType.PARKED: "speed",
    ActionType.LEFT_TURN: "turn",
    ActionType.RIGHT_TURN: "turn",
    ActionType.STRAIGHT: "turn",
    ActionType.LEFT_LANE_CHANGE: "lane",
    ActionType.RIGHT_LANE_CHANGE: "lane",
    ActionType.KEEP_LANE: "lane",
}


class InteractionType(str, Enum):
    """Two-agent interaction tags ``Tag(a, b)``; the order of ``(a, b)`` means:

    * ``Following``: ``a`` drives behind ``b`` in the same lane, same direction.
    * ``ParallelDriving``: ``a`` drives beside ``b``, ``a`` on the left.
    * ``Merging``: ``a`` moves into ``b``'s lane, ahead of ``b``.
    * ``ByPassing``: ``a`` passes ``b`` (``a`` faster, in an adjacent lane). The official release's
      ``Overtaking`` reads as ``ByPassing``.
    * ``Yielding``: ``a`` slows or waits while ``b`` crosses ``a``'s path ahead of it.
    * ``Overtakes``: ``a`` overtakes ``b`` completely: behind ``b`` in its lane, past it in an adjacent
      lane (a ``ByPassing``), then ahead of ``b`` in ``b``'s lane.
    * ``CutsIn``: ``a`` cuts in front of ``b``: a ``Merging`` that ends with a short time headway for
      ``b`` (gap / ``b``'s speed).
    """

    FOLLOWING = "Following"
    PARALLEL_DRIVING = "ParallelDriving"
    MERGING = "Merging"
    BYPASSING = "ByPassing"
    YIELDING = "Yielding"
    OVERTAKES = "Overtakes"
    CUTS_IN = "CutsIn"

    @classmethod
    def _missing_(cls, value: object) -> InteractionType | None:
        if isinstance(value, str) and value in ("Overtaking", "ByPassingLeft", "ByPassingRight"):
            return cls.BYPASSING
        return None


def _loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)[:60]
    return out


def shown(value: Any, limit: int = 60) -> str:
    """A short description of an input value for an error message: the ``repr`` of a scalar (cut
    to ``limit`` characters), the type and length of anything bigger (never the whole input)."""
    if isinstance(value, (list, tuple, dict, set)):
        return f"a {type(value).__name__} of {len(value)} items"
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return f"an integer of {value.bit_length()} bits"
    text = (
        repr(value)
        if isinstance(value, (str, bytes, int, float, bool, type(None)))
        else f"a {type(value).__name__}"
    )
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _convert(err: ValidationError, prefix: str = "") -> PromptValidationError:
    first = err.errors(include_input=True, include_url=False)[0]
    loc = tuple(p for p in first.get("loc", ()) if p not in ("function-after", "function-before"))
    field = _loc(loc)
    if prefix:
        field = f"{prefix}.{field}" if field and not field.startswith("[") else prefix + field
    msg = str(first.get("msg", "invalid value"))
    inner = (first.get("ctx") or {}).get("error")
    if isinstance(inner, PromptValidationError):  # raised by a nested model or a validator
        if inner.field:
            field = f"{field}{'' if inner.field.startswith('[') or not field else '.'}{inner.field}"
        msg = inner.message
    elif first.get("type") == "enum":
        ctx = first.get("ctx") or {}
        msg = f"unknown tag {shown(first.get('input'))}; expected {ctx.get('expected', 'a known tag')}"
    elif msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    elif "input" in first and first.get("type") not in ("missing",):
        msg = f"{msg} (got {shown(first['input'])})"
    if len(msg) > 300:
        msg = msg[:297] + "..."
    if len(field) > 200:
        field = field[:197] + "..."
    return PromptValidationError(msg, field=field or None)


class _Model(BaseModel):
    """Base: frozen pydantic model, positional construction, errors as PromptValidationError."""

    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)
    _positional: ClassVar[tuple[str, ...]] = ()

    def __init__(self, *args: Any, **data: Any) -> None:
        if args:
            names = self._positional or tuple(type(self).model_fields)
            if len(args) > len(names):
                raise PromptValidationError(
                    f"{type(self).__name__} takes at most {len(names)} positional "
                    f"arguments ({', '.join(names)}), got {len(args)}"
                )
            for name, value in zip(names, args):
                if name in data:
                    raise PromptValidationError(f"{type(self).__name__} got {name!r} twice", field=name)
                data[name] = value
        try:
            super().__init__(**data)
        except ValidationError as err:
            raise _convert(err) from None

    @classmethod
    def model_validate(cls, obj: Any, *args: Any, **kwargs: Any) -> Any:  # type: ignore[override]
        try:
            return super().model_validate(obj, *args, **kwargs)
        except ValidationError as err:
            raise _convert(err) from None


def _finite(value: float, what: str) -> float:
    if not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number, got {value!r}")
    return value


class GoalPoint(_Model):
    """Reach ``(x, y)`` (metres, scene frame) at ``t`` seconds after the current step, ``t > 0``.

    A destination (the paper's goal point, labelled at the last valid position): models trained on labelled
    goals arrive at it and stay, also when ``t`` is before the horizon; a point to pass through is a route
    sketch's."""

    x: float
    y: float
    t: float

    @field_validator("x", "y")
    @classmethod
    def _xy(cls, v: float) -> float:
        return _finite(v, "coordinate")

    @field_validator("t")
    @classmethod
    def _t(cls, v: float) -> float:
        _finite(v, "time")
        if v <= 0:
            raise ValueError(f"goal time {v} s must be after the current step (> 0 s)")
        return v


class RouteSketch(_Model):
    """An ordered, variable-length list of ``(x, y)`` points (metres, scene frame) to drive along.

    At least 2 points, not all within :data:`MIN_SKETCH_EXTENT_M` of each other.
    """

    points: tuple[tuple[float, float], ...]

    @field_validator("points")
    @classmethod
    def _points(cls, v: tuple[tuple[float, float], ...]) -> tuple[tuple[float, float], ...]:
        if len(v) == 0:
            raise ValueError("route sketch is empty; expected at least 2 points")
        if len(v) < 2:
            raise ValueError("route sketch has 1 point; expected at least 2 (use a GoalPoint for one point)")
        xs = [p[0] for p in v]
        ys = [p[1] for p in v]
        for p in v:
            _finite(p[0], "sketch coordinate")
            _finite(p[1], "sketch coordinate")
        extent = math.hypot(max(xs) - min(xs), max(ys) - min(ys))
        if extent < MIN_SKETCH_EXTENT_M:
            raise ValueError(
                f"route sketch is degenerate: all {len(v)} points lie within {extent:.3g} m; "
                f"expected an extent of at least {MIN_SKETCH_EXTENT_M} m"
            )
        return v

    def as_array(self) -> Any:
        """``[N, 2]`` float64 numpy array of the points."""
        import numpy as np

        return np.asarray(self.points, dtype=np.float64).reshape(-1, 2)


class _Interval(_Model):
    """Validators shared by the interval tags (fields are declared in the subclasses, tag first)."""

    @field_validator("t_start", "t_end", check_fields=False)
    @classmethod
    def _time(cls, v: float) -> float:
        _finite(v, "time")
        if v < -TIME_TOLERANCE_S:
            raise ValueError(f"time {v} s is before the current step; expected >= 0 s")
        return v

    @model_validator(mode="after")
    def _order(self) -> _Interval:
        if self.t_end < self.t_start:  # type: ignore[attr-defined]
            raise PromptValidationError(
                f"t_end {self.t_end} s is before t_start {self.t_start} s",  # type: ignore[attr-defined]
                field="t_end",
            )
        return self

    @property
    def duration(self) -> float:
        """``t_end - t_start`` in seconds."""
        return float(self.t_end - self.t_start)  # type: ignore[attr-defined]


class ActionTag(_Interval):
    """Action ``tag`` held from ``t_start`` to ``t_end`` (seconds after the current step)."""

    tag: ActionType = Field(validation_alias=AliasChoices("tag", "type"))
    t_start: float
    t_end: float


class InteractionTag(_Interval):
    """Interaction ``tag`` between ``agents = (a, b)`` (ids; order per :class:`InteractionType`)."""

    tag: InteractionType = Field(validation_alias=AliasChoices("tag", "type"))
    agents: tuple[str, str]
    t_start: float
    t_end: float

    @field_validator("agents", mode="before")
    @classmethod
    def _agents(cls, v: Any) -> Any:
        if isinstance(v, (list, tuple)):
            v = tuple(str(a) for a in v)
            if len(v) == 2 and v[0] == v[1]:
                raise ValueError(f"interaction names agent {v[0]!r} twice; expected two different agents")
        return v


class AgentPrompts(_Model):
    """All prompts of one agent (``agent`` = scene agent id)."""

    _positional: ClassVar[tuple[str, ...]] = ("agent", "goal", "sketch", "actions")
    agent: str
    goal: GoalPoint | None = None
    sketch: RouteSketch | None = None
    actions: tuple[ActionTag, ...] = ()

    @field_validator("agent", mode="before")
    @classmethod
    def _agent(cls, v: Any) -> Any:
        return str(v) if isinstance(v, int) else v


class ScheduleMode(str, Enum):
    """How a prompt change (a :class:`ScheduledPrompts` entry or a fired :class:`Trigger`) combines
    with what an agent already has.

    * ``replace``: the agent's goal, sketch and action tags are replaced by the entry's (an agent
      entry with no prompts clears them).
    * ``add``: the entry's goal / sketch replace the agent's where given; its action tags are added.

    The scene text and the interaction prompts are scene-level and stay as they are in both modes (an
    agent whose goal changes keeps the interactions it takes part in).
    """

    REPLACE = "replace"
    ADD = "add"


def _unique_agents(agents: tuple[AgentPrompts, ...]) -> None:
    seen: list[str] = []
    for i, a in enumerate(agents):
        if a.agent in seen:
            raise PromptValidationError(
                f"agent {a.agent!r} appears twice; expected one entry per agent", field=f"agents[{i}].agent"
            )
        seen.append(a.agent)


class ScheduledPrompts(_Model):
    """Prompts that take effect during the rollout, at the re-plan at ``at`` seconds.

    Attributes:
        at: seconds after the scene's current step, ``> 0``; must be a re-plan time of the rollout
            (a multiple of ``replan_every * dt``, checked by the Simulator: e.g. 2.0 s is re-plan 4
            with the default 5 steps at 10 Hz).
        mode: :class:`ScheduleMode` (default ``replace``).
        agents: the new prompts, one entry per agent. Their times (goal ``t``, tag intervals) are
            seconds after ``at`` (the moment the change takes effect); ``at`` plus them must lie
            within the horizon.

    At ``at`` the model's Generator re-runs for these agents only, in their then-current frame;
    every other agent keeps its policy token (and, for the same seed, its trajectory until it
    reacts to the changed agents).
    """

    _positional: ClassVar[tuple[str, ...]] = ("at", "agents", "mode")
    at: float
    agents: tuple[AgentPrompts, ...]
    mode: ScheduleMode = ScheduleMode.REPLACE

    @field_validator("at")
    @classmethod
    def _at(cls, v: float) -> float:
        _finite(v, "time")
        if v <= 0:
            raise ValueError(
                f"schedule time {v} s must be after the current step (> 0 s); put prompts "
                "for the start in 'agents'"
            )
        return v

    @field_validator("agents")
    @classmethod
    def _agents(cls, v: tuple[AgentPrompts, ...]) -> tuple[AgentPrompts, ...]:
        if not v:
            raise ValueError("a schedule entry needs at least one agent entry")
        _unique_agents(v)
        return v


# ------------------------------------------------------------------------------------------ triggers
#: Agent names in trigger conditions that mean the SDC (the AV under test).
EGO_NAMES = ("ego", "<ego>", "sdc")


def _agent_name(v: Any) -> Any:
    return str(v) if isinstance(v, int) and not isinstance(v, bool) else v


class _Threshold(_Model):
    """``below`` / ``above`` bounds (at least one); the condition holds when the value is strictly
    below ``below`` and strictly above ``above``."""

    below: float | None = None
    above: float | None = None

    @field_validator("below", "above")
    @classmethod
    def _num(cls, v: float | None) -> float | None:
        return None if v is None else _finite(v, "threshold")

    @model_validator(mode="after")
    def _one(self) -> _Threshold:
        if self.below is None and self.above is None:
            raise PromptValidationError("needs 'below' or 'above' (or both)", field="below")
        if self.below is not None and self.above is not None and self.above >= self.below:
            raise PromptValidationError(
                f"'above' {self.above} is not below 'below' {self.below}; the condition could never hold",
                field="above",
            )
        return self

    def holds(self, value: float) -> bool:
        """Whether ``value`` satisfies the bounds."""
        return (self.below is None or value < self.below) and (self.above is None or value > self.above)


class _Pair(_Threshold):
    between: tuple[str, str]

    @field_validator("between", mode="before")
    @classmethod
    def _between(cls, v: Any) -> Any:
        if isinstance(v, (list, tuple)):
            v = tuple(_agent_name(a) for a in v)
            if len(v) == 2 and v[0] == v[1]:
                raise ValueError(f"names agent {v[0]!r} twice; expected two different agents")
        return v


class DistanceCondition(_Pair):
    """Centre-to-centre distance (metres) between the agents ``between = (a, b)`` (ids or ``ego``)."""


class TTCCondition(_Pair):
    """Time to collision (seconds) of ``between = (a, b)``: when their discs (radius = half the mean
    of length and width) first touch if both keep their current velocity; infinite when they do not
    close in (so only ``below`` is useful), 0 when they already overlap."""


class TimeCondition(_Model):
    """Elapsed time: holds from ``after`` seconds after the scene's current step on."""

    after: float

    @field_validator("after")
    @classmethod
    def _after(cls, v: float) -> float:
        _finite(v, "time")
        if v < 0:
            raise ValueError(f"time {v} s is before the current step; expected >= 0 s")
        return v


class SpeedCondition(_Threshold):
    """Speed (m/s) of ``agent`` (an id or ``ego``)."""

    agent: str

    @field_validator("agent", mode="before")
    @classmethod
    def _agent(cls, v: Any) -> Any:
        return _agent_name(v)


class Condition(_Model):
    """One node of a trigger condition: exactly one of the keys.

    Attributes:
        all: every sub-condition holds. any: at least one holds.
        distance: :class:`DistanceCondition`. ttc: :class:`TTCCondition`. time: :class:`TimeCondition`.
        speed: :class:`SpeedCondition`.
    """

    all: tuple[Condition, ...] | None = None
    any: tuple[Condition, ...] | None = None
    distance: DistanceCondition | None = None
    ttc: TTCCondition | None = None
    time: TimeCondition | None = None
    speed: SpeedCondition | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> Condition:
        keys = [k for k in type(self).model_fields if getattr(self, k) is not None]
        if len(keys) != 1:
            raise PromptValidationError(
                f"a condition has exactly one of all, any, distance, ttc, time, speed; got {keys or 'none'}"
            )
        for k in ("all", "any"):
            v = getattr(self, k)
            if v is not None and not v:
                raise PromptValidationError(f"'{k}' needs at least one condition", field=k)
        return self

    @property
    def kind(self) -> str:
        """The key that is set (``"all"``, ``"distance"`` ...)."""
        return next(k for k in type(self).model_fields if getattr(self, k) is not None)

    def agent_refs(self, prefix: str = "") -> Iterator[tuple[str, str]]:
        """``(agent name, dotted field)`` for every agent the condition names."""
        k = self.kind
        v = getattr(self, k)
        where = f"{prefix}.{k}" if prefix else k
        if k in ("all", "any"):
            for i, c in enumerate(v):
                yield from c.agent_refs(f"{where}[{i}]")
        elif k in ("distance", "ttc"):
            for i, a in enumerate(v.between):
                yield a, f"{where}.between[{i}]"
        elif k == "speed":
            yield v.agent, f"{where}.agent"


class Trigger(_Model):
    """A prompt change that fires once, at the first re-plan where ``when`` holds.

    Attributes:
        when: the :class:`Condition`, evaluated at every re-plan on the simulated state (each rollout
            on its own).
        agents: the prompts it sets, one entry per agent; their times are seconds after the firing.
        mode: :class:`ScheduleMode` (default ``replace``).
        name: an optional label (reported when it fires).
    """

    when: Condition
    agents: tuple[AgentPrompts, ...]
    mode: ScheduleMode = ScheduleMode.REPLACE
    name: str | None = None

    @field_validator("agents")
    @classmethod
    def _agents(cls, v: tuple[AgentPrompts, ...]) -> tuple[AgentPrompts, ...]:
        if not v:
            raise ValueError("a trigger needs at least one agent entry")
        _unique_agents(v)
        return v


class ScenePrompts(_Model):
    """Prompts for one scene: per-agent prompts, interactions, a free-text prompt, prompt changes
    during the rollout (a time schedule and triggers) and optionally the scene they are for.

    Attributes:
        version: schema version (:data:`SCHEMA_VERSION`); any ``1.x`` is read.
        scenario_id: the scene's scenario id (checked by :meth:`validate_for` when both are set).
        agents: per-agent prompts at the start, at most one entry per agent.
        interactions: two-agent tags.
        text: sentences referring to agents as ``<A{i}>`` / ``<ego>``, or None.
        schedule: :class:`ScheduledPrompts`, prompt changes at fixed times (sorted by ``at``).
        triggers: :class:`Trigger`, prompt changes when a condition first holds.
        scene: the scene spec these prompts are for (``embedded#3``, ``PATH#scenario_id``; a relative
            path is relative to the prompt file), so a prompt file is a runnable scenario
            (``prosim simulate --prompts FILE``, ``ProsimAVEnv.from_scenario(FILE)``), or None.
        description: free text for people (what the scenario tests); the model never reads it.
    """

    _positional: ClassVar[tuple[str, ...]] = ("version", "scenario_id", "agents", "interactions", "text")
    version: str = SCHEMA_VERSION
    scenario_id: str | None = None
    agents: tuple[AgentPrompts, ...] = ()
    interactions: tuple[InteractionTag, ...] = ()
    text: str | None = None
    schedule: tuple[ScheduledPrompts, ...] = ()
    triggers: tuple[Trigger, ...] = ()
    scene: str | None = None
    description: str | None = None

    @field_validator("schedule")
    @classmethod
    def _schedule(cls, v: tuple[ScheduledPrompts, ...]) -> tuple[ScheduledPrompts, ...]:
        for i in range(1, len(v)):
            if v[i].at < v[i - 1].at:
                raise PromptValidationError(
                    f"schedule time {v[i].at} s is before the previous entry's {v[i - 1].at} s; "
                    "expected entries sorted by 'at'",
                    field=f"[{i}].at",
                )
        return v

    @field_validator("text")
    @classmethod
    def _text(cls, v: str | None) -> str | None:
        if v is not None and _LONG_REF.search(v):
            raise ValueError(
                "text has an agent reference <A...> with more than 9 digits; expected <A{i}> "
                "with a scene agent index"
            )
        return v

    @field_validator("version")
    @classmethod
    def _version(cls, v: str) -> str:
        if v.split(".")[0] != SCHEMA_VERSION.split(".")[0]:
            raise ValueError(f"unsupported prompt schema version {v!r}; this prosim reads {SCHEMA_VERSION}")
        return v

    @model_validator(mode="after")
    def _unique(self) -> ScenePrompts:
        seen: set[str] = set()
        for a in self.agents:
            if a.agent in seen:
                raise PromptValidationError(
                    f"agent {a.agent!r} appears twice; expected one entry per agent",
                    field=f"agents[{[x.agent for x in self.agents].index(a.agent, len(seen))}].agent",
                )
            seen.add(a.agent)
        return self

    # ------------------------------------------------------------------ queries
    def for_agent(self, agent_id: str) -> AgentPrompts | None:
        """The prompts of ``agent_id``, or None."""
        for a in self.agents:
            if a.agent == str(agent_id):
                return a
        return None

    def iter_actions(self) -> Iterator[tuple[str, ActionTag]]:
        """``(agent id, tag)`` for every action tag."""
        for a in self.agents:
            for tag in a.actions:
                yield a.agent, tag

    def text_agent_indices(self) -> list[int | None]:
        """Agent indices referenced by the text, in order of appearance (None for ``<ego>``)."""
        if not self.text:
            return []
        return [None if m.group(2) else int(m.group(1)) for m in AGENT_REF_PATTERN.finditer(self.text)]

    def sentences(self) -> list[str]:
        """The text split into sentences (one per line; empty lines dropped)."""
        if not self.text:
            return []
        return [s.strip() for s in self.text.splitlines() if s.strip()]

    # --------------------------------------------------------------- validation
    def validate_for(self, scene: Scene, horizon: float = DEFAULT_HORIZON_S) -> ScenePrompts:
        """Check these prompts against ``scene``: known agents, times within ``horizon`` seconds,
        text references to existing agents. Returns ``self``; raises :class:`PromptValidationError`
        naming the field (``agents[1].goal.t`` ...)."""
        ids = set(scene.agents.ids)
        limit = float(horizon) + TIME_TOLERANCE_S
        if (
            self.scenario_id is not None
            and scene.scenario_id is not None
            and self.scenario_id != scene.scenario_id
        ):
            raise PromptValidationError(
                f"prompts are for scenario {self.scenario_id!r}, scene is {scene.scenario_id!r}",
                field="scenario_id",
            )

        def unknown(agent: str, field: str) -> PromptValidationError:
            return PromptValidationError(
                f"unknown agent {agent!r}; the scene has {len(ids)} agents "
                f"(ids such as {list(scene.agents.ids[:3])})",
                field=field,
            )

        def check_interval(t0: float, t1: float, field: str) -> None:
            for name, v in (("t_start", t0), ("t_end", t1)):
                if v > limit:
                    raise PromptValidationError(
                        f"time {v} s is outside the horizon [0, {horizon}] s", field=f"{field}.{name}"
                    )

        for i, a in enumerate(self.agents):
            if a.agent not in ids:
                raise unknown(a.agent, f"agents[{i}].agent")
            if a.goal is not None and a.goal.t > limit:
                raise PromptValidationError(
                    f"goal time {a.goal.t} s is outside the horizon (0, {horizon}] s",
                    field=f"agents[{i}].goal.t",
                )
            for j, tag in enumerate(a.actions):
                check_interval(tag.t_start, tag.t_end, f"agents[{i}].actions[{j}]")
        for k, it in enumerate(self.interactions):
            for n, agent in enumerate(it.agents):
                if agent not in ids:
                    raise unknown(agent, f"interactions[{k}].agents[{n}]")
            check_interval(it.t_start, it.t_end, f"interactions[{k}]")

        def check_agents(entries: tuple[AgentPrompts, ...], where: str, budget: float) -> None:
            lim = budget + TIME_TOLERANCE_S
            for i, a in enumerate(entries):
                if a.agent not in ids:
                    raise unknown(a.agent, f"{where}.agents[{i}].agent")
                if a.goal is not None and a.goal.t > lim:
                    raise PromptValidationError(
                        f"goal time {a.goal.t} s after the change is outside the horizon "
                        f"(the change leaves {budget:g} s of the {horizon} s)",
                        field=f"{where}.agents[{i}].goal.t",
                    )
                for j, tag in enumerate(a.actions):
                    for name, v in (("t_start", tag.t_start), ("t_end", tag.t_end)):
                        if v > lim:
                            raise PromptValidationError(
                                f"time {v} s after the change is outside the horizon (the change "
                                f"leaves {budget:g} s of the {horizon} s)",
                                field=f"{where}.agents[{i}].actions[{j}].{name}",
                            )

        for k, entry in enumerate(self.schedule):
            if entry.at >= float(horizon) - TIME_TOLERANCE_S:
                raise PromptValidationError(
                    f"schedule time {entry.at} s is not before the end of the horizon {horizon} s",
                    field=f"schedule[{k}].at",
                )
            check_agents(entry.agents, f"schedule[{k}]", float(horizon) - entry.at)
        for k, trig in enumerate(self.triggers):
            for agent, where in trig.when.agent_refs(f"triggers[{k}].when"):
                if agent.lower() not in EGO_NAMES and agent not in ids:
                    raise unknown(agent, where)
            for i, a in enumerate(trig.agents):
                if a.agent.lower() in EGO_NAMES:
                    raise PromptValidationError(
                        "a trigger cannot prompt the ego; name one of the simulated agents",
                        field=f"triggers[{k}].agents[{i}].agent",
                    )
            check_agents(trig.agents, f"triggers[{k}]", float(horizon))
        if self.text:
            for m in AGENT_REF_PATTERN.finditer(self.text):
                if m.group(1) is not None and int(m.group(1)) >= scene.num_agents:
                    raise PromptValidationError(
                        f"text refers to {m.group(0)} but the scene has "
                        f"{scene.num_agents} agents (<A0>..<A{scene.num_agents - 1}>)",
                        field="text",
                    )
        return self


def agent_ref(index: int, sdc_index: int | None = None) -> str:
    """The text reference of agent ``index``: ``<ego>`` for the SDC, else ``<A{index}>``."""
    return "<ego>" if sdc_index is not None and index == sdc_index else f"<A{index}>"


def resolve_agent_ref(ref: str, scene: Scene) -> str:
    """Scene agent id of a text reference ``<A{i}>`` / ``<A_{i}>`` / ``<ego>``."""
    m = AGENT_REF_PATTERN.fullmatch(ref.strip())
    if not m:
        raise PromptValidationError(
            f"{ref!r} is not an agent reference; expected <A{{i}}> or <ego>", field="text"
        )
    if m.group(2):
        return scene.sdc_id
    i = int(m.group(1))
    if i >= scene.num_agents:
        raise PromptValidationError(
            f"{ref} refers to agent index {i}; the scene has {scene.num_agents}", field="text"
        )
    return scene.agents.ids[i]
