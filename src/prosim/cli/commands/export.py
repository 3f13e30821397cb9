"""``prosim export``: a rollout as a scenario for other simulators (ScenarioNet / MetaDrive, WOMD Scenario)."""

from __future__ import annotations

import argparse
import json
from enum import Enum
from pathlib import Path

from prosim.errors import ConfigError, ProsimError


class ExportFormat(str, Enum):
    """``scenarionet``: a ScenarioNet ScenarioDescription pickle (MetaDrive replays it); ``womd``: a WOMD
    ``Scenario`` proto in a one-record TFRecord."""

    SCENARIONET = "scenarionet"
    WOMD = "womd"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "export",
        help="write a rollout as a ScenarioNet/MetaDrive scenario or a WOMD Scenario proto",
        description=(
            "Write rollout M of a `prosim simulate` .npz as a scenario other simulators replay: the log's history\n"
            "up to the current step, then the simulated states of every simulated agent. --format scenarionet\n"
            "writes a ScenarioNet ScenarioDescription pickle (a .pkl file, or a dataset directory with\n"
            "dataset_summary.pkl / dataset_mapping.pkl) with the prompts, policy and seed in metadata['prosim'];\n"
            "--format womd writes a waymo.open_dataset.Scenario TFRecord (the prompts beside it as .prompts.json)."
        ),
        epilog=(
            "examples:\n"
            "  prosim simulate --scene womd.tfrecord#637f20cafde22ff8 --prompts p.json --model prosim --out r.npz\n"
            "  prosim export r.npz --scene womd.tfrecord#637f20cafde22ff8 --prompts p.json --format scenarionet "
            "--out sn/\n"
            "  prosim export r.npz --scene womd.tfrecord --format womd --out r.tfrecord"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "rollout", type=Path, metavar="ROLLOUT", help="a prosim.rollout .npz (prosim simulate --out)"
    )
    parser.add_argument(
        "--scene",
        required=True,
        help="the rolled-out scene: PATH[#scenario_id|#index] in any format prosim reads",
    )
    parser.add_argument("--format", "-f", required=True, choices=[f.value for f in ExportFormat])
    parser.add_argument(
        "--out",
        "-o",
        type=Path,
        required=True,
        help="scenarionet: a .pkl file or a dataset directory; womd: a .tfrecord file",
    )
    parser.add_argument(
        "--rollout-index", "-m", type=int, default=0, metavar="M", help="which rollout (default 0)"
    )
    parser.add_argument(
        "--prompts",
        type=Path,
        default=None,
        help="the prompts the rollout was made with (.json/.yaml), recorded in the metadata",
    )
    parser.add_argument("--policy", default=None, help="the policy name recorded in the metadata")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import prosim.api as ps
    from prosim.io.export import to_scenarionet, write_scenarionet, write_womd
    from prosim.prompts import load_prompts
    from prosim.prompts.io import prompts_to_dict
    from prosim.sim import Rollout
    from prosim.sim.as_scene import rollout_scene

    fmt = ExportFormat(args.format)
    if fmt is ExportFormat.WOMD and args.out.suffix.lower() not in (".tfrecord", ".tfrec"):
        raise ConfigError(f"--out must end in .tfrecord for --format womd, got {args.out}", field="--out")
    ro = Rollout.load(args.rollout)
    scene = ps.load_scene(args.scene)
    ids = [str(s) for s in ro.scenario_ids]
    b = 0
    if scene.scenario_id and scene.scenario_id in ids:
        b = ids.index(scene.scenario_id)
    elif any(ids):
        raise ProsimError(
            f"the rollout is of scenario(s) {[i for i in ids if i][:3]}, not {scene.scenario_id!r} "
            f"from {args.scene}",
            path=args.rollout,
            field="scenario_ids",
        )
    out_scene = rollout_scene(ro, b, args.rollout_index, scene, where=str(args.rollout))
    extra: dict[str, object] = {
        "rollout_file": str(args.rollout),
        "rollout_index": args.rollout_index,
        "seed": int(ro.seed),
        "policy": args.policy,
        "simulated_agents": [str(a) for a, s in zip(ro.agent_ids[b], ro.simulated[b]) if s],
        "simulated_from_step": scene.current_index + 1,
    }
    prompts = None
    if args.prompts is not None:
        prompts = load_prompts(args.prompts)
        try:
            prompts.validate_for(scene, horizon=ro.num_steps * scene.dt)
        except ProsimError as err:
            raise err.with_context(path=args.prompts) from None
        extra["prompts"] = prompts_to_dict(prompts)
    if fmt is ExportFormat.SCENARIONET:
        path = write_scenarionet(to_scenarionet(out_scene, extra), args.out)
    else:
        path = write_womd(out_scene, args.out)
        if prompts is not None or args.policy:
            from prosim.utils.atomic import atomic_write_text

            side = args.out.with_suffix(".prompts.json")
            atomic_write_text(side, json.dumps(extra, indent=2, sort_keys=True) + "\n")
            print(f"metadata:  {side}")
    print(
        f"{fmt.value}: {path} (scenario {out_scene.scenario_id}, {out_scene.num_agents} agents x "
        f"{out_scene.num_steps} steps, rollout {args.rollout_index} from step {scene.current_index + 1})"
    )
    return 0
