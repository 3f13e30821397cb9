"""The closed-loop rollout engine: :class:`Simulator`, controllers, baselines and kinematics.

* :class:`Simulator` ``(policy, config=SimConfig())`` with ``rollout(scenes, prompts, num_rollouts,
  seed, controllers, external) -> Rollout``, step-wise ``reset(...) -> SimState`` /
  ``step(state, external=...)``, and differentiable ``simulate(batch, ...)``.
* :class:`RolloutPolicy`: ``prepare(batch, num_rollouts, generator) -> ctx`` and
  ``plan(ctx, state) -> [B*M, A, k, 3]``; implemented by ``prosim.model.ProSimModel`` and by the
  baselines :class:`LogReplay`, :class:`ConstantVelocity` and :class:`IDM`.
* :class:`Rollout`: numpy results, ``save(path.npz)`` / ``Rollout.load(path)``.
* :mod:`prosim.sim.kinematics`: the kinematic bicycle model.
"""

from prosim.sim.baselines import ConstantVelocity, LogReplay
from prosim.sim.config import Controller, LogGap, SimConfig
from prosim.sim.idm import IDM, IDMConfig, RouteChoice
from prosim.sim.rollout import FORMAT_VERSION, Rollout
from prosim.sim.simulator import RolloutPolicy, Simulator, text_interpretation_of
from prosim.sim.state import SimState

__all__ = [
    "FORMAT_VERSION",
    "IDM",
    "ConstantVelocity",
    "Controller",
    "IDMConfig",
    "LogGap",
    "LogReplay",
    "Rollout",
    "RolloutPolicy",
    "RouteChoice",
    "SimConfig",
    "SimState",
    "Simulator",
    "text_interpretation_of",
]
