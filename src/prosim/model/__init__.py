"""The ProSim model (paper Section 4): scene Encoder, policy-token Generator, Policy.

Main entry points: :class:`ModelConfig`, :class:`ProSimModel` (``encode``, ``generate``, ``prepare``,
``plan``, ``policy_step``, ``rollout``, ``save``/``load``) and :class:`PolicyState`.
"""

from prosim.model.config import HeadKind, ModelConfig, PromptAggregation
from prosim.model.encoder import SceneTokens
from prosim.model.policy import PolicyOutput, PolicyState
from prosim.model.prosim import ModelRollout, ProSimModel, RolloutContext

__all__ = [
    "HeadKind",
    "ModelConfig",
    "ModelRollout",
    "PolicyOutput",
    "PolicyState",
    "PromptAggregation",
    "ProSimModel",
    "RolloutContext",
    "SceneTokens",
]
