"""WOSAC challenge submissions: roll a policy out over a WOMD source and write the sharded upload.

:func:`submit` (``prosim submit``) applies the Sim Agents Challenge's rules
(``waymo_open_dataset/protos/sim_agents_submission.proto``):

* ``M`` = 32 joint rollouts per scenario (:data:`prosim.eval.realism.N_ROLLOUTS`), each exactly 80 future
  steps (8 s at 10 Hz) after the current step;
* every object valid at the current step is simulated (:func:`prosim.eval.realism.sim_agent_indices`), in
  closed loop, jointly;
* ``center_x/y/z`` in the dataset's **global (source) frame**: prosim's scene frame is recentred, so the
  scene's ``frame.origin`` is added back; ``z`` is the logged box-centre height (the simulator holds each
  simulated agent at its height of the current step, log-replayed agents follow the log); heading in rad.

Output directory layout (``OUT``)::

    submission.binproto-00000-of-00012   one SimAgentsChallengeSubmission per shard, header in each
    ...
    submission.tar.gz                    the shards packed for upload (deterministic bytes)
    .prosim-submit.json                  the run's settings, checked when the run is resumed

Shard ``s`` holds the scenes ``[s * S, (s + 1) * S)`` of the source (``S`` = ``scenes_per_shard``), rolled
out in chunks of ``batch_size`` scenes; chunk ``g`` (counted over the whole source) uses the torch seed
``seed + g``, exactly like the realism chunks of :func:`prosim.eval.runner.evaluate`
(:mod:`prosim.eval.realism_pass`), so the bytes of a
shard depend only on the settings, never on ``--workers``, the number of ranks, or which shards were
written before a restart (resumable per shard: a complete shard is kept). Every file is written to a
temporary sibling and renamed (:mod:`prosim.utils.atomic`), so an interrupted run leaves only complete
shards.

A rollout that breaks a rule (a non-finite value, an object valid at the current step that is not
simulated, a wrong number of steps or rollouts, an object id that is not an int32) raises
:class:`SubmissionRuleError` naming the scenario and the object; nothing is written for its shard.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import re
import tarfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from prosim.errors import ConfigError, FormatError
from prosim.eval.realism import N_FUTURE_STEPS, N_ROLLOUTS, RolloutMismatchError, sim_agent_indices
from prosim.eval.wosac_io import ARCHIVE_NAME, SHARD_FORMAT, SHARD_RE, shard_name
from prosim.scene import Scene
from prosim.utils.atomic import atomic_write, atomic_write_bytes, atomic_write_text

log = logging.getLogger(__name__)

#: the run's settings (JSON), compared on resume
MANIFEST_NAME = ".prosim-submit.json"
MANIFEST_FORMAT = "prosim.submit"
MANIFEST_VERSION = 1

_INT32 = (-(2**31), 2**31 - 1)
_NUM_PARAMS_RE = re.compile(r"^\d+[KMBT]?$")


class SubmissionRuleError(RolloutMismatchError):
    """A rollout that breaks a challenge rule (NaN, missing object, wrong step or rollout count)."""


@dataclass(frozen=True)
class SubmissionMetadata:
    """The header of every shard (``SimAgentsChallengeSubmission`` fields 2-14).

    Attributes:
        account_name: the e-mail address registered at waymo.com/open (required).
        method_name: ``unique_method_name``, short and unique per account (required).
        authors: author names.
        affiliation: the authors' affiliation.
        description: a brief description of the method.
        method_link: a link to the paper or code.
        uses_lidar_data: the method uses the motion dataset's lidar (required by the current challenge).
        uses_camera_data: the method uses the motion dataset's camera data (required).
        uses_public_model_pretraining: the method uses a publicly available pre-trained LLM/VLM (required).
        public_model_names: names and configurations of those public models.
        num_model_parameters: an integer with an optional multiplier suffix K, M, B or T, e.g. ``"7M"``
            (required; :func:`format_num_parameters`).
        acknowledge_closed_loop: ``acknowledge_complies_with_closed_loop_requirement``: the rollouts are
            closed loop at 10 Hz (prosim's simulator always is).
    """

    account_name: str
    method_name: str
    authors: tuple[str, ...] = ()
    affiliation: str = ""
    description: str = ""
    method_link: str = ""
    uses_lidar_data: bool = False
    uses_camera_data: bool = False
    uses_public_model_pretraining: bool = False
    public_model_names: tuple[str, ...] = ()
    num_model_parameters: str = ""
    acknowledge_closed_loop: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "authors", tuple(str(a) for a in self.authors))
        object.__setattr__(self, "public_model_names", tuple(str(a) for a in self.public_model_names))

    def check(self) -> None:
        """Raise :class:`ConfigError` (naming the CLI option) for a header the challenge would reject."""
        if not self.account_name.strip() or "@" not in self.account_name:
            raise ConfigError(
                f"account name {self.account_name!r} must be the e-mail address registered at waymo.com/open",
                field="--account-name",
            )
        if not self.method_name.strip():
            raise ConfigError("a unique method name is required", field="--method-name")
        if not _NUM_PARAMS_RE.match(self.num_model_parameters):
            raise ConfigError(
                f"number of model parameters {self.num_model_parameters!r} must be an integer with "
                "an optional suffix K, M, B or T, e.g. 7M",
                field="--num-model-parameters",
            )
        if not self.acknowledge_closed_loop:
            raise ConfigError(
                "the challenge only accepts closed-loop 10 Hz simulations; the submission must "
                "acknowledge it",
                field="--acknowledge-closed-loop",
            )

    def fill(self, msg: Any) -> None:
        """Set the header fields of a ``SimAgentsChallengeSubmission`` message."""
        msg.submission_type = 1  # SIM_AGENTS_SUBMISSION
        msg.account_name = self.account_name
        msg.unique_method_name = self.method_name
        msg.authors.extend(list(self.authors))
        msg.affiliation = self.affiliation
        msg.description = self.description
        msg.method_link = self.method_link
        msg.uses_lidar_data = bool(self.uses_lidar_data)
        msg.uses_camera_data = bool(self.uses_camera_data)
        msg.uses_public_model_pretraining = bool(self.uses_public_model_pretraining)
        msg.public_model_names.extend(list(self.public_model_names))
        msg.num_model_parameters = self.num_model_parameters
        msg.acknowledge_complies_with_closed_loop_requirement = bool(self.acknowledge_closed_loop)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["authors"] = list(self.authors)
        d["public_model_names"] = list(self.public_model_names)
        return d


def format_num_parameters(n: int) -> str:
    """``12_345_678`` -> ``"12M"``: the challenge's ``num_model_parameters`` (integer + K/M/B/T, rounded)."""
    n = int(n)
    if n < 0:
        raise ConfigError(f"negative parameter count {n}", field="num_model_parameters")
    for suffix, scale in (("T", 10**12), ("B", 10**9), ("M", 10**6), ("K", 10**3)):
        if n >= scale:
            return f"{round(n / scale)}{suffix}"
    return str(n)


def policy_facts(policy: Any) -> dict[str, Any]:
    """What the header says about a policy: parameter count and the public pre-trained models it uses.

    A ProSim model counts every parameter (the frozen LM included); a text module means a public
    pre-trained LM (``TextConfig.lm_path``, SmolLM2-135M-Instruct by default). Baselines have 0 parameters.
    """
    params = getattr(policy, "parameters", None)
    n = sum(int(p.numel()) for p in params()) if callable(params) else 0
    text = getattr(getattr(policy, "generator", None), "text", None)
    names: list[str] = []
    if text is not None:
        cfg = getattr(text, "config", None)
        lm = getattr(cfg, "lm_path", None)
        name = "SmolLM2-135M-Instruct" if lm is None else os.path.basename(str(lm).rstrip("/"))
        layers = getattr(cfg, "lm_layers", None)
        names.append(name if layers is None else f"{name} (first {layers} layers)")
    return {
        "num_model_parameters": format_num_parameters(n),
        "uses_public_model_pretraining": bool(names),
        "public_model_names": tuple(names),
    }


@dataclass(frozen=True)
class SubmitConfig:
    """Settings of one ``prosim submit`` run.

    Attributes:
        rollouts: ``M`` joint rollouts per scenario (the challenge: exactly 32; fewer only for tests).
        batch_size: scenes per ``Simulator.rollout`` call (also the seed chunk, see the module doc).
        scenes_per_shard: scenes per shard file; a multiple of ``batch_size``.
        seed: base torch seed of the rollouts.
        device: torch device of the rollouts (``"cpu"``, ``"cuda"``).
        workers: processes writing shards in parallel (0 = in this process); the bytes do not depend on it.
        max_agents: agent cap of the collate config (raised per chunk to every agent valid at the current step).
        progress: show a tqdm bar on stderr.
        pack: write ``submission.tar.gz`` once every shard exists.
    """

    rollouts: int = N_ROLLOUTS
    batch_size: int = 4
    scenes_per_shard: int = 64
    seed: int = 0
    device: str = "cpu"
    workers: int = 0
    max_agents: int = 128
    progress: bool = True
    pack: bool = True

    def __post_init__(self) -> None:
        for name in ("rollouts", "batch_size", "scenes_per_shard", "max_agents"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(
                    f"expected a positive integer, got {v!r}", field=f"--{name.replace('_', '-')}"
                )
        if not isinstance(self.workers, int) or isinstance(self.workers, bool) or self.workers < 0:
            raise ConfigError(f"expected an integer >= 0, got {self.workers!r}", field="--workers")
        if self.scenes_per_shard % self.batch_size:
            raise ConfigError(
                f"--scenes-per-shard {self.scenes_per_shard} must be a multiple of --batch-size "
                f"{self.batch_size} (a shard's seeds must not depend on its neighbours)",
                field="--scenes-per-shard",
            )

    def manifest(self) -> dict[str, Any]:
        """The settings that determine the shards' bytes (device, workers and progress do not)."""
        return {
            "rollouts": self.rollouts,
            "batch_size": self.batch_size,
            "scenes_per_shard": self.scenes_per_shard,
            "seed": self.seed,
            "max_agents": self.max_agents,
        }


def plan_shards(num_scenes: int, scenes_per_shard: int) -> list[range]:
    """Scene index ranges of the shards (the last may be shorter)."""
    return [range(s, min(num_scenes, s + scenes_per_shard)) for s in range(0, num_scenes, scenes_per_shard)]


# --------------------------------------------------------------------------------------------------
# Rollout -> proto
# --------------------------------------------------------------------------------------------------


def rollout_to_submission(
    rollout: Any, b: int, scene: Scene, num_rollouts: int = N_ROLLOUTS, num_steps: int = N_FUTURE_STEPS
) -> tuple[list[int], np.ndarray]:
    """Scene ``b`` of a :class:`prosim.sim.Rollout` as the challenge's arrays.

    Returns:
        ``(object_ids, trajectories)``: ``A_sim`` int32 object ids (the scene's agents valid at the current
        step, :func:`prosim.eval.realism.sim_agent_indices` order) and ``[M, A_sim, num_steps, 4]`` float64
        (x, y, z, heading) in the **source frame** (m, rad). Steps the rollout marks invalid (log replay at
        a log gap) hold the WOMD proto's invalid state (0, 0, 0, heading 0), as in
        :func:`prosim.eval.realism.simulated_from_rollout`.

    Raises :class:`SubmissionRuleError` naming the scenario and the object for a missing object, a wrong
    number of steps or rollouts, a non-finite value or an id that is not an int32.
    """
    sid = scene.scenario_id or f"scene{b}"
    sim_idx = sim_agent_indices(scene)
    if sim_idx.size == 0:
        raise SubmissionRuleError(
            f"scenario {sid} has no object valid at the current step "
            f"{scene.current_index}; nothing to simulate",
            field="valid",
        )
    if int(rollout.num_steps) != num_steps:
        raise SubmissionRuleError(
            f"scenario {sid}: the rollout has {int(rollout.num_steps)} steps; the challenge "
            f"needs exactly {num_steps} (8 s at 10 Hz)",
            field="position",
        )
    if int(rollout.num_rollouts) != num_rollouts:
        raise SubmissionRuleError(
            f"scenario {sid}: the rollout has {int(rollout.num_rollouts)} rollouts; expected {num_rollouts}",
            field="position",
        )
    index = np.asarray(rollout.agent_index[b])
    mask = np.asarray(rollout.agent_mask[b])
    slot_of = {int(i): k for k, i in enumerate(index) if mask[k] and i >= 0}
    ids: list[int] = []
    for i in sim_idx:
        oid = scene.agents.ids[int(i)]
        if int(i) not in slot_of:
            raise SubmissionRuleError(
                f"scenario {sid}: object {oid} is valid at the current step but the rollout "
                "does not simulate it",
                field="agent_ids",
            )
        try:
            n = int(oid)
        except ValueError:
            n = None
        if n is None or not _INT32[0] <= n <= _INT32[1]:
            raise SubmissionRuleError(
                f"scenario {sid}: object id {oid!r} is not an int32 (WOSAC object ids are)", field="object_id"
            )
        ids.append(n)
    slots = np.array([slot_of[int(i)] for i in sim_idx], dtype=np.int64)
    valid = np.asarray(rollout.valid[b])[:, slots]
    xyz = np.concatenate(
        [np.asarray(rollout.position[b])[:, slots], np.asarray(rollout.z[b])[:, slots, :, None]], -1
    ).astype(np.float64)
    head = np.asarray(rollout.heading[b])[:, slots].astype(np.float64)
    out = np.concatenate([xyz, head[..., None]], -1)
    bad = ~np.isfinite(out) & valid[..., None]
    if bad.any():
        m, a, s, c = (int(v) for v in np.argwhere(bad)[0])
        raise SubmissionRuleError(
            f"scenario {sid} rollout {m} object {ids[a]} step {s}: non-finite "
            f"{('x', 'y', 'z', 'heading')[c]}",
            field="position",
        )
    out[..., :3] += np.asarray(scene.frame.origin, dtype=np.float64)
    out = np.where(valid[..., None], out, 0.0)
    return ids, out


def add_scenario(msg: Any, scenario_id: str, object_ids: Sequence[int], trajectories: np.ndarray) -> None:
    """Append one ``ScenarioRollouts`` (``trajectories [M, A, F, 4]``, source frame) to a submission."""
    sr = msg.scenario_rollouts.add()
    sr.scenario_id = scenario_id
    t32 = np.asarray(trajectories, dtype=np.float32)
    for m in range(t32.shape[0]):
        js = sr.joint_scenes.add()
        for a, oid in enumerate(object_ids):
            t = js.simulated_trajectories.add()
            t.object_id = int(oid)
            t.center_x.extend(t32[m, a, :, 0].tolist())
            t.center_y.extend(t32[m, a, :, 1].tolist())
            t.center_z.extend(t32[m, a, :, 2].tolist())
            t.heading.extend(t32[m, a, :, 3].tolist())


def new_submission(metadata: SubmissionMetadata) -> Any:
    """An empty ``SimAgentsChallengeSubmission`` with the header filled in."""
    from prosim.io.womd_proto import SimAgentsChallengeSubmission

    msg = SimAgentsChallengeSubmission()
    metadata.fill(msg)
    return msg


def _rollout_checked(
    sim: Any, scenes: Sequence[Scene], prompts: Sequence[Any], num_rollouts: int, seed: int
) -> Any:
    """``sim.rollout(...)`` (the same steps), with a non-finite simulated pose reported as a
    :class:`SubmissionRuleError` naming the scenario, rollout, object and step before the Rollout is built."""
    import torch

    with torch.no_grad():
        state = sim.reset(scenes, prompts, num_rollouts=num_rollouts, seed=seed)
        sim.run(state)
        h = state.history_steps
        pose = state.pose[:, :, h : h + state.step].detach().float().cpu().numpy()  # [B*M, A, T, 3]
        valid = state.valid[:, :, h : h + state.step].cpu().numpy()
        bad = ~np.isfinite(pose) & valid[..., None]
        if bad.any():
            r, a, t, c = (int(v) for v in np.argwhere(bad)[0])
            b, m = divmod(r, num_rollouts)
            i = int(state.batch.agent_index[b, a])
            scene = scenes[b]
            oid = scene.agents.ids[i] if i >= 0 else f"slot {a}"
            raise SubmissionRuleError(
                f"scenario {scene.scenario_id or f'scene{b}'} rollout {m} object {oid} step {t}: "
                f"non-finite {('x', 'y', 'heading')[c]} from the policy",
                field="position",
            )
        return sim.to_rollout(state)


def rollout_shard(
    policy: Any,
    scenes: Sequence[Scene],
    first_chunk: int,
    metadata: SubmissionMetadata,
    config: SubmitConfig,
    on_chunk: Callable[[int], None] | None = None,
) -> bytes:
    """The serialised shard of ``scenes`` (``first_chunk`` = the global index of its first seed chunk)."""
    from prosim.eval.config import EvalConfig
    from prosim.eval.rollouts import make_simulator
    from prosim.eval.sampling import listed_prompts

    ecfg = EvalConfig(
        rollouts=config.rollouts,
        batch_size=config.batch_size,
        device=config.device,
        max_agents=config.max_agents,
        progress=False,
    )
    msg = new_submission(metadata)
    for j, start in enumerate(range(0, len(scenes), config.batch_size)):
        batch = list(scenes[start : start + config.batch_size])
        sim = make_simulator(policy, batch, ecfg)
        if sim.config.future_steps != N_FUTURE_STEPS:  # pragma: no cover - SimConfig's default is the rule
            raise ConfigError(
                f"simulator runs {sim.config.future_steps} steps; the challenge needs {N_FUTURE_STEPS}",
                field="future_steps",
            )
        ro = _rollout_checked(
            sim, batch, [listed_prompts(s) for s in batch], config.rollouts, config.seed + first_chunk + j
        )
        for b, scene in enumerate(batch):
            if not scene.scenario_id:
                raise SubmissionRuleError(
                    "a scene has no scenario id; the challenge identifies rollouts by it",
                    path=scene.source.path,
                    record=scene.source.record,
                    field="scenario_id",
                )
            ids, traj = rollout_to_submission(ro, b, scene, config.rollouts)
            add_scenario(msg, scene.scenario_id, ids, traj)
        if on_chunk is not None:
            on_chunk(len(batch))
    return msg.SerializeToString()


# --------------------------------------------------------------------------------------------------
# The run: manifest, shards, archive
# --------------------------------------------------------------------------------------------------


@dataclass
class SubmitResult:
    """What :func:`submit` did.

    Attributes:
        out_dir: the output directory.
        shards: every shard path of the submission (in order).
        written: shards written by this call (this rank).
        kept: shards that already existed and were kept (resume).
        archive: the ``.tar.gz`` (None when not packed, or on a rank other than 0).
        num_scenes: scenarios in the submission.
    """

    out_dir: Path
    shards: list[Path]
    written: list[Path] = field(default_factory=list)
    kept: list[Path] = field(default_factory=list)
    archive: Path | None = None
    num_scenes: int = 0


def _manifest(
    policy_source: str,
    data: Sequence[str],
    data_format: str | None,
    max_scenes: int | None,
    num_scenes: int,
    metadata: SubmissionMetadata,
    config: SubmitConfig,
) -> dict[str, Any]:
    return {
        "format": MANIFEST_FORMAT,
        "format_version": MANIFEST_VERSION,
        "model": str(policy_source),
        "data": [str(Path(p).resolve()) for p in data],
        "data_format": data_format,
        "max_scenes": max_scenes,
        "num_scenes": int(num_scenes),
        "config": config.manifest(),
        "metadata": metadata.to_dict(),
    }


def check_manifest(out_dir: Path, expected: dict[str, Any]) -> None:
    """Compare the directory's manifest with this run's; a difference is a ConfigError naming the setting."""
    path = out_dir / MANIFEST_NAME
    try:
        found = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise FormatError(f"unreadable submit manifest ({err}); use a new --out", path=path) from None
    if not isinstance(found, dict) or found.get("format") != MANIFEST_FORMAT:
        raise FormatError("not a prosim submit manifest; use a new --out", path=path)
    for key, b in expected.items():
        a = found.get(key)
        if isinstance(b, dict) and isinstance(a, dict):
            diff = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
            if diff:
                k = diff[0]
                raise ConfigError(
                    f"{out_dir} holds a submission made with {key}.{k} = {a.get(k)!r}, this run has "
                    f"{b.get(k)!r}; resume with the same settings or use a new --out",
                    path=path,
                    field=f"{key}.{k}",
                )
        elif a != b:
            raise ConfigError(
                f"{out_dir} holds a submission made with {key} = {a!r}, this run has {b!r}; resume "
                "with the same settings or use a new --out",
                path=path,
                field=key,
            )


def check_shard(path: Path, scenario_ids: Sequence[str], metadata: SubmissionMetadata) -> None:
    """Raise :class:`FormatError` unless ``path`` decodes, has this run's header and exactly ``scenario_ids``."""
    from prosim.io.womd_proto import read_submission as read_proto

    msg = read_proto(path)
    head = new_submission(metadata)
    for f in head.DESCRIPTOR.fields:
        if f.name != "scenario_rollouts" and getattr(msg, f.name) != getattr(head, f.name):
            raise FormatError(
                f"shard header {f.name} differs from this run's; delete the shard to redo it",
                path=path,
                field=f.name,
            )
    got = [sr.scenario_id for sr in msg.scenario_rollouts]
    if got != list(scenario_ids):
        lost = [s for s in scenario_ids if s not in set(got)]
        raise FormatError(
            f"shard holds scenarios {got[:3]}... but should hold {len(scenario_ids)} others "
            f"(first missing {lost[:1]}); delete the shard to redo it",
            path=path,
            field="scenario_rollouts",
        )


def pack(shards: Sequence[Path], archive: Path) -> Path:
    """Write the shards into ``archive`` (.tar.gz, flat, deterministic: mtime 0, root owner), atomically."""
    import gzip

    with (
        atomic_write(archive, "wb") as raw,
        gzip.GzipFile(fileobj=raw, mode="wb", mtime=0, filename="") as gz,
        tarfile.open(fileobj=gz, mode="w", format=tarfile.USTAR_FORMAT) as tar,
    ):
        for p in shards:
            info = tarfile.TarInfo(p.name)
            info.size = p.stat().st_size
            info.mtime = 0
            info.mode = 0o644
            info.uid = info.gid = 0
            info.uname = info.gname = "root"
            with p.open("rb") as fh:
                tar.addfile(info, fh)
    return archive


class _Bar:
    def __init__(self, total: int, enabled: bool, desc: str) -> None:
        self.bar = None
        if enabled and total:
            import sys

            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=desc, file=sys.stderr, unit="scene", leave=False)

    def update(self, n: int) -> None:
        if self.bar is not None:
            self.bar.update(n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


_WORKER: dict[str, Any] = {}


def _worker_init(
    policy_source: str, data: list[str], data_format: str | None, max_scenes: int | None, device: str
) -> None:
    import torch

    from prosim.eval.policies import resolve_policy
    from prosim.eval.scenes import load_scenes

    torch.set_num_threads(1)
    _WORKER["policy"] = resolve_policy(policy_source, device).policy
    _WORKER["scenes"] = load_scenes(data, max_scenes, data_format)


def _worker_shard(
    index: int, rng: tuple[int, int], path: str, metadata: SubmissionMetadata, config: SubmitConfig
) -> tuple[int, int]:
    scenes = _WORKER["scenes"]
    sel = [scenes[i] for i in range(*rng)]
    data = rollout_shard(_WORKER["policy"], sel, rng[0] // config.batch_size, metadata, config)
    atomic_write_bytes(path, data)
    return index, len(sel)


def submit(
    policy_source: str,
    data: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    metadata: SubmissionMetadata,
    config: SubmitConfig | None = None,
    *,
    data_format: str | None = None,
    max_scenes: int | None = None,
    rank: int = 0,
    world_size: int = 1,
    barrier: Callable[[], None] | None = None,
    policy: Any = None,
) -> SubmitResult:
    """Roll out ``policy_source`` over ``data`` and write the challenge's shards (and archive) into ``out_dir``.

    Args:
        policy_source: ``--model`` (:func:`prosim.eval.policies.resolve_policy`, the policy registry: a baseline name, ``prosim`` or
            a checkpoint path); recorded in the manifest.
        data: scene sources (WOMD TFRecord shards, a native cache of them, ...).
        metadata: the header of every shard (checked with :meth:`SubmissionMetadata.check`).
        rank / world_size: this process's share: shards ``s`` with ``s % world_size == rank``; rank 0 writes
            the manifest and the archive. ``barrier`` synchronises the ranks (None for one process).
        policy: an already loaded policy for ``policy_source`` (skips loading it again).

    Shards that exist and match the manifest are kept (resume); see the module doc for seeds and layout.
    """
    from prosim.eval.policies import resolve_policy
    from prosim.eval.scenes import load_scenes

    config = config or SubmitConfig()
    metadata.check()
    if not 0 <= rank < world_size:
        raise ConfigError(f"rank {rank} is outside world size {world_size}", field="rank")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError("exists and is not a directory", path=out, field="--out")
    paths = [str(p) for p in data]
    scenes = load_scenes(paths, max_scenes, data_format, cache_size=max(16, 2 * config.batch_size))
    n = len(scenes)
    plan = plan_shards(n, config.scenes_per_shard)
    shard_paths = [out / shard_name(i, len(plan)) for i in range(len(plan))]
    expected = _manifest(policy_source, paths, data_format, max_scenes, n, metadata, config)
    # every rank checks the directory the same way (so all fail alike); rank 0 writes the manifest
    stray = []
    if out.is_dir():
        stray = [
            p.name for p in sorted(out.iterdir()) if SHARD_RE.match(p.name) and p not in set(shard_paths)
        ]
    if (out / MANIFEST_NAME).exists():
        check_manifest(out, expected)
    elif stray:
        raise ConfigError(
            f"{out} holds shards ({stray[0]}, ...) but no {MANIFEST_NAME}; use a new --out",
            path=out,
            field="--out",
        )
    if stray:
        raise ConfigError(
            f"{out} holds a shard {stray[0]} that this run would not write; use a new --out",
            path=out / stray[0],
            field="--out",
        )
    if rank == 0 and not (out / MANIFEST_NAME).exists():
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / MANIFEST_NAME, json.dumps(expected, indent=2, sort_keys=True) + "\n")
    if barrier is not None:
        barrier()
    result = SubmitResult(out, shard_paths, num_scenes=n)
    todo: list[int] = []
    for s in range(len(plan)):
        if s % world_size != rank:
            continue
        p = shard_paths[s]
        if p.exists():
            ids = [scenes[i].scenario_id or "" for i in plan[s]]
            check_shard(p, ids, metadata)
            result.kept.append(p)
        else:
            todo.append(s)
    bar = _Bar(
        sum(len(plan[s]) for s in todo), config.progress and rank == 0, f"submit {metadata.method_name}"
    )
    try:
        if todo and config.workers == 0:
            pol = policy if policy is not None else resolve_policy(policy_source, config.device).policy
            for s in todo:
                sel = [scenes[i] for i in plan[s]]
                data_bytes = rollout_shard(
                    pol, sel, plan[s].start // config.batch_size, metadata, config, on_chunk=bar.update
                )
                atomic_write_bytes(shard_paths[s], data_bytes)
                result.written.append(shard_paths[s])
        elif todo:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor, as_completed

            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(
                min(config.workers, len(todo)),
                mp_context=ctx,
                initializer=_worker_init,
                initargs=(policy_source, paths, data_format, max_scenes, config.device),
            ) as pool:
                futs = [
                    pool.submit(
                        _worker_shard, s, (plan[s].start, plan[s].stop), str(shard_paths[s]), metadata, config
                    )
                    for s in todo
                ]
                try:
                    for fut in as_completed(futs):
                        s, k = fut.result()
                        bar.update(k)
                except BaseException:
                    for f in futs:
                        f.cancel()
                    raise
            result.written.extend(shard_paths[s] for s in todo)
    finally:
        bar.close()
    if barrier is not None:
        barrier()
    if rank == 0 and config.pack:
        lost = [p for p in shard_paths if not p.exists()]
        if lost:
            raise FormatError(f"{len(lost)} shard(s) missing after the run (first {lost[0].name})", path=out)
        result.archive = pack(shard_paths, out / ARCHIVE_NAME)
    return result


def launch_distributed(accelerator: str, devices: int | str, num_nodes: int) -> Any:
    """Start (or join) the Lightning Fabric DDP processes that share a submit or eval run.

    The same launch conventions as training (``--devices``, ``--num-nodes``; SLURM, ``MASTER_ADDR`` /
    ``MASTER_PORT``, ``NODE_RANK`` / ``WORLD_SIZE`` / ``LOCAL_RANK`` from the environment); on CPU the
    process group uses gloo. Returns the launched ``Fabric`` (``global_rank``, ``world_size``, ``barrier``,
    ``device``).
    """
    from lightning.fabric import Fabric

    fabric = Fabric(
        accelerator=accelerator,
        devices=devices,
        num_nodes=num_nodes,
        strategy="ddp" if (devices not in (1, "1") or num_nodes > 1) else "auto",
    )
    fabric.launch()
    return fabric


__all__ = [
    "ARCHIVE_NAME",
    "MANIFEST_NAME",
    "SHARD_FORMAT",
    "SubmissionMetadata",
    "SubmissionRuleError",
    "SubmitConfig",
    "SubmitResult",
    "add_scenario",
    "format_num_parameters",
    "launch_distributed",
    "new_submission",
    "pack",
    "plan_shards",
    "policy_facts",
    "rollout_shard",
    "rollout_to_submission",
    "shard_name",
    "submit",
]
