"""``prosim label``: a native cache labeled in parallel, resumable, read back; the benchmark."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from prosim.cli import main
from prosim.errors import ProsimError
from prosim.io.cache import NativeDataset, convert
from prosim.labels import LabelConfig, LabelStore, label_dataset, label_scene
from prosim.labels.dataset import bench_labeling

pytestmark = pytest.mark.data


@pytest.fixture(scope="module")
def cache(womd_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cache") / "native"
    srcs = sorted(str(p) for p in womd_dir.glob("*.tfrecord"))
    convert(srcs, out, workers=1, progress=False)
    assert len(NativeDataset(out)) >= 3
    return out


def test_label_native_cache_parallel_and_resume(cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "labels"
    run = label_dataset(cache, out, workers=2, shard_size=2, progress=False)
    ds = NativeDataset(cache)
    assert run.num_scenes == len(ds) and run.errors == 0 and run.resumed_shards == 0
    store = LabelStore(out)
    assert len(store) == len(ds)
    for i in range(len(ds)):
        scene = ds.load(i)
        assert store[i] == label_scene(scene, LabelConfig())  # same as labeling in-process
        assert store.find(scene.scenario_id) == store[i]
    files = sorted(p.name for p in (out / "shards").glob("*.jsonl"))
    assert len(files) == (len(ds) + 1) // 2
    # resume: delete one shard, rerun; only that shard is redone and the result is identical
    before = (out / "shards" / files[0]).read_bytes()
    (out / "shards" / files[0]).unlink()
    again = label_dataset(cache, out, workers=1, shard_size=2, progress=False)
    assert again.resumed_shards == len(files) - 1
    assert (out / "shards" / files[0]).read_bytes() == before
    assert not list((out / "shards").glob(".*.tmp"))
    with pytest.raises(ProsimError, match="other settings"):
        label_dataset(cache, out, workers=1, shard_size=2, progress=False, config=LabelConfig(seed=5))


def test_cli_label_and_bench(cache: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli"
    assert main(["label", str(cache), "--out", str(out), "--no-progress", "--text", "none"]) == 0
    assert "labeled" in capsys.readouterr().out
    index = json.loads((out / "index.json").read_text())
    assert sum(s["count"] for s in index["shards"]) == len(NativeDataset(cache))
    assert LabelStore(out)[0].text is None
    assert main(["label", str(cache), "--bench", "--limit", "3"]) == 0
    text = capsys.readouterr().out
    assert "scenes/s per core" in text
    assert main(["label", str(cache)]) == 2  # --out missing: one-line error
    assert "--out" in capsys.readouterr().err


def test_bench_reports_throughput(cache: Path) -> None:
    r = bench_labeling(cache, limit=3)
    assert r["scenes"] == 3 and r["scenes_per_s_per_core"] > 0


def test_missing_index_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ProsimError, match="index.json"):
        LabelStore(tmp_path)
