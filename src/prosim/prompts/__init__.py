"""Prompt schema (ProSim-Instruct): :class:`GoalPoint`, :class:`RouteSketch`, :class:`ActionTag`,
:class:`AgentPrompts`, :class:`InteractionTag`, :class:`ScenePrompts`, and JSON/YAML I/O.

Agent ordering for text: ``<A{i}>`` is ``scene.agents.ids[i]``; ``<ego>`` is the SDC. Positions are
scene-frame metres; times are seconds after ``scene.current_index`` (horizon 8 s by default).
See :mod:`prosim.prompts.schema`.
"""

from prosim.prompts.io import load_prompts, prompts_from_dict, prompts_to_dict, save_prompts
from prosim.prompts.schema import (
    AGENT_REF_PATTERN,
    DEFAULT_HORIZON_S,
    MIN_SKETCH_EXTENT_M,
    SCHEMA_VERSION,
    ActionTag,
    ActionType,
    AgentPrompts,
    Condition,
    DistanceCondition,
    GoalPoint,
    InteractionTag,
    InteractionType,
    RouteSketch,
    ScenePrompts,
    ScheduledPrompts,
    ScheduleMode,
    SpeedCondition,
    TimeCondition,
    Trigger,
    TTCCondition,
    agent_ref,
    resolve_agent_ref,
)

__all__ = [
    "AGENT_REF_PATTERN",
    "DEFAULT_HORIZON_S",
    "MIN_SKETCH_EXTENT_M",
    "SCHEMA_VERSION",
    "ActionTag",
    "ActionType",
    "AgentPrompts",
    "Condition",
    "DistanceCondition",
    "GoalPoint",
    "InteractionTag",
    "InteractionType",
    "RouteSketch",
    "ScenePrompts",
    "ScheduleMode",
    "ScheduledPrompts",
    "SpeedCondition",
    "TTCCondition",
    "TimeCondition",
    "Trigger",
    "agent_ref",
    "load_prompts",
    "prompts_from_dict",
    "prompts_to_dict",
    "resolve_agent_ref",
    "save_prompts",
]
