"""``prosim submit``: a Waymo Sim Agents Challenge submission (sharded binprotos + the .tar.gz to upload)."""

from __future__ import annotations

import argparse
import logging
import time

from prosim.cli import scale_out
from prosim.errors import ConfigError

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "submit",
        help="write a WOSAC (Sim Agents Challenge) submission: 32 rollouts per scenario, sharded, packed",
        description=(
            "Roll out a model or baseline over a WOMD source with the Sim Agents Challenge's rules (32 joint\n"
            "rollouts, 80 steps at 10 Hz, every object valid at the current step, global frame, z from the log)\n"
            "and write SimAgentsChallengeSubmission shards plus submission.tar.gz into --out. Resumable: run\n"
            "the same command again and complete shards are kept. Score it with `prosim eval --submission OUT`."
        ),
        epilog=(
            "examples:\n"
            "  prosim submit --model prosim --data womd/testing/ --out sub/ --account-name me@lab.org \\\n"
            "      --method-name prosim-v1 --authors 'A. Author,B. Author' --affiliation Lab\n"
            "  prosim submit --model const-velocity --data womd.tfrecord --out sub/ --account-name me@lab.org \\\n"
            "      --method-name cv --workers 2\n"
            "  prosim submit ... --devices 8 --num-nodes 2 --accelerator gpu   (Lightning DDP, one rank per device)"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--model",
        "-m",
        default="prosim",
        metavar="CKPT|NAME",
        help="a checkpoint (.safetensors), 'prosim' (the shipped checkpoint), log-replay, "
        "const-velocity or idm (default prosim)",
    )
    parser.add_argument(
        "--data",
        "-d",
        nargs="+",
        required=True,
        metavar="DATASET",
        help="WOMD TFRecord shards, a native cache of them, or a directory of them",
    )
    parser.add_argument(
        "--format", "-f", default=None, metavar="F", help="force this reader (default: detect)"
    )
    parser.add_argument(
        "--out", "-o", required=True, metavar="DIR", help="output directory (shards, .tar.gz)"
    )
    parser.add_argument("--max-scenes", type=int, default=None, metavar="N", help="only the first N scenes")
    meta = parser.add_argument_group("submission header (SimAgentsChallengeSubmission)")
    meta.add_argument(
        "--account-name",
        required=True,
        metavar="EMAIL",
        help="the e-mail address registered at waymo.com/open",
    )
    meta.add_argument("--method-name", required=True, metavar="NAME", help="unique method name (leaderboard)")
    meta.add_argument("--authors", default="", metavar="A,B", help="comma-separated author names")
    meta.add_argument("--affiliation", default="", help="the authors' affiliation")
    meta.add_argument("--description", default="", help="a brief description of the method")
    meta.add_argument("--method-link", default="", metavar="URL", help="link to the paper or code")
    meta.add_argument("--uses-lidar-data", action="store_true", help="the method uses the lidar data")
    meta.add_argument("--uses-camera-data", action="store_true", help="the method uses the camera data")
    meta.add_argument(
        "--uses-public-model-pretraining",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the method uses public pre-trained LLM/VLMs (default: true when the model has a text module)",
    )
    meta.add_argument(
        "--public-model-names",
        default=None,
        metavar="A,B",
        help="those models (default: the text module's LM)",
    )
    meta.add_argument(
        "--num-model-parameters",
        default=None,
        metavar="N",
        help="parameter count with suffix K/M/B/T, e.g. 7M (default: counted from the model)",
    )
    run = parser.add_argument_group("run")
    run.add_argument(
        "--rollouts",
        "-M",
        type=int,
        default=32,
        metavar="M",
        help="rollouts per scenario (default 32, the challenge's; other values for tests only)",
    )
    run.add_argument("--batch-size", "-b", type=int, default=4, metavar="B", help="scenes per Simulator call")
    run.add_argument(
        "--scenes-per-shard",
        type=int,
        default=64,
        metavar="S",
        help="scenarios per shard file, a multiple of --batch-size (default 64)",
    )
    run.add_argument("--seed", type=int, default=0, help="rollout seed (default 0)")
    run.add_argument(
        "--device", default=None, help="torch device (default cpu; under --devices: each rank's)"
    )
    run.add_argument(
        "--workers",
        "-j",
        type=int,
        default=0,
        metavar="N",
        help="processes writing shards in parallel (default 0: this process)",
    )
    scale_out.add_arguments(run)
    run.add_argument("--no-pack", action="store_true", help="do not write submission.tar.gz")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run_command)


def _split(text: str | None) -> tuple[str, ...]:
    return tuple(p.strip() for p in (text or "").split(",") if p.strip())


def run_command(args: argparse.Namespace) -> int:
    from prosim.eval.policies import resolve_policy
    from prosim.eval.submit import SubmissionMetadata, SubmitConfig, policy_facts, submit

    if args.rollouts != 32:
        log.warning("--rollouts %d: the challenge requires exactly 32 rollouts per scenario", args.rollouts)
    if scale_out.is_distributed(args) and args.workers:
        raise ConfigError(
            "--workers and --devices/--num-nodes > 1 do not combine; use one", field="--workers"
        )
    shard, device = scale_out.launch(args)
    rank, world, barrier = shard.rank, shard.world_size, shard.barrier
    config = SubmitConfig(
        rollouts=args.rollouts,
        batch_size=args.batch_size,
        scenes_per_shard=args.scenes_per_shard,
        seed=args.seed,
        device=device,
        workers=args.workers,
        progress=not args.no_progress,
        pack=not args.no_pack,
    )
    t0 = time.perf_counter()
    spec = resolve_policy(args.model, device)  # fail fast on a bad --model
    facts = policy_facts(spec.policy)
    pretrain = (
        facts["uses_public_model_pretraining"]
        if args.uses_public_model_pretraining is None
        else args.uses_public_model_pretraining
    )
    names = (
        facts["public_model_names"] if args.public_model_names is None else _split(args.public_model_names)
    )
    metadata = SubmissionMetadata(
        account_name=args.account_name,
        method_name=args.method_name,
        authors=_split(args.authors),
        affiliation=args.affiliation,
        description=args.description,
        method_link=args.method_link,
        uses_lidar_data=args.uses_lidar_data,
        uses_camera_data=args.uses_camera_data,
        uses_public_model_pretraining=bool(pretrain),
        public_model_names=names if pretrain else (),
        num_model_parameters=args.num_model_parameters or facts["num_model_parameters"],
    )
    res = submit(
        args.model,
        args.data,
        args.out,
        metadata,
        config,
        data_format=args.format,
        max_scenes=args.max_scenes,
        rank=rank,
        world_size=world,
        barrier=barrier,
        policy=spec.policy,
    )
    if rank == 0:
        here = "" if world == 1 else f" by rank 0 of {world}"
        print(
            f"submission: {res.out_dir} ({res.num_scenes} scenarios x {config.rollouts} rollouts in "
            f"{len(res.shards)} shards: {len(res.written)} written, {len(res.kept)} kept{here}; policy {spec.name}, "
            f"{metadata.num_model_parameters} parameters)"
        )
        if res.archive is not None:
            print(f"upload:     {res.archive} ({res.archive.stat().st_size / 1e6:.1f} MB)")
    log.info("submit took %.1f s", time.perf_counter() - t0)
    return 0
