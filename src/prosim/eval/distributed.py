"""``prosim eval`` over several processes (GPUs, nodes): each rank evaluates its share, rank 0 merges.

The scenes are cut into the chunks of one process (``batch_size`` scenes each, :func:`prosim.eval.rollouts.chunks`)
and chunk ``j`` goes to rank ``j % world_size`` (:meth:`Shard.chunks`). A chunk keeps its seeds wherever it runs
(realism: ``seed + j``; controllability: ``seed + n_realism_chunks + j``, see :mod:`prosim.eval.runner`), and so
its rollouts. Each rank rolls out and scores its chunks, then writes their raw, mergeable statistics to
``OUT/.prosim-eval/<policy>.rank<r>-of-<w>.json`` (atomically):

* realism: every scene's :class:`~prosim.eval.realism.RealismResult` (or that it was skipped);
* controllability: per chunk, a :class:`~prosim.eval.control_pass.ControlStats` (ADE sums and counts per
  condition and ratio, prompt-following tallies, prompt counts), every sum exact
  (:class:`~prosim.utils.exact_sum.ExactSum`);
* the text tokens each chunk's scenes give the model (:func:`prosim.eval.text_tokens.text_token_counts`);
* the rollout throughput of the rank.

After a barrier rank 0 reads every rank's file, checks that it belongs to this run (policy, settings, world size,
the chunks it should hold), merges the chunks in chunk order and finishes with the functions a single process
uses (:func:`~prosim.eval.realism_pass.realism_summary`, :func:`~prosim.eval.control_pass.controllability_report`).
Because the per-scene results are the same floats and every pooled sum is exact, the merged evaluation equals a
single-process run's number for number; only ``runtime`` differs: it counts ``ranks``, and its ``seconds`` are
the rollout time summed over the ranks (the rates are per device). The rank files are removed after the merge.

Launching is :func:`prosim.eval.submit.launch_distributed` (Lightning Fabric, the conventions of training:
``--devices``, ``--num-nodes``, SLURM / ``MASTER_ADDR``).
"""

from __future__ import annotations

import dataclasses
import json
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from prosim.errors import ConfigError, FormatError
from prosim.eval.config import EvalConfig, config_dict
from prosim.eval.control_pass import (
    AgentClassADE,
    ControlStats,
    FollowTally,
    ParkedTally,
    PromptedSplit,
    collect_controllability,
    control_jobs,
    controllability_report,
)
from prosim.eval.controllability import ADEAccumulator
from prosim.eval.policies import PolicySpec
from prosim.eval.realism import RealismResult
from prosim.eval.realism_pass import SceneRealism, collect_realism, realism_summary
from prosim.eval.rollouts import PolicyEvaluation, Progress, Throughput, chunks
from prosim.eval.runner import runtime_dict
from prosim.eval.sampling import PromptPool, build_prompt_pool
from prosim.eval.text_tokens import text_token_counts, token_stats_from_counts
from prosim.scene import Scene
from prosim.utils.atomic import atomic_write_text
from prosim.utils.exact_sum import ExactSum

#: folder of the ranks' files inside ``--out``
RANK_DIR = ".prosim-eval"
RANK_FORMAT = "prosim.eval.rank"
RANK_VERSION = 1


@dataclass(frozen=True)
class Shard:
    """This process's share of a run: rank ``rank`` of ``world_size``; ``barrier`` waits for every rank
    (None: one process)."""

    rank: int = 0
    world_size: int = 1
    barrier: Callable[[], None] | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.world_size, int) and self.world_size >= 1):
            raise ConfigError(f"world size {self.world_size!r} must be a positive int", field="world_size")
        if not (isinstance(self.rank, int) and 0 <= self.rank < self.world_size):
            raise ConfigError(f"rank {self.rank!r} is outside world size {self.world_size}", field="rank")

    def chunks(self, num_chunks: int) -> list[int]:
        """The global chunk indices of this rank: ``j`` with ``j % world_size == rank``."""
        return list(range(self.rank, num_chunks, self.world_size))

    def wait(self) -> None:
        if self.barrier is not None:
            self.barrier()


def _chunk_ranges(num_scenes: int, batch_size: int) -> list[range]:
    return list(chunks(num_scenes, batch_size))


def shard_prompt_pools(scenes: Sequence[Scene], config: EvalConfig, shard: Shard) -> dict[int, PromptPool]:
    """The prompt pools of this rank's scenes (scene index -> pool), the same as
    :func:`prosim.eval.sampling.build_prompt_pools` gives them in one process."""
    ranges = _chunk_ranges(len(scenes), config.batch_size)
    return {
        i: build_prompt_pool(scenes[i], config.seed, i) for j in shard.chunks(len(ranges)) for i in ranges[j]
    }


def rank_file(out_dir: str | Path, policy_name: str, rank: int, world_size: int) -> Path:
    """Where rank ``rank`` leaves its statistics for ``policy_name``."""
    slug = re.sub(r"[^A-Za-z0-9._-]+", "_", policy_name).strip("._") or "policy"
    return Path(out_dir) / RANK_DIR / f"{slug}.rank{rank:05d}-of-{world_size:05d}.json"


def evaluate_sharded(
    spec: PolicySpec,
    scenes: Sequence[Scene],
    config: EvalConfig,
    data_label: str,
    out_dir: str | Path,
    shard: Shard,
    pools: Mapping[int, PromptPool] | None = None,
) -> PolicyEvaluation | None:
    """:func:`prosim.eval.runner.evaluate` of this rank's share (see the module doc); every rank must call it.

    Returns the merged evaluation on rank 0 (with ``controllability["text_tokens"]`` when the policy reads
    text) and None on the other ranks. ``pools``: this rank's prompt pools (:func:`shard_prompt_pools`), built
    here when None.
    """
    if not scenes:
        raise ConfigError("no scenes to evaluate", field="scenes")
    n = len(scenes)
    ranges = _chunk_ranges(n, config.batch_size)
    mine = shard.chunks(len(ranges))
    jobs = control_jobs(spec, config, []) if config.controllability else []
    calls = len(mine) * (int(config.realism) + len(jobs))
    progress = Progress(calls, f"eval {spec.name}", config.progress and shard.rank == 0)
    t_real, t_ctrl = Throughput(), Throughput()
    realism: list[SceneRealism] = []
    control: dict[int, ControlStats] = {}
    tokens: dict[int, dict[str, Any] | None] = {}
    try:
        if config.realism:
            realism = collect_realism(spec, scenes, config, config.seed, t_real, progress, set(mine))
        if config.controllability:
            if pools is None:
                pools = shard_prompt_pools(scenes, config, shard)
            first_seed = config.seed + len(ranges)  # as evaluate(): realism's chunks come first, run or not
            for j in mine:
                control[j] = collect_controllability(
                    spec, scenes, config, first_seed, t_ctrl, progress, pools, jobs, {j}
                )
                tokens[j] = text_token_counts(
                    spec.policy,
                    [pools[i] for i in ranges[j]],
                    config.prompt_ratios,
                    [scenes[i] for i in ranges[j]],
                )
    finally:
        progress.close()
    header = _header(spec, config, n, shard, mine)
    payload = {
        **header,
        "realism": [_realism_to_json(x) for x in realism],
        "control": [[j, _stats_to_json(s)] for j, s in control.items()],
        "text_tokens": [[j, t] for j, t in tokens.items()],
        "throughput": {"realism": dataclasses.asdict(t_real), "controllability": dataclasses.asdict(t_ctrl)},
    }
    path = rank_file(out_dir, spec.name, shard.rank, shard.world_size)
    atomic_write_text(path, json.dumps(payload) + "\n")
    shard.wait()
    if shard.rank != 0:
        return None
    return _merge(spec, config, data_label, out_dir, shard.world_size, n, len(ranges))


def _header(spec: PolicySpec, config: EvalConfig, n: int, shard: Shard, mine: list[int]) -> dict[str, Any]:
    settings = config_dict(config)
    settings.pop("device", None)  # each rank has its own (cuda:0, cuda:1, ...)
    return {
        "format": RANK_FORMAT,
        "version": RANK_VERSION,
        "policy": spec.name,
        "source": spec.source,
        "num_scenes": n,
        "config": settings,
        "rank": shard.rank,
        "world_size": shard.world_size,
        "chunks": mine,
    }


def _merge(
    spec: PolicySpec,
    config: EvalConfig,
    data_label: str,
    out_dir: str | Path,
    world_size: int,
    n: int,
    n_chunks: int,
) -> PolicyEvaluation:
    parts = []
    for r in range(world_size):
        path = rank_file(out_dir, spec.name, r, world_size)
        want = Shard(r, world_size)
        parts.append(_read_rank(path, _header(spec, config, n, want, want.chunks(n_chunks))))
    notes: list[str] = []
    ev = PolicyEvaluation(spec.name, spec.source, data_label, n, config_dict(config))
    if config.realism:
        records = sorted((x for p in parts for x in p["realism"]), key=lambda x: x.index)
        if [x.index for x in records] != list(range(n)):
            raise FormatError(
                f"the ranks' realism covers {len(records)} of {n} scenes", path=Path(out_dir) / RANK_DIR
            )
        ev.realism, ev.realism_scenes = realism_summary(records, config, notes)
    if config.controllability:
        control_jobs(spec, config, notes)  # its note, in the order of one process
        by_chunk = {j: s for p in parts for j, s in p["control"]}
        merged = ControlStats(ade_by_ratio={r: ADEAccumulator() for r in config.prompt_ratios})
        for j in range(n_chunks):
            merged.merge(by_chunk[j])
        ev.controllability = controllability_report(merged, spec, config, notes)
        token_parts = {j: t for p in parts for j, t in p["text_tokens"]}
        if token_parts.get(0) is not None:
            counts: dict[str, Any] = {}
            for j in range(n_chunks):
                for key, v in token_parts[j].items():
                    counts[key] = counts.get(key, []) + v if isinstance(v, list) else v
            ev.controllability["text_tokens"] = token_stats_from_counts(counts)
    t_real, t_ctrl = Throughput(), Throughput()
    for p in parts:
        for mine, theirs in (
            (t_real, p["throughput"]["realism"]),
            (t_ctrl, p["throughput"]["controllability"]),
        ):
            for f in dataclasses.fields(Throughput):
                setattr(mine, f.name, getattr(mine, f.name) + theirs[f.name])
    ev.runtime = runtime_dict(config, t_real, t_ctrl, ranks=world_size)
    ev.notes = notes
    for r in range(world_size):
        rank_file(out_dir, spec.name, r, world_size).unlink(missing_ok=True)
    folder = Path(out_dir) / RANK_DIR
    if folder.is_dir() and not any(folder.iterdir()):
        folder.rmdir()
    return ev


def _read_rank(path: Path, expected: dict[str, Any]) -> dict[str, Any]:
    """A rank's file, checked against the header this run expects from it; its parts rebuilt."""
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise FormatError(
            f"rank {expected['rank']} of {expected['world_size']} left no results", path=path
        ) from None
    except (OSError, ValueError) as err:
        raise FormatError(f"unreadable rank results ({err})", path=path) from None
    for key, want in expected.items():
        if not isinstance(doc, dict) or doc.get(key) != want:
            got = doc.get(key) if isinstance(doc, dict) else None
            raise FormatError(
                f"rank results of another run: {key} is {got!r}, this run has {want!r}", path=path, field=key
            )
    try:
        return {
            "realism": [_realism_from_json(x) for x in doc["realism"]],
            "control": [(int(j), _stats_from_json(s)) for j, s in doc["control"]],
            "text_tokens": [(int(j), t) for j, t in doc["text_tokens"]],
            "throughput": doc["throughput"],
        }
    except (KeyError, TypeError, ValueError) as err:
        raise FormatError(f"malformed rank results ({type(err).__name__}: {err})", path=path) from None


def _realism_to_json(x: SceneRealism) -> dict[str, Any]:
    d = None
    if x.result is not None:
        d = x.result.to_dict()
        d.pop("per_object_log_likelihood", None)  # neither the summary nor the per-scene file keeps it
    return {"index": x.index, "name": x.name, "result": d}


def _realism_from_json(d: Mapping[str, Any]) -> SceneRealism:
    res = None if d["result"] is None else RealismResult(**d["result"])
    return SceneRealism(int(d["index"]), str(d["name"]), res)


def _tallies_to_json(tallies: Mapping[str, Mapping[str, FollowTally]]) -> dict[str, Any]:
    return {c: {k: [t.n, t.passed, t.score.partials()] for k, t in per.items()} for c, per in tallies.items()}


def _tallies_from_json(d: Mapping[str, Any]) -> dict[str, dict[str, FollowTally]]:
    return {
        c: {k: FollowTally(int(n), int(p), ExactSum(float(x) for x in sc)) for k, (n, p, sc) in per.items()}
        for c, per in d.items()
    }


def _stats_to_json(s: ControlStats) -> dict[str, Any]:
    return {
        "ade": s.ade.state(),
        "ade_by_ratio": [[r, a.state()] for r, a in s.ade_by_ratio.items()],
        "follow": _tallies_to_json(s.follow),
        "follow_by_tag": _tallies_to_json(s.follow_by_tag),
        "prompt_counts": s.prompt_counts,
        "parked": {c: [t.n, t.drifted, t.max_drift] for c, t in s.parked.items()},
        "split": s.split.state(),
        "by_class": s.by_class.state(),
        "scenes": s.scenes,
    }


def _stats_from_json(d: Mapping[str, Any]) -> ControlStats:
    return ControlStats(
        ade=ADEAccumulator.from_state(d["ade"]),
        ade_by_ratio={float(r): ADEAccumulator.from_state(a) for r, a in d["ade_by_ratio"]},
        follow=_tallies_from_json(d["follow"]),
        follow_by_tag=_tallies_from_json(d.get("follow_by_tag", {})),
        prompt_counts={k: int(v) for k, v in d["prompt_counts"].items()},
        parked={c: ParkedTally(int(n), int(k), float(m)) for c, (n, k, m) in d.get("parked", {}).items()},
        split=PromptedSplit.from_state(d.get("split", {})),
        by_class=AgentClassADE.from_state(d.get("by_class", {})),
        scenes=int(d["scenes"]),
    )


__all__ = [
    "RANK_DIR",
    "Shard",
    "evaluate_sharded",
    "rank_file",
    "shard_prompt_pools",
]
