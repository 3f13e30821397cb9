"""Label a whole dataset: parallel, resumable, atomic, stored for fast reading by training.

Output directory layout::

    DIR/manifest.json            source, scene count, shard size, label settings (written first)
    DIR/shards/labels-00000.jsonl  one ScenePrompts JSON object per line (``{"index": i, "prompts": {...}}``),
                                   scenes ``k * shard_size ..``; each shard is written atomically, so a
                                   shard file that exists is complete
    DIR/index.json               written last: per shard its scenario ids and byte offsets of every line

Rerunning the same command resumes: shards already on disk are skipped. :class:`LabelStore` reads
the result (random access by position or scenario id through the byte offsets).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from prosim.errors import FormatError, ProsimError
from prosim.labels.labeler import DEFAULT_LABEL_CONFIG, LabelConfig, TextMode, label_scene
from prosim.labels.thresholds import TagThresholds
from prosim.prompts import ScenePrompts, prompts_from_dict
from prosim.utils.atomic import atomic_write_bytes, atomic_write_text

log = logging.getLogger(__name__)

LABELS_VERSION = 1
DEFAULT_SHARD_SIZE = 256


def _config_dict(config: LabelConfig) -> dict[str, Any]:
    d = dataclasses.asdict(config)
    d["text"] = config.text.value
    return d


def config_from_dict(d: dict[str, Any]) -> LabelConfig:
    d = dict(d)
    d["thresholds"] = TagThresholds(**d.get("thresholds", {}))
    d["text"] = TextMode(d.get("text", "template"))
    return LabelConfig(**d)


def shard_name(k: int) -> str:
    return f"labels-{k:05d}.jsonl"


_READER: dict[str, Any] = {}


def _open(path: str, fmt: str | None) -> Any:
    key = f"{path}|{fmt}"
    if key not in _READER:
        from prosim.io.registry import open_source

        _READER[key] = open_source(path, fmt)
    return _READER[key]


def _label_shard(task: tuple[str, str | None, str, int, int, int, dict[str, Any]]) -> dict[str, Any]:
    """Worker: label scenes ``lo..hi-1`` of the source and write shard ``k`` atomically."""
    path, fmt, out_dir, k, lo, hi, cfg = task
    config = config_from_dict(cfg)
    reader = _open(path, fmt)
    lines: list[bytes] = []
    ids: list[str | None] = []
    offsets: list[int] = []
    errors: list[dict[str, Any]] = []
    pos = 0
    for i in range(lo, hi):
        try:
            scene = reader.load(i)
            prompts = label_scene(scene, config)
        except ProsimError as err:
            errors.append({"index": i, "error": str(err)})
            log.warning("scene %d: %s", i, err)
            continue
        line = (
            json.dumps({"index": i, "prompts": prompts.model_dump(mode="json")}, separators=(",", ":")) + "\n"
        ).encode("utf-8")
        offsets.append(pos)
        ids.append(prompts.scenario_id)
        pos += len(line)
        lines.append(line)
    atomic_write_bytes(Path(out_dir) / "shards" / shard_name(k), b"".join(lines))
    meta = {
        "shard": k,
        "first": lo,
        "count": hi - lo,
        "scenario_ids": ids,
        "offsets": offsets,
        "errors": errors,
    }
    atomic_write_text(Path(out_dir) / "shards" / (shard_name(k) + ".meta.json"), json.dumps(meta))
    return meta


@dataclass(frozen=True)
class LabelRun:
    """Result of :func:`label_dataset`: output dir, scenes labeled, shards skipped as done, failures, seconds."""

    out_dir: Path
    num_scenes: int
    resumed_shards: int
    errors: int
    seconds: float


def label_dataset(
    source: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    format: str | None = None,
    config: LabelConfig = DEFAULT_LABEL_CONFIG,
    workers: int = 1,
    shard_size: int = DEFAULT_SHARD_SIZE,
    limit: int | None = None,
    progress: bool = True,
) -> LabelRun:
    """Label every scene of ``source`` (any format :func:`prosim.io.open_source` reads) into ``out_dir``.

    Resumable: rerun with the same arguments after an interruption. Raises :class:`ProsimError` when
    ``out_dir`` holds labels made with other settings or from another source.
    """
    from prosim.io.registry import detect_format, open_source

    src = Path(source)
    fmt = format or detect_format(src)
    reader = open_source(src, fmt)
    n = len(reader) if limit is None else min(limit, len(reader))
    out = Path(out_dir)
    (out / "shards").mkdir(parents=True, exist_ok=True)
    manifest = {
        "version": LABELS_VERSION,
        "source": str(src.resolve()),
        "format": fmt,
        "num_scenes": n,
        "shard_size": int(shard_size),
        "config": _config_dict(config),
    }
    mpath = out / "manifest.json"
    if mpath.exists():
        try:
            old = json.loads(mpath.read_text())
        except json.JSONDecodeError:
            raise FormatError(
                "manifest is not valid JSON; remove the directory to start over", path=mpath
            ) from None
        if old != manifest:
            diff = sorted(k for k in manifest if old.get(k) != manifest[k])
            raise ProsimError(
                f"holds labels made with other settings ({', '.join(diff)} differ); use a new "
                f"--out directory or delete this one",
                path=out,
            )
    else:
        atomic_write_text(mpath, json.dumps(manifest, indent=2))
    shards = [
        (k, k * shard_size, min(n, (k + 1) * shard_size)) for k in range((n + shard_size - 1) // shard_size)
    ]
    metas: dict[int, dict[str, Any]] = {}
    todo = []
    for k, lo, hi in shards:
        mp = out / "shards" / (shard_name(k) + ".meta.json")
        if (out / "shards" / shard_name(k)).exists() and mp.exists():
            metas[k] = json.loads(mp.read_text())
        else:
            todo.append((str(src), fmt, str(out), k, lo, hi, manifest["config"]))
    resumed = len(metas)
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, initial=sum(m["count"] for m in metas.values()), unit="scene", desc="label")
    if workers <= 0:
        workers = os.cpu_count() or 1
    try:
        if workers == 1 or len(todo) <= 1:
            for task in todo:
                meta = _label_shard(task)
                metas[meta["shard"]] = meta
                if bar is not None:
                    bar.update(meta["count"])
        else:
            import multiprocessing as mp_

            with mp_.get_context("spawn").Pool(min(workers, len(todo))) as pool:
                for meta in pool.imap_unordered(_label_shard, todo):
                    metas[meta["shard"]] = meta
                    if bar is not None:
                        bar.update(meta["count"])
    finally:
        if bar is not None:
            bar.close()
    index = {
        "version": LABELS_VERSION,
        "num_scenes": n,
        "shards": [
            {
                "file": shard_name(k),
                **{key: metas[k][key] for key in ("first", "count", "scenario_ids", "offsets", "errors")},
            }
            for k in sorted(metas)
        ],
    }
    atomic_write_text(out / "index.json", json.dumps(index))
    errors = sum(len(m["errors"]) for m in metas.values())
    return LabelRun(out, n, resumed, errors, time.perf_counter() - t0)


class LabelStore:
    """Read labels written by :func:`label_dataset`: ``len``, ``store[i]`` (i-th labeled scene),
    ``store.find(scenario_id)``, iteration. Lines are read by byte offset (no full-file parse)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        ip = self.path / "index.json"
        if not ip.exists():
            raise FormatError(
                "no index.json: not a finished label directory (rerun prosim label to finish it)",
                path=self.path,
            )
        self.index = json.loads(ip.read_text())
        self._rows: list[tuple[str, int, str | None]] = []
        for sh in self.index["shards"]:
            for off, sid in zip(sh["offsets"], sh["scenario_ids"]):
                self._rows.append((sh["file"], off, sid))
        self._by_id = {sid: i for i, (_, _, sid) in enumerate(self._rows) if sid is not None}

    def __len__(self) -> int:
        return len(self._rows)

    def record(self, i: int) -> dict[str, Any]:
        """``{"index": source index, "prompts": dict}`` of the ``i``-th labeled scene."""
        file, off, _ = self._rows[i]
        with open(self.path / "shards" / file, "rb") as fh:
            fh.seek(off)
            return json.loads(fh.readline())

    def __getitem__(self, i: int) -> ScenePrompts:
        return prompts_from_dict(self.record(i)["prompts"])

    def find(self, scenario_id: str) -> ScenePrompts:
        if scenario_id not in self._by_id:
            raise ProsimError(f"no labels for scenario {scenario_id!r}", path=self.path)
        return self[self._by_id[scenario_id]]

    def __iter__(self) -> Iterator[ScenePrompts]:
        for i in range(len(self)):
            yield self[i]


def bench_labeling(
    source: str | os.PathLike[str],
    *,
    format: str | None = None,
    config: LabelConfig = DEFAULT_LABEL_CONFIG,
    limit: int = 50,
    repeat: int = 1,
) -> dict[str, float]:
    """Single-process labeling throughput on the first ``limit`` scenes (scenes loaded beforehand).

    Returns ``scenes``, ``seconds`` (labeling wall time), ``cpu_seconds`` and ``scenes_per_s_per_core``
    (scenes per CPU-second of this process) and ``mean_agents``.
    """
    from prosim.io.registry import open_source

    reader = open_source(source, format)
    scenes = [reader.load(i) for i in range(min(limit, len(reader)))]
    if not scenes:
        raise ProsimError("source holds no scenes", path=source)
    label_scene(scenes[0], config)  # warm up imports
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(repeat):
        for s in scenes:
            label_scene(s, config)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    k = len(scenes) * repeat
    return {
        "scenes": float(k),
        "seconds": wall,
        "cpu_seconds": cpu,
        "scenes_per_s": k / wall,
        "scenes_per_s_per_core": k / max(cpu, 1e-9),
        "mean_agents": sum(s.num_agents for s in scenes) / len(scenes),
    }
