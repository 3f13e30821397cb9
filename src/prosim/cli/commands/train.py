"""``prosim train --config CONFIG [key=value ...]``: closed-loop training with Lightning."""

from __future__ import annotations

import argparse
import json
import logging

log = logging.getLogger(__name__)

_DESCRIPTION = """\
Train ProSim closed-loop (back-propagation through the whole rollout: the Encoder and Generator run
once, the Policy every re-plan; loss = Huber imitation + 50 x collision + 5 x offroad) with Lightning.

CONFIG is a packaged config name (base, stage1, lm_pretrain, stage2, smoke, default_model,
womd_multigpu) or a YAML file that inherits from one with `base:`. Dotted key=value overrides come
last; unknown or misspelt keys are errors. The schedule of the paper (Section 6.1):

  prosim train --config stage1 data.cache=CACHE trainer.out_dir=runs/s1
  prosim train --config lm_pretrain data.cache=CACHE data.labels=LABELS \\
      trainer.init_from=runs/s1/model.safetensors trainer.out_dir=runs/lm
  prosim train --config stage2 data.cache=CACHE data.labels=LABELS \\
      trainer.init_from=runs/lm/model.safetensors trainer.out_dir=runs/s2

LABELS is the output of `prosim label CACHE --out LABELS`. Rerunning a command resumes from
OUT/checkpoints/last.ckpt and continues the schedule at the same step. Multi-GPU:
`--config womd_multigpu trainer.devices=8 trainer.num_nodes=2` (DDP, bf16-mixed). Logs: OUT/csv
(metrics.csv) and OUT/tb (TensorBoard). The exported model is OUT/model.safetensors
(+ model_config.json), loadable with prosim.model.ProSimModel.load.
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "train",
        help="closed-loop training (stage 1, LM pretraining, stage 2) with Lightning",
        description=_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--config", "-c", required=True, metavar="CONFIG", help="packaged config name or YAML path"
    )
    parser.add_argument(
        "overrides",
        nargs="*",
        metavar="key=value",
        help="dotted overrides, e.g. optim.lr=1e-4 trainer.max_steps=200",
    )
    parser.add_argument(
        "--print-config", action="store_true", help="print the resolved config as JSON and exit"
    )
    parser.add_argument(
        "--stop-after",
        type=int,
        default=None,
        metavar="N",
        help="stop at global step N (the schedule still spans trainer.max_steps)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from prosim.train.config import config_dict, load_train_config

    config = load_train_config(args.config, args.overrides)
    if args.print_config:
        print(json.dumps(config_dict(config), indent=2))
        return 0
    logging.getLogger("prosim").setLevel(logging.INFO)
    from prosim.train.run import train

    result = train(config, max_steps=args.stop_after)
    print(
        json.dumps(
            {
                "out_dir": str(result.out_dir),
                "model": str(result.model_path),
                "global_step": result.global_step,
                "wall_s": round(result.wall_s, 1),
                "resumed_from": None if result.resumed_from is None else str(result.resumed_from),
            }
        )
    )
    return 0
