"""Scene synthesis with SUMO: seeded jobs, parallel workers, native-cache output, resume.

A corpus is a sequence of *jobs*. Job ``j`` of base seed ``S`` draws everything (network template,
geometry, features, demand, driver types, SUMO's own seed, SDC choices) from
``numpy.random.SeedSequence([S, j, attempt])``, runs one SUMO simulation in a private temporary
directory and yields up to ``windows`` scenes. The corpus is the first ``n`` scenes in job order, so
it does not depend on the number of workers, and the same seed gives bit-identical scenes.

Scenario ids are ``sumo-s{S}-j{j:06d}-{kind}-w{window}``.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import shutil
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from prosim.errors import ProsimError
from prosim.scene import Scene
from prosim.synth.networks import Network, NetworkKind
from prosim.synth.record import EventConfig, RecordConfig

log = logging.getLogger(__name__)

ALL_KINDS: tuple[NetworkKind, ...] = tuple(NetworkKind)


@dataclass(frozen=True)
class SynthConfig:
    """What to synthesise.

    Attributes:
        seed: base seed; the same seed gives bit-identical scenes.
        kinds: network templates, used in turn (job ``j`` uses ``kinds[j % len(kinds)]``).
        record: how scenes are cut from each simulation (:class:`RecordConfig`).
        attempts: simulations tried per job before it is given up (a job yields no scene when no
            moving car passes a network centre).
        tmp_dir: parent of the per-job temporary directories (default: the system's).
        keep_files: keep each job's SUMO files (for debugging).
        events: scripted manoeuvres (hard stops, brisk lane changes, joggers) injected into each
            simulation (:class:`EventConfig`); None: plain SUMO driving. Event corpora have their own
            scenario ids (``...-{kind}-events-w{window}``) and draw the events from their own random
            stream, so the plain corpus of a seed is unchanged.
    """

    seed: int = 0
    kinds: tuple[NetworkKind, ...] = ALL_KINDS
    record: RecordConfig = field(default_factory=RecordConfig)
    attempts: int = 3
    tmp_dir: str | None = None
    keep_files: bool = False
    events: EventConfig | None = None

    def __post_init__(self) -> None:
        if not self.kinds:
            raise ProsimError(
                f"no network kinds given; expected one or more of {[k.value for k in NetworkKind]}",
                field="kinds",
            )
        object.__setattr__(self, "kinds", tuple(NetworkKind(k) for k in self.kinds))


def scenario_prefix(config: SynthConfig, job: int) -> str:
    """``sumo-s{seed}-j{job:06d}-{kind}`` (``-events`` added with events): job ``job``'s ids are this plus ``-w{window}``."""
    events = "-events" if config.events is not None else ""
    return f"sumo-s{config.seed}-j{job:06d}-{config.kinds[job % len(config.kinds)].value}{events}"


def job_scenes(config: SynthConfig, job: int) -> list[Scene]:
    """The scenes of job ``job`` (runs SUMO; deterministic in ``(config.seed, job)``)."""
    from prosim.synth.networks import build_network
    from prosim.synth.sumo_env import SumoError

    kind = config.kinds[job % len(config.kinds)]
    for attempt in range(config.attempts):
        ss = np.random.SeedSequence([int(config.seed) % (2**63), int(job), attempt])
        sim_seed = int(ss.generate_state(1)[0] & 0x7FFFFFFF)
        rng = np.random.default_rng(ss)
        work = Path(tempfile.mkdtemp(prefix=f"prosim-synth-{os.getpid()}-j{job}-", dir=config.tmp_dir))
        try:
            net = build_network(kind, rng, work, sim_seed)
            scenes = _run(net, rng, work, sim_seed, kind, config, job)
        except SumoError as err:  # a drawn network or demand SUMO cannot handle: try the next draw
            log.warning("job %d attempt %d (%s): %s", job, attempt, kind.value, err)
            scenes = []
        finally:
            if not config.keep_files:
                shutil.rmtree(work, ignore_errors=True)
        if scenes:
            return scenes
        log.info("job %d attempt %d (%s) gave no scene; retrying", job, attempt, kind.value)
    log.warning("job %d (%s) gave no scene after %d attempts", job, kind.value, config.attempts)
    return []


def _run(
    net: Network,
    rng: np.random.Generator,
    work: Path,
    sim_seed: int,
    kind: NetworkKind,
    config: SynthConfig,
    job: int,
) -> list[Scene]:
    """Demand, simulation, map conversion and scene cutting for one drawn network."""
    from prosim.synth.demand import build_demand
    from prosim.synth.mapconv import read_network
    from prosim.synth.record import cut_scenes, simulate

    demand = build_demand(net, rng, work, sim_seed, config.record.end_s)
    lc_duration = float(rng.uniform(2.5, 4.5))
    event_rng = None
    if config.events is not None:  # a stream of its own: the draws of the plain corpus stay as they are
        event_rng = np.random.default_rng([sim_seed, 0xE7E7])
        lc_duration = float(event_rng.uniform(*config.events.lc_duration))
    recording = simulate(net, demand, sim_seed, config.record, lc_duration, config.events, event_rng)
    smap = read_network(net.net_file, net.freeway)
    prefix = scenario_prefix(config, job)
    source = f"sumo:{kind.value}/{net.variant}/seed={sim_seed}"
    return cut_scenes(recording, smap, net, config.record, rng, prefix, source)


def _job_worker(args: tuple[SynthConfig, int]) -> tuple[int, list[Scene]]:
    config, job = args
    return job, job_scenes(config, job)


def iter_jobs(config: SynthConfig, first_job: int = 0, workers: int = 1) -> Iterator[tuple[int, list[Scene]]]:
    """``(job, scenes)`` for jobs ``first_job, first_job + 1, ...`` in order (endless; stop iterating).

    ``workers > 1`` runs jobs in that many spawned processes (libsumo is one simulation per process),
    keeping at most ``2 * workers`` jobs in flight; results still come in job order.
    """
    if workers <= 1:
        job = first_job
        while True:
            yield job, job_scenes(config, job)
            job += 1
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(workers) as pool:
        pending: dict[int, multiprocessing.pool.AsyncResult] = {}
        nxt = first_job
        want = first_job
        while True:
            while len(pending) < 2 * workers:
                pending[nxt] = pool.apply_async(_job_worker, ((config, nxt),))
                nxt += 1
            job, scenes = pending.pop(want).get()
            yield job, scenes
            want += 1


def _job_of(scenario_id: str | None) -> int:
    try:
        return int(str(scenario_id).split("-j")[1].split("-")[0])
    except (IndexError, ValueError):
        raise ProsimError(
            f"scenario id {scenario_id!r} is not a synthesised one; resume needs a directory "
            "written by prosim synth"
        ) from None


def synthesize(n: int, config: SynthConfig, workers: int = 1) -> list[Scene]:
    """The first ``n`` scenes of the corpus of ``config``, in memory."""
    out: list[Scene] = []
    if n <= 0:
        return out
    for _, scenes in iter_jobs(config, 0, workers):
        out.extend(scenes[: n - len(out)])
        if len(out) >= n:
            return out
    return out  # pragma: no cover


@dataclass
class SynthReport:
    """Outcome of :func:`synthesize_to_cache`. seconds: wall time of this run; resumed: scenes found on disk."""

    scenes: int
    jobs: int
    seconds: float
    resumed: int

    @property
    def scenes_per_hour(self) -> float:
        made = self.scenes - self.resumed
        return 3600.0 * made / self.seconds if self.seconds > 0 else float("nan")


def synthesize_to_cache(
    n: int,
    out_dir: str | os.PathLike[str],
    config: SynthConfig,
    workers: int = 1,
    shard_size: int = 64,
    progress: bool = False,
) -> SynthReport:
    """Write the first ``n`` scenes of ``config``'s corpus into a native cache at ``out_dir``.

    Resumable: scenes already stored in complete shards (a killed earlier run with the same seed,
    kinds and settings) are kept, and generation continues from the job that produced the last one.
    """
    from prosim.io.cache import CacheWriter

    t0 = time.monotonic()
    finished = _finished_ids(Path(out_dir), shard_size)
    if finished is not None and len(finished) == n:  # a complete corpus (its last shard may be partial)
        _check_resumable(finished, config, out_dir)
        return SynthReport(n, 0, time.monotonic() - t0, n)
    writer = CacheWriter(out_dir, shard_size=shard_size)
    stored_ids = writer.stored_scenario_ids
    _check_resumable(stored_ids, config, out_dir)
    resumed = len(stored_ids)
    first_job = 0
    if resumed:
        if resumed >= n:
            stored_ids = stored_ids[:n]
        first_job = _job_of(stored_ids[-1])
        writer.skip_stored()
    stored = set(stored_ids)
    jobs = 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, initial=min(resumed, n), unit="scene", desc="synth")
    try:
        if len(writer) < n:
            for _job, scenes in iter_jobs(config, first_job, workers):
                jobs += 1
                for scene in scenes:
                    if scene.scenario_id in stored:
                        continue
                    if len(writer) >= n:
                        break
                    writer.add(scene)
                    if bar is not None:
                        bar.update(1)
                if len(writer) >= n:
                    break
        writer.close()
    finally:
        if bar is not None:
            bar.close()
    return SynthReport(len(writer), jobs, time.monotonic() - t0, resumed)


def _finished_ids(out_dir: Path, shard_size: int) -> list[str | None] | None:
    """Scenario ids of a closed cache at ``out_dir`` (manifest and index written), else None."""
    from prosim.io.cache import MANIFEST, NativeDataset

    if not (out_dir / MANIFEST).exists():
        return None
    try:
        ds = NativeDataset(out_dir)
    except ProsimError:
        return None  # unreadable: the writer reports what is wrong with it
    if ds.manifest.get("shard_size") != shard_size:
        return None
    return list(ds.scenario_ids)


def _check_resumable(stored_ids: Sequence[str | None], config: SynthConfig, out_dir: object) -> None:
    """Raise unless every stored scene is the one ``config`` makes at its job (same seed and kinds)."""
    for sid in stored_ids:
        job = _job_of(sid)
        want = scenario_prefix(config, job) + "-w"
        if not str(sid).startswith(want):
            raise ProsimError(
                f"{out_dir} holds scene {sid!r}, but --seed {config.seed} with kinds "
                f"{[k.value for k in config.kinds]}{' and --events' if config.events else ''} makes "
                f"'{want}N' at job {job}; resume with the "
                "arguments that wrote it, or write to a new directory",
                path=out_dir,
            )


def parse_kinds(values: Sequence[str] | None) -> tuple[NetworkKind, ...]:
    """``["grid", "merge"]`` -> kinds; raises :class:`ProsimError` naming a bad value."""
    if not values:
        return ALL_KINDS
    out = []
    for v in values:
        for part in str(v).split(","):
            part = part.strip().lower()
            if not part:
                continue
            try:
                out.append(NetworkKind(part))
            except ValueError:
                raise ProsimError(
                    f"unknown network kind {part!r}; expected one of {[k.value for k in NetworkKind]}",
                    field="--kinds",
                ) from None
    return tuple(out) or ALL_KINDS


__all__ = [
    "SynthConfig",
    "SynthReport",
    "job_scenes",
    "iter_jobs",
    "synthesize",
    "synthesize_to_cache",
    "parse_kinds",
    "ALL_KINDS",
    "replace",
]
