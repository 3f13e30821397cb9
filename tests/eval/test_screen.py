"""One bad or oversized scene never aborts a multi-scene ``prosim eval``: it is skipped with one logged line
naming it and why, counted in the summary's notes, and the other scenes are reported."""

from __future__ import annotations

import contextlib
import io
import json
import logging
from pathlib import Path

import pytest

from prosim.cli import main
from prosim.errors import ProsimError
from prosim.eval.screen import screened_dataset, skip_notes
from prosim.io.cache import CacheWriter


def _dataset(root: Path, many_agents_scene) -> Path:
    """``root/data``: cache ``mixed`` (4 scenes, one per shard: 8, 8, 8 and 40 agents; shard 1 then corrupted)
    and cache ``broken`` (a corrupt manifest)."""
    data = root / "data"
    with CacheWriter(data / "mixed", shard_size=1) as w:
        for k, n in enumerate((8, 8, 8, 40)):
            w.add(many_agents_scene(n, scenario_id=f"s{k}"))
    with CacheWriter(data / "broken", shard_size=1) as w:
        w.add(many_agents_scene(8, scenario_id="b0"))
    shard = data / "mixed" / "shards" / "shard-00001.bin"
    raw = bytearray(shard.read_bytes())
    raw[200:260] = bytes(60)  # same size, so the cache opens; the record's checksum fails on load
    shard.chmod(0o644)
    shard.write_bytes(bytes(raw))
    (data / "broken" / "manifest.json").chmod(0o644)
    (data / "broken" / "manifest.json").write_text("{not json")
    return data


def test_eval_over_a_folder_with_unreadable_and_oversized_scenes(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, make_many_agents_scene
) -> None:
    data = _dataset(tmp_path, make_many_agents_scene)
    buf = io.StringIO()
    with caplog.at_level(logging.WARNING, logger="prosim.eval.screen"), contextlib.redirect_stdout(buf):
        rc = main(
            [
                "eval",
                "--model",
                "const-velocity",
                "--data",
                str(data),
                "--rollouts",
                "2",
                "--conditions",
                "table1",
                "--max-sim-agents",
                "30",
                "--out",
                str(tmp_path / "out"),
                "--json",
                "--no-progress",
            ]
        )
    assert rc == 0
    summary = json.loads(buf.getvalue())
    skipped = {s["scene"]: s["reason"] for s in summary["skipped_scenes"]}
    assert set(skipped) == {str(data / "broken"), "mixed#1", "s3"}
    assert "corrupt manifest" in skipped[str(data / "broken")]
    assert "shard-00001.bin, record 1: record CRC32C mismatch" in skipped["mixed#1"]
    assert "40 agents to simulate" in skipped["s3"] and "max_sim_agents is 30" in skipped["s3"]
    # one logged line per skipped scene, naming it
    lines = [r.getMessage() for r in caplog.records if r.name == "prosim.eval.screen"]
    assert len(lines) == 3 and all(any(name in line for line in lines) for name in skipped)
    # the rest is evaluated and reported; the skips are in the notes
    assert summary["num_scenes"] == 2
    ev = summary["models"]["const-velocity"]
    assert ev["realism"]["num_scenes"] == 2 and ev["controllability"]["table1"]
    per_scene = json.loads((tmp_path / "out" / "realism_scenes.json").read_text())
    assert sorted(r["scene"] for r in per_scene["const-velocity"]) == ["s0", "s2"]
    assert any("skipped 3 scene(s)" in n and "mixed#1" in n for n in ev["notes"])
    assert "skipped 3" in (tmp_path / "out" / "summary.md").read_text()


def test_screening_api_and_errors(tmp_path: Path, make_many_agents_scene) -> None:
    data = _dataset(tmp_path, make_many_agents_scene)
    scenes, skipped = screened_dataset([data / "mixed"])
    assert [s.scenario_id for s in scenes] == ["s0", "s2", "s3"] and [s.name for s in skipped] == ["mixed#1"]
    assert skip_notes([]) == [] and "mixed#1" in skip_notes(skipped)[0]
    # a held-out split needs every source's size: an unopenable source is an error there, not a skip
    with pytest.raises(ProsimError, match="corrupt manifest"):
        screened_dataset([data], held_out=1)
    with pytest.raises(ProsimError, match="every scene of the dataset was skipped"):
        screened_dataset([data / "mixed"], max_scenes=4, max_sim_agents=1)
