"""Closed-loop training of ProSim (paper Section 4.4, 6.1, Appendix A.3).

* :mod:`prosim.train.losses`: imitation (Huber), collision (box signed distance via the Minkowski
  difference), offroad (box corners vs road edges) losses.
* :mod:`prosim.train.config`: :class:`TrainConfig` (frozen dataclasses from the packaged YAML configs).
* :mod:`prosim.train.data`: the dataset / DataModule over a native cache plus ``prosim label`` files.
* :mod:`prosim.train.module`: the LightningModule (BPTT through the full rollout, the staged schedule).
* :mod:`prosim.train.run`: the ``prosim train`` driver (Trainer, DDP, checkpoints, logs, export).

Evaluate a trained model with ``prosim eval --model OUT/model.safetensors`` (:mod:`prosim.eval.runner`).

Lightning is imported only when the module / DataModule / driver is used.
"""

from prosim.train.config import Stage, TrainConfig, load_train_config
from prosim.train.losses import (
    LossWeights,
    box_signed_distance,
    collision_loss,
    imitation_loss,
    offroad_loss,
    total_loss,
)

__all__ = [
    "Stage",
    "TrainConfig",
    "load_train_config",
    "LossWeights",
    "box_signed_distance",
    "collision_loss",
    "imitation_loss",
    "offroad_loss",
    "total_loss",
]
