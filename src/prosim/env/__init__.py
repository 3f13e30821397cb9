"""Gymnasium environments: :class:`ProsimAVEnv` puts your AV policy in the SDC among prosim agents.

``gymnasium.make("prosim/AV-v0", scenes="embedded#13")`` works too. See :mod:`prosim.env.av_env`
for the observation, action, reward and ``info``.
"""

import gymnasium as _gym

from prosim.env.av_env import AGENT_FEATURES, EGO_FEATURES, ActionMode, EnvConfig, ProsimAVEnv, make_env

if "prosim/AV-v0" not in _gym.registry:
    _gym.register(id="prosim/AV-v0", entry_point="prosim.env.av_env:ProsimAVEnv", max_episode_steps=80)

__all__ = ["AGENT_FEATURES", "EGO_FEATURES", "ActionMode", "EnvConfig", "ProsimAVEnv", "make_env"]
