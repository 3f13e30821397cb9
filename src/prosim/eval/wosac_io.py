"""WOSAC submission files (``SimAgentsChallengeSubmission`` binproto) <-> arrays aligned with a scene.

A submission holds, per scenario, ``M`` joint scenes (rollouts); each has one ``SimulatedTrajectory`` per
sim agent with 80 future ``center_x/y/z`` and ``heading`` in the dataset's **global (source) frame**.
prosim scenes are recentred (``scene = source - frame.origin``), so :func:`align_to_scene` subtracts the
origin and orders the agents like :func:`prosim.eval.realism.sim_agent_indices`.

A submission may be one ``.binproto`` file, a directory of the challenge's shards
(``submission.binproto-00000-of-00012`` ...) or the ``.tar.gz`` of them that ``prosim submit`` packs
(:func:`submission_blobs`); :func:`read_submission` reads any of them.

Proto classes come from :mod:`prosim.io.womd_proto` (built at runtime, no TensorFlow).
"""

from __future__ import annotations

import os
import re
import tarfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prosim.errors import FormatError
from prosim.eval.realism import (
    N_FUTURE_STEPS,
    RealismConfig,
    RealismResult,
    check_simulated,
    prepare_tracks,
    score_scene,
    sim_agent_indices,
)
from prosim.scene import Scene
from prosim.utils.atomic import atomic_write_bytes

#: file name of shard ``index`` of ``total`` (the challenge's naming)
SHARD_FORMAT = "submission.binproto-{index:05d}-of-{total:05d}"
#: matches a shard file name; groups: index, total
SHARD_RE = re.compile(r"^submission\.binproto-(\d{5})-of-(\d{5})$")
#: the packed upload inside a ``prosim submit`` output directory
ARCHIVE_NAME = "submission.tar.gz"


def shard_name(index: int, total: int) -> str:
    """``submission.binproto-00003-of-00012``."""
    return SHARD_FORMAT.format(index=index, total=total)


@dataclass(frozen=True)
class ScenarioSubmission:
    """One scenario's rollouts from a submission.

    Attributes:
        scenario_id: the scenario id.
        object_ids: ``A`` agent ids (as strings, the order of the first joint scene).
        trajectories: ``[M, A, F, 4]`` float64 (x, y, z, heading), **source frame**, metres / radians.
    """

    scenario_id: str
    object_ids: tuple[str, ...]
    trajectories: np.ndarray

    @property
    def num_rollouts(self) -> int:
        return int(self.trajectories.shape[0])


def _rollouts_to_array(sr: object, path: str, num_steps: int) -> ScenarioSubmission:
    sid = str(sr.scenario_id)  # type: ignore[attr-defined]
    scenes = list(sr.joint_scenes)  # type: ignore[attr-defined]
    if not scenes:
        raise FormatError(f"scenario {sid} has no joint_scenes (rollouts)", path=path, field="joint_scenes")
    ids0 = [str(t.object_id) for t in scenes[0].simulated_trajectories]
    if len(set(ids0)) != len(ids0):
        dup = next(i for k, i in enumerate(ids0) if ids0.index(i) != k)
        raise FormatError(
            f"scenario {sid} rollout 0 has object {dup} twice",
            path=path,
            field="simulated_trajectories.object_id",
        )
    order0 = {i: k for k, i in enumerate(ids0)}
    out = np.empty((len(scenes), len(ids0), num_steps, 4), dtype=np.float64)
    for m, js in enumerate(scenes):
        trajs = list(js.simulated_trajectories)
        ids = [str(t.object_id) for t in trajs]
        if sorted(ids) != sorted(ids0):
            missing = sorted(set(ids0) - set(ids))[:5]
            extra = sorted(set(ids) - set(ids0))[:5]
            raise FormatError(
                f"scenario {sid} rollout {m} has different agents than rollout 0 "
                f"(missing {missing}, extra {extra})",
                path=path,
                field=f"joint_scenes[{m}].simulated_trajectories",
            )
        for t, oid in zip(trajs, ids):
            cols = (t.center_x, t.center_y, t.center_z, t.heading)
            lens = [len(c) for c in cols]
            if any(n != num_steps for n in lens):
                raise FormatError(
                    f"scenario {sid} rollout {m} object {oid} has {lens} steps for "
                    f"(center_x, center_y, center_z, heading); expected {num_steps} each",
                    path=path,
                    field=f"joint_scenes[{m}].simulated_trajectories",
                )
            out[m, order0[oid]] = np.stack([np.asarray(c, dtype=np.float64) for c in cols], axis=-1)
    if not np.isfinite(out).all():
        m, a, s, c = np.argwhere(~np.isfinite(out))[0]
        raise FormatError(
            f"scenario {sid} rollout {m} object {ids0[a]} step {s} has a non-finite "
            f"{('center_x', 'center_y', 'center_z', 'heading')[c]}",
            path=path,
        )
    return ScenarioSubmission(sid, tuple(ids0), out)


def submission_blobs(path: str | os.PathLike[str]) -> list[tuple[str, bytes]]:
    """``(name, bytes)`` of every ``SimAgentsChallengeSubmission`` in a file, shard directory or .tar.gz.

    A directory or archive must hold a complete shard set (``...-00000-of-N`` to ``...-(N-1)-of-N``, one
    ``N``); a missing, extra or inconsistently numbered shard is a :class:`FormatError` naming it.
    """
    p = Path(path)
    if not p.exists():
        raise FormatError("no such submission file or directory", path=p)
    if p.is_dir():
        entries = sorted(c.name for c in p.iterdir() if c.is_file() and SHARD_RE.match(c.name))
        if not entries:
            raise FormatError("no submission.binproto-NNNNN-of-NNNNN shard in the directory", path=p)
        _check_shard_set(p, entries)
        return [(str(p / e), (p / e).read_bytes()) for e in entries]
    if tarfile.is_tarfile(p):
        out: dict[str, bytes] = {}
        try:
            with tarfile.open(p, "r:*") as tar:
                for m in tar.getmembers():
                    name = os.path.basename(m.name)
                    if not m.isfile() or name.startswith("."):
                        continue
                    if not SHARD_RE.match(name):
                        raise FormatError(
                            f"archive member {m.name!r} is not a submission.binproto-NNNNN-of-NNNNN shard",
                            path=p,
                            field=m.name,
                        )
                    fh = tar.extractfile(m)
                    out[name] = fh.read() if fh is not None else b""
        except (tarfile.TarError, OSError, EOFError) as err:
            raise FormatError(f"not a readable .tar.gz ({type(err).__name__}: {err})", path=p) from None
        if not out:
            raise FormatError("the archive holds no submission shard", path=p)
        _check_shard_set(p, sorted(out))
        return [(f"{p}:{k}", out[k]) for k in sorted(out)]
    return [(str(p), p.read_bytes())]


def _check_shard_set(where: Path, names: Sequence[str]) -> None:
    got = {int(SHARD_RE.match(n).group(1)): int(SHARD_RE.match(n).group(2)) for n in names}  # type: ignore[union-attr]
    totals = sorted(set(got.values()))
    if len(totals) != 1:
        raise FormatError(f"shards of different totals {totals} are mixed", path=where, field="shards")
    total = totals[0]
    missing = [i for i in range(total) if i not in got]
    if missing:
        raise FormatError(
            f"partial submission: {len(missing)} of {total} shards missing (first "
            f"{shard_name(missing[0], total)})",
            path=where,
            field="shards",
        )
    extra = [i for i in got if i >= total]
    if extra:
        raise FormatError(
            f"shard index {extra[0]} is outside 0..{total - 1}", path=where, field=shard_name(extra[0], total)
        )


def read_submission_messages(path: str | os.PathLike[str]) -> list[tuple[str, object]]:
    """Decoded ``SimAgentsChallengeSubmission`` messages of :func:`submission_blobs`, with their names."""
    from prosim.io.womd_proto import parse_submission

    return [(name, parse_submission(blob, name)) for name, blob in submission_blobs(path)]


def read_submission(
    path: str | os.PathLike[str], num_steps: int = N_FUTURE_STEPS
) -> dict[str, ScenarioSubmission]:
    """Read a submission (a ``.binproto`` file, a shard directory or the ``.tar.gz``) into arrays, keyed by
    scenario id.

    Raises :class:`FormatError` (naming the file or shard, scenario, rollout and object) for a file that does
    not decode, an incomplete shard set, a scenario in two shards, rollouts with differing agents, or
    trajectories that are not ``num_steps`` long.
    """
    out: dict[str, ScenarioSubmission] = {}
    seen: dict[str, str] = {}
    for name, msg in read_submission_messages(path):
        for k, sr in enumerate(msg.scenario_rollouts):  # type: ignore[attr-defined]
            if not sr.scenario_id:
                raise FormatError(
                    f"scenario_rollouts[{k}] has no scenario_id", path=name, field="scenario_id"
                )
            if sr.scenario_id in out:
                other = "" if seen[sr.scenario_id] == name else f" (also in {seen[sr.scenario_id]})"
                raise FormatError(
                    f"scenario {sr.scenario_id} appears twice{other}", path=name, field="scenario_rollouts"
                )
            out[sr.scenario_id] = _rollouts_to_array(sr, name, num_steps)
            seen[sr.scenario_id] = name
    return out


def align_to_scene(sub: ScenarioSubmission, scene: Scene, where: str | None = None) -> np.ndarray:
    """``[M, A_sim, F, 4]`` scene-frame trajectories in the scene's sim-agent order.

    Raises :class:`prosim.eval.realism.RolloutMismatchError` when the scenario id or the agent set does
    not match (e.g. an agent valid at the current step is missing, or an unknown id is present).
    """
    from prosim.eval.realism import RolloutMismatchError

    if scene.scenario_id is not None and sub.scenario_id != scene.scenario_id:
        raise RolloutMismatchError(
            f"submission scenario {sub.scenario_id} does not match scene {scene.scenario_id}",
            path=where,
            field="scenario_id",
        )
    traj = sub.trajectories.copy()
    traj[..., :3] -= np.asarray(scene.frame.origin, dtype=np.float64)
    return check_simulated(prepare_tracks(scene), traj, sub.object_ids, where)


def score_submission(
    path: str | os.PathLike[str],
    scenes: Sequence[Scene],
    config: RealismConfig | None = None,
    subs: dict[str, ScenarioSubmission] | None = None,
) -> list[RealismResult]:
    """Score every scene of ``scenes`` against its rollouts in the submission at ``path`` (a file, a shard
    directory or the .tar.gz; ``subs``: its :func:`read_submission`, if already read).

    A scene whose scenario id is not in the submission is an error (naming it).
    """
    subs = read_submission(path) if subs is None else subs
    results = []
    for scene in scenes:
        if scene.scenario_id not in subs:
            raise FormatError(
                f"no rollouts for scenario {scene.scenario_id} (the submission has {sorted(subs)[:5]})",
                path=str(path),
                field="scenario_rollouts",
            )
        sim = align_to_scene(subs[scene.scenario_id], scene, where=str(path))
        results.append(score_scene(scene, sim, config, where=str(path)))
    return results


def write_submission(
    path: str | os.PathLike[str],
    scenes: Sequence[Scene],
    rollouts: Sequence[np.ndarray],
    *,
    account_name: str = "",
    method_name: str = "prosim",
    description: str = "",
    authors: Sequence[str] = (),
    affiliation: str = "",
    metadata: object | None = None,
) -> Path:
    """Write scene-frame rollouts ``[M, A_sim, F, 4]`` (sim-agent order) as a WOSAC binproto (atomic).

    Coordinates are converted back to the source frame (``+ frame.origin``). ``metadata`` (a
    :class:`prosim.eval.submit.SubmissionMetadata`) sets every header field the current challenge requires and
    replaces the keyword header arguments; without it the file is fine for ``prosim eval --submission`` but
    lacks the challenge's required flags. For an upload use ``prosim submit`` (:func:`prosim.eval.submit.submit`).
    """
    from prosim.io.womd_proto import SimAgentsChallengeSubmission

    msg = SimAgentsChallengeSubmission()
    if metadata is not None:
        metadata.check()  # type: ignore[attr-defined]
        metadata.fill(msg)  # type: ignore[attr-defined]
    else:
        msg.submission_type = 1  # SIM_AGENTS_SUBMISSION
        msg.account_name = account_name
        msg.unique_method_name = method_name
        msg.description = description
        msg.authors.extend(list(authors))
        msg.affiliation = affiliation
    for scene, roll in zip(scenes, rollouts, strict=True):
        tracks = prepare_tracks(scene)
        sim = check_simulated(tracks, roll)
        src = sim.copy()
        src[..., :3] += np.asarray(scene.frame.origin, dtype=np.float64)
        sr = msg.scenario_rollouts.add()
        sr.scenario_id = scene.scenario_id or ""
        ids = [scene.agents.ids[i] for i in sim_agent_indices(scene)]
        for m in range(src.shape[0]):
            js = sr.joint_scenes.add()
            for a, oid in enumerate(ids):
                t = js.simulated_trajectories.add()
                try:
                    t.object_id = int(oid)
                except ValueError:
                    raise FormatError(
                        f"agent id {oid!r} is not an integer; WOSAC object ids are int32", field="object_id"
                    ) from None
                t.center_x.extend(src[m, a, :, 0].tolist())
                t.center_y.extend(src[m, a, :, 1].tolist())
                t.center_z.extend(src[m, a, :, 2].tolist())
                t.heading.extend(src[m, a, :, 3].tolist())
    out = Path(path)
    atomic_write_bytes(out, msg.SerializeToString())
    return out
