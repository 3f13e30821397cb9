"""Policy lookup of ``prosim eval --model``, through the one registry (:mod:`prosim.policies`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from prosim.policies import Baseline, load_policy
from prosim.policies import default_checkpoint as _default_checkpoint


@dataclass
class PolicySpec:
    """A policy to evaluate.

    Attributes:
        name: report name (:attr:`prosim.policies.PolicyInfo.name`: ``log-replay``, ``const-velocity``,
            ``idm``, ``prosim`` for the shipped checkpoint, ``untrained``, or the checkpoint's stem with its
            directory prepended for generic stems such as ``model``).
        policy: the :class:`prosim.sim.RolloutPolicy`.
        uses_prompts: False for baselines (they ignore prompts; their % Gain is ~0 by construction).
        supports_text: whether the policy reads text prompts (False for baselines and for a model without a
            text module; for the latter, text conditions are reported as not evaluated).
        source: what ``--model`` said for a baseline or ``untrained``, else the checkpoint file.
    """

    name: str
    policy: Any
    uses_prompts: bool
    supports_text: bool
    source: str


def default_checkpoint() -> Path | None:
    """The shipped checkpoint (:func:`prosim.policies.default_checkpoint`), or None."""
    return _default_checkpoint()


def resolve_policy(spec: str, device: str = "cpu", seed: int = 0) -> PolicySpec:
    """A :class:`PolicySpec` for any name or path the registry accepts (:func:`prosim.policies.load_policy`).

    Raises :class:`ConfigError` (unknown name, no shipped checkpoint) or :class:`FormatError` (a file that
    is not a ProSim checkpoint).
    """
    policy, info = load_policy(spec, device=device, seed=seed, field="--model")
    source = info.spec if info.path is None else str(info.path)
    return PolicySpec(
        info.name, policy, uses_prompts=info.follows_prompts, supports_text=info.supports_text, source=source
    )


__all__ = ["Baseline", "PolicySpec", "default_checkpoint", "resolve_policy"]
