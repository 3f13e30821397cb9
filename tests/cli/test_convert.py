"""``prosim convert``: output, options and one-line errors with exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from prosim.cli import main
from prosim.io.cache import CacheWriter, NativeDataset
from prosim.scene import MapBuilder, MapFeatureKind, SceneSource, make_scene


def _scene(i: int):
    mb = MapBuilder()
    mb.add(1, MapFeatureKind.LANE, np.array([[0.0, 0.0], [10.0, float(i)]]))
    return make_scene(
        scenario_id=f"s{i}",
        agent_ids=["a", "b", "c"],
        agent_types=np.array([1, 2, 3]),
        position=np.random.default_rng(i).normal(size=(3, 12, 2)),
        heading=np.zeros((3, 12)),
        velocity=np.zeros((3, 12, 2)),
        size=np.ones((3, 3)),
        valid=np.ones((3, 12), bool),
        current_index=3,
        sdc_index=0,
        source=SceneSource("synthetic", "mem", i),
        frame_name="x",
        map_builder=mb,
    )


@pytest.fixture
def src(tmp_path: Path) -> Path:
    with CacheWriter(tmp_path / "src", shard_size=2) as w:
        for i in range(5):
            w.add(_scene(i))
    return tmp_path / "src"


def _prosim(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "prosim", *args], capture_output=True, text=True, timeout=120
    )


def test_convert_cli(capsys, tmp_path: Path, src: Path) -> None:
    out = tmp_path / "out"
    assert main(["convert", str(src), "--out", str(out), "--shard-size", "3", "--no-progress"]) == 0
    assert capsys.readouterr().out.strip() == f"{out}: 5 scenes in 2 shards"
    ds = NativeDataset(out)
    assert ds.scenario_ids == [f"s{i}" for i in range(5)]
    assert json.loads((out / "manifest.json").read_text())["shard_size"] == 3
    # two sources, forced format, two workers: scenes in source order
    out2 = tmp_path / "out2"
    assert (
        main(
            [
                "convert",
                str(src),
                str(out),
                "--out",
                str(out2),
                "--workers",
                "2",
                "--format",
                "prosim",
                "--no-progress",
            ]
        )
        == 0
    )
    assert NativeDataset(out2).scenario_ids == [f"s{i}" for i in range(5)] * 2


def test_convert_progress_bar_on_stderr(capsys, tmp_path: Path, src: Path) -> None:
    assert main(["convert", str(src), "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    assert "convert" in err and "5/5" in err


@pytest.mark.parametrize(
    "case", ["unknown_format", "missing", "bad_out", "unwritable", "other_plan", "bad_force"]
)
def test_convert_errors_exit_2_one_line(capsys, tmp_path: Path, src: Path, case: str) -> None:
    out = tmp_path / "out"
    if case == "unknown_format":
        bad = tmp_path / "notes.txt"
        bad.write_text("x")
        args = [str(bad), "--out", str(out)]
    elif case == "missing":
        args = [str(tmp_path / "nope.tfrecord"), "--out", str(out)]
    elif case == "bad_out":
        (tmp_path / "file").write_text("x")
        args = [str(src), "--out", str(tmp_path / "file")]
    elif case == "unwritable":  # an OSError (here: a file where a directory must go) is one line too
        (tmp_path / "file").write_text("x")
        args = [str(src), "--out", str(tmp_path / "file" / "sub")]
    elif case == "other_plan":
        assert main(["convert", str(src), "--out", str(out), "--no-progress"]) == 0
        args = [str(src), "--out", str(out), "--shard-size", "1"]
    else:
        args = [str(src), "--out", str(out), "--format", "womd"]
    capsys.readouterr()
    assert main(["convert", "--no-progress", *args]) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("prosim convert: error: "), cap.err
    assert "Traceback" not in cap.err and cap.out == ""


def test_convert_help() -> None:
    proc = _prosim("convert", "--help")
    assert proc.returncode == 0
    for opt in ("--out", "--workers", "--format", "--shard-size", "--on-error", "resume"):
        assert opt in proc.stdout


@pytest.mark.data
def test_bench_data_json(data_root: Path, tmp_path: Path) -> None:
    """The benchmark command runs and reports positive rates (a smoke test, not a timed test)."""
    from prosim.cli.commands.bench_data import bench

    small = tmp_path / "data"
    (small / "womd").mkdir(parents=True)
    (small / "womd" / "x.tfrecord").symlink_to(data_root / "womd" / "motion_data_one_scenario.tfrecord")
    report = bench(small, repeats=1, min_time=0.0, collate=True)
    r = report["formats"]["womd"]
    assert r["num_scenes"] == 1 and r["parse"]["scenes_per_s"] > 0 and r["cache_load"]["scenes_per_s"] > 0
    assert report["collate"]["scenes_per_s"] > 0
