"""Settings of one ``prosim eval`` run: :class:`EvalConfig`, the prompt-condition sets and ``--prompts`` parsing.

The lowest layer of the evaluation pipeline (:mod:`prosim.eval.runner`): it imports only the metric modules.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from itertools import combinations
from typing import Any

from prosim.config import check_ints
from prosim.errors import ConfigError
from prosim.eval.controllability import TABLE1, TABLE_A1, PromptType, condition_key
from prosim.eval.realism import Challenge

#: the prompt types of the paper's tables, in column order
TYPE_ORDER = (PromptType.GOAL, PromptType.SKETCH, PromptType.ACTION, PromptType.TEXT)


class ConditionSet(str, Enum):
    """Which prompt conditions the controllability evaluation rolls out at the main ratio.

    ALL: all 15 non-empty subsets of {goal, sketch, action, text} (covers Table 1 and Table A1).
    PAPER: only the 12 conditions of Table 1 and Table A1.
    TABLE1: only the 6 conditions of Table 1 (fastest).
    """

    ALL = "all"
    PAPER = "paper"
    TABLE1 = "table1"

    def conditions(self) -> list[str]:
        if self is ConditionSet.ALL:
            keys = [condition_key(c) for n in range(1, 5) for c in combinations(TYPE_ORDER, n)]
        elif self is ConditionSet.PAPER:
            keys = [condition_key(c.condition) for c in TABLE1 + TABLE_A1]
        else:
            keys = [condition_key(c.condition) for c in TABLE1]
        return list(dict.fromkeys(keys))


#: conditions of the prompt-quantity ablation at the non-main ratios (the paper's figure: each type alone,
#: all without text, all types)
QUANTITY_CONDITIONS: tuple[str, ...] = tuple(condition_key(c.condition) for c in TABLE1)


@dataclass(frozen=True)
class EvalConfig:
    """Settings of one evaluation run.

    Attributes:
        rollouts: ``M``, unconditional rollouts per scene for realism (WOSAC: 32).
        control_rollouts: rollouts per scene and condition for controllability (ADE pools them).
        prompt_ratios: prompt sampling ratios in (0, 1]; the tables use :attr:`main_ratio`, every ratio
            enters the prompt-quantity ablation (paper: 0.25, 0.5, 0.75, 1.0).
        conditions: the prompt conditions rolled out at the main ratio (:class:`ConditionSet`).
        batch_size: scenes per ``Simulator.rollout`` call (each with its ``M`` rollouts).
        seed: base seed of labels, prompt sampling and rollouts.
        realism / controllability: which parts to run.
        challenge: WOSAC config of the realism metric (2024 = the paper's Table 2).
        device: torch device of the rollouts (``"cpu"``, ``"cuda"``).
        progress: show a tqdm bar on stderr.
        max_agents: agent slots of the collate config; caps only the log-context agents (every agent valid
            at the current step is simulated, however many).
        max_sim_agents: memory guard, the most agents to simulate one scene may have (None = no limit);
            ``prosim eval`` skips a scene over it (one logged line, counted in the notes).
        workers: processes that score realism in parallel with the rollouts (0 = in this process);
            results do not depend on it.
        control_temperature: sampling temperature of the controllability rollouts (ADE, % Gain, prompt
            following): 0 = each policy's most likely rollout, deterministic (the default); None = the
            policy's own default temperature. Realism always samples at the policy's default.
        interactions: also roll out the ``interaction`` condition (the labelled interaction prompts alone,
            beyond the paper's tables) and score the interaction prompts of the unconditional rollout, so
            its ADE, % Gain and prompt-following pass rate compare with the unconditional ones.
        collision_guard: turn each policy's collision guard on or off for every rollout (None = each
            policy's own setting; see ``SimConfig.collision_guard``).
        road_guard: likewise for each policy's road guard (``SimConfig.road_guard``).
        forward_only: likewise for keeping each policy's vehicles from reversing (``SimConfig.forward_only``).
    """

    rollouts: int = 32
    control_rollouts: int = 1
    prompt_ratios: tuple[float, ...] = (0.5,)
    conditions: ConditionSet = ConditionSet.ALL
    batch_size: int = 4
    seed: int = 0
    realism: bool = True
    controllability: bool = True
    challenge: Challenge = Challenge.WOSAC_2024
    device: str = "cpu"
    progress: bool = True
    max_agents: int = 128
    max_sim_agents: int | None = None
    workers: int = 0
    control_temperature: float | None = 0.0
    interactions: bool = False
    collision_guard: bool | None = None
    road_guard: bool | None = None
    forward_only: bool | None = None

    def __post_init__(self) -> None:
        check_ints(self, ("rollouts", "control_rollouts", "batch_size", "max_agents"))
        check_ints(self, ("workers",), minimum=0)
        if self.max_sim_agents is not None:
            check_ints(self, ("max_sim_agents",))
        if not self.prompt_ratios:
            raise ConfigError("at least one prompt ratio is needed", field="EvalConfig.prompt_ratios")
        for r in self.prompt_ratios:
            if not (isinstance(r, (int, float)) and 0.0 < float(r) <= 1.0):
                raise ConfigError(f"prompt ratio {r!r} is outside (0, 1]", field="EvalConfig.prompt_ratios")
        object.__setattr__(self, "prompt_ratios", tuple(sorted({float(r) for r in self.prompt_ratios})))
        object.__setattr__(self, "conditions", ConditionSet(self.conditions))
        object.__setattr__(self, "challenge", Challenge(self.challenge))

    @property
    def main_ratio(self) -> float:
        """The ratio of Table 1 / Table A1: 0.5 when asked for, else the first (smallest) ratio."""
        return 0.5 if 0.5 in self.prompt_ratios else self.prompt_ratios[0]


def config_dict(config: EvalConfig) -> dict[str, Any]:
    d = dataclasses.asdict(config)
    d["conditions"] = config.conditions.value
    d["challenge"] = config.challenge.value
    d["prompt_ratios"] = list(config.prompt_ratios)
    d["main_ratio"] = config.main_ratio
    d.pop("progress", None)
    return d


def parse_ratios(text: str | Sequence[str]) -> tuple[float, ...]:
    """``"25,50,75,100"`` (percent) or fractions ``"0.5"`` -> ratios in (0, 1]. Raises :class:`ConfigError`."""
    parts = [text] if isinstance(text, str) else list(text)
    out = []
    for part in parts:
        for tok in str(part).replace("%", "").split(","):
            tok = tok.strip()
            if not tok:
                continue
            try:
                v = float(tok)
            except ValueError:
                raise ConfigError(
                    f"prompt ratio {tok!r} is not a number; expected percentages like 25,50,75,100",
                    field="--prompts",
                ) from None
            r = v / 100.0 if v > 1.0 else v
            if not 0.0 < r <= 1.0:
                raise ConfigError(f"prompt ratio {tok!r} is outside (0, 100] %", field="--prompts")
            out.append(r)
    if not out:
        raise ConfigError("no prompt ratio given", field="--prompts")
    return tuple(out)
