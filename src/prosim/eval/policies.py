"""Policy lookup of ``prosim eval --model``: baselines by name, the shipped checkpoint, checkpoint files."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

from prosim.errors import ConfigError


class Baseline(str, Enum):
    """Non-learned policies selectable by name (``--model``)."""

    LOG_REPLAY = "log-replay"
    CONST_VELOCITY = "const-velocity"
    IDM = "idm"



@dataclass
class PolicySpec:
    """A policy to evaluate.

    Attributes:
        name: report name (``log-replay``, ``const-velocity``, ``idm`` or the checkpoint's stem, with its
            directory prepended for generic stems such as ``model``).
        policy: the :class:`prosim.sim.RolloutPolicy`.
        uses_prompts: False for baselines (they ignore prompts; their % Gain is ~0 by construction).
        supports_text: False when text prompts cannot be given (a model without a text module); text
            conditions are then reported as not evaluated.
        source: what ``--model`` said (a name or a checkpoint path).
    """

    name: str
    policy: Any
    uses_prompts: bool
    supports_text: bool
    source: str


#: checkpoint file stems too generic to name a model in the tables (the parent directory is prepended)
_GENERIC_STEMS = frozenset({"model", "checkpoint", "last", "best", "final", "weights"})


def default_checkpoint() -> Path | None:
    """The shipped checkpoint, as ``prosim.api.default_checkpoint`` finds it (``$PROSIM_MODEL``, then
    ``prosim/assets/models/default.safetensors``, then the first ``*.safetensors`` there), or None."""
    from prosim.api import default_checkpoint as find

    return find()


def resolve_policy(spec: str, device: str = "cpu") -> PolicySpec:
    """A :class:`PolicySpec` from a baseline name, ``prosim`` / ``default`` (the shipped checkpoint) or a path.

    Raises :class:`ConfigError` (unknown name, no shipped checkpoint) or :class:`FormatError` (a file that
    is not a ProSim checkpoint).
    """
    from prosim.sim import IDM, ConstantVelocity, LogReplay

    text = str(spec).strip()
    low = text.lower().replace("_", "-")
    aliases = {"log": Baseline.LOG_REPLAY, "logreplay": Baseline.LOG_REPLAY, "constvel": Baseline.CONST_VELOCITY,
               "const-vel": Baseline.CONST_VELOCITY, "constant-velocity": Baseline.CONST_VELOCITY}
    base = aliases.get(low)
    if base is None and low in {b.value for b in Baseline}:
        base = Baseline(low)
    if base is not None:
        policy = {Baseline.LOG_REPLAY: LogReplay, Baseline.CONST_VELOCITY: ConstantVelocity,
                  Baseline.IDM: IDM}[base]()
        return PolicySpec(base.value, policy, uses_prompts=False, supports_text=True, source=text)
    path = Path(text)
    if low in ("prosim", "default"):
        found = default_checkpoint()
        if found is None:
            raise ConfigError("no shipped checkpoint in prosim/assets/models/ (and $PROSIM_MODEL is unset); pass "
                              "a checkpoint path or a "
                              f"baseline ({', '.join(b.value for b in Baseline)})", field="--model")
        path = found
    elif not path.exists():
        raise ConfigError(f"{text!r} is neither a baseline ({', '.join(b.value for b in Baseline)}), 'prosim' "
                          "(the shipped checkpoint) nor an existing checkpoint file", field="--model")
    from prosim.model import ProSimModel

    model = ProSimModel.load(path, map_location=device)
    model.eval()
    has_text = getattr(model.generator, "text", None) is not None
    name = path.stem
    if name.lower() in _GENERIC_STEMS and path.resolve().parent.name:
        name = f"{path.resolve().parent.name}-{name}"  # runs/s1/model.safetensors -> "s1-model"
    return PolicySpec(name, model, uses_prompts=True, supports_text=has_text, source=str(path))
