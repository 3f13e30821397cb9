"""Real GPUDrive / Nocturne files no earlier test had seen (issue 13, item 10): Nocturne-layout
files without an SDC, and GPUDrive files whose metadata indexes the original (longer) WOMD track
list. Both evaluate with a vehicle SDC, every valid vehicle, and their real scenario ids."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from prosim.eval.realism import prepare_tracks
from prosim.io import open_source
from prosim.scene import AgentType

VEHICLE = int(AgentType.VEHICLE)


@pytest.fixture(scope="module")
def womd_json(data_root: Path) -> Path:
    d = data_root / "womd_json"
    if not d.is_dir():
        pytest.fail(f"{d} missing") if __import__("os").environ.get("CI") else pytest.skip(f"{d} missing")
    return d


def _nocturne_files(folder: Path) -> list[Path]:
    return [p for p in sorted(folder.glob("*.json")) if "metadata" not in json.loads(p.read_text())]


def _check_evaluation(scene) -> np.ndarray:
    ci = scene.current_index
    ag = scene.agents
    assert ag.types[scene.sdc_index] == VEHICLE and ag.valid[scene.sdc_index, ci]
    vehicles = [i for i in range(scene.num_agents) if ag.types[i] == VEHICLE and ag.valid[i, ci]]
    assert scene.tracks_to_predict.tolist() == vehicles
    tracks = prepare_tracks(scene)
    evaluated = tracks.sim_index[tracks.eval_slots]
    assert sorted(evaluated.tolist()) == vehicles  # every valid vehicle, no pedestrian alone
    return evaluated


def test_nocturne_layout_files(womd_json: Path) -> None:
    files = _nocturne_files(womd_json)
    assert len(files) == 4
    for path in files:
        d = json.loads(path.read_text())
        scene = open_source(path).load(0)
        assert scene.scenario_id == (d.get("scenario_id") or d["name"].removesuffix(".json"))
        _check_evaluation(scene)
        ag = scene.agents
        if (ag.valid.all(axis=1) & (ag.types == VEHICLE)).any():
            assert ag.valid[scene.sdc_index].all()  # documented: a vehicle valid over the whole log
    ids = {open_source(p).load(0).scenario_id for p in files}
    assert {
        "tfrecord-00060-of-01000_450",
        "tfrecord-00097-of-01000_35",
        "6ece5198f531a353",
        "ab2a72c63f8fd589",
    } == ids


def _quirk_copy(src: Path, out: Path, dropped: int = 30) -> dict:
    """A GPUDrive file as the quirky exports look: metadata indexes the original WOMD track list,
    ``dropped`` tracks longer than ``objects`` (the SDC index past the end, as in the audit's file)."""
    d = json.loads(src.read_text())
    meta = d["metadata"]
    meta["sdc_track_index"] = len(d["objects"]) + dropped
    for t in meta["tracks_to_predict"]:
        t["track_index"] += dropped
    out.write_text(json.dumps(d))
    return d


def test_files_indexing_the_original_track_list(womd_json: Path, tmp_path: Path) -> None:
    n = 0
    for src in sorted(womd_json.glob("womd_*.json")):
        original = json.loads(src.read_text())
        if "metadata" not in original:
            continue
        path = tmp_path / src.name
        _quirk_copy(src, path)
        scene = open_source(path).load(0)
        assert scene.scenario_id == original["scenario_id"]
        # GPUDrive puts the SDC last: the real SDC is found again
        assert scene.agents.ids[scene.sdc_index] == str(
            original["objects"][original["metadata"]["sdc_track_index"]]["id"]
        )
        _check_evaluation(scene)
        n += 1
    assert n == 8


def test_inspect_directory_skips_non_scene_json(womd_json: Path, tmp_path: Path, capsys) -> None:
    from prosim.cli import main

    folder = tmp_path / "scenes"
    folder.mkdir()
    for src in _nocturne_files(womd_json)[:2]:
        (folder / src.name).write_bytes(src.read_bytes())
    (folder / "eval_results.json").write_text(json.dumps({"name": "eval", "metrics": {"ade": 1.0}}))
    (folder / "notes.json").write_text("[1, 2, 3]")
    assert main(["inspect", str(folder)]) == 0
    out = capsys.readouterr()
    text = out.out + out.err
    assert "eval_results.json" in text and "skipped" in text.lower()
    assert "tfrecord-00060-of-01000_450" in text or "2 scenes" in text or "scenes: 2" in text
