"""The scale-out options of ``prosim eval`` and ``prosim submit`` (``--devices``, ``--num-nodes``, ``--accelerator``).

One way for both commands: :func:`add_arguments` registers the options, :func:`launch` checks them and, when more
than one process is asked for, starts (or joins) the Lightning Fabric ranks
(:func:`prosim.eval.submit.launch_distributed`: the conventions of training, SLURM / ``MASTER_ADDR``).
"""

from __future__ import annotations

import argparse
import os
from typing import TYPE_CHECKING

from prosim.errors import ConfigError

if TYPE_CHECKING:
    from prosim.eval.distributed import Shard


def add_arguments(group: argparse._ActionsContainer) -> None:
    """``--devices``, ``--num-nodes`` and ``--accelerator``."""
    group.add_argument(
        "--devices", default="1", metavar="N", help="Lightning processes per node (DDP ranks; default 1)"
    )
    group.add_argument(
        "--num-nodes", type=int, default=1, metavar="N", help="nodes (SLURM / MASTER_ADDR; default 1)"
    )
    group.add_argument(
        "--accelerator",
        default="cpu",
        choices=["cpu", "gpu", "cuda", "auto"],
        help="accelerator of the ranks when --devices/--num-nodes > 1 (default cpu, gloo)",
    )


def parse_devices(text: str) -> int | str:
    """``"8"`` -> 8, ``"auto"`` -> ``"auto"``; anything else raises :class:`ConfigError` naming ``--devices``."""
    value = str(text).strip()
    if value == "auto":
        return value
    if value.isdigit() and int(value) >= 1:
        return int(value)
    raise ConfigError(
        f"--devices {text!r} must be a positive number of processes per node (or auto)", field="--devices"
    )


def _cluster_environment() -> bool:
    """Whether this process was started by a launcher that tells every node its rank (SLURM, torchrun, LSF,
    or MASTER_ADDR with NODE_RANK)."""
    from lightning.fabric.plugins.environments import (
        LSFEnvironment,
        SLURMEnvironment,
        TorchElasticEnvironment,
    )

    if "MASTER_ADDR" in os.environ and "NODE_RANK" in os.environ:
        return True
    return any(env.detect() for env in (SLURMEnvironment, TorchElasticEnvironment, LSFEnvironment))


def is_distributed(args: argparse.Namespace) -> bool:
    """More than one process: ``--devices`` or ``--num-nodes`` above 1, or a launcher's ``WORLD_SIZE``."""
    devices = parse_devices(args.devices)
    if args.num_nodes < 1:
        raise ConfigError(f"--num-nodes {args.num_nodes} must be at least 1", field="--num-nodes")
    return devices != 1 or args.num_nodes > 1 or int(os.environ.get("WORLD_SIZE", "1")) > 1


def launch(args: argparse.Namespace) -> tuple[Shard, str]:
    """This process's :class:`Shard` and torch device (``--device``, else the rank's own, else cpu).

    One process: ``Shard()`` and no process group. Several: the Fabric ranks are launched first (the rank-0
    process re-runs the command line once per further local rank)."""
    from prosim.eval.distributed import Shard

    if not is_distributed(args):
        return Shard(), args.device or "cpu"
    if args.num_nodes > 1 and not _cluster_environment():
        raise ConfigError(
            f"--num-nodes {args.num_nodes} needs a cluster launcher that gives every node its rank: run under "
            "SLURM (srun, one task per device) or torchrun, or set MASTER_ADDR, MASTER_PORT and NODE_RANK on "
            "every node",
            field="--num-nodes",
        )
    from prosim.eval.submit import launch_distributed

    fabric = launch_distributed(args.accelerator, parse_devices(args.devices), args.num_nodes)
    return Shard(fabric.global_rank, fabric.world_size, fabric.barrier), args.device or str(fabric.device)


__all__ = ["add_arguments", "is_distributed", "launch", "parse_devices"]
