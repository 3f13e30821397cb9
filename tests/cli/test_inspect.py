"""``prosim inspect``: JSON output parsed and checked against counts taken from the raw files."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pyarrow.compute as pc
import pytest
from pyarrow import feather

from prosim.cli import main

_KINDS = ("lane", "road_line", "road_edge", "crosswalk", "speed_bump", "driveway", "stop_sign")
_WOMD_TYPE = {1: "vehicle", 2: "pedestrian", 3: "cyclist"}  # others (0 unset, 4 other) -> other


def _inspect_json(capsys: pytest.CaptureFixture[str], *args: str) -> list[dict]:
    assert main(["inspect", "--json", *args]) == 0
    out = capsys.readouterr().out
    return [json.loads(line) for line in out.splitlines() if line.strip()]


def _raw_womd_counts(path: Path) -> list[dict]:
    """Counts read straight from the Scenario protos (no prosim loader involved)."""
    from prosim.io.tfrecord import iter_records
    from prosim.io.womd_proto import parse_scenario

    out = []
    for data in iter_records(path):
        sc = parse_scenario(data)
        types = Counter(_WOMD_TYPE.get(int(t.object_type), "other") for t in sc.tracks)
        kinds = Counter(f.WhichOneof("feature_data") for f in sc.map_features)
        lanes_with_states = {s.lane for dms in sc.dynamic_map_states for s in dms.lane_states if s.state != 0}
        out.append(
            {
                "scenario_id": sc.scenario_id,
                "num_agents": len(sc.tracks),
                "agents_by_type": {k: types.get(k, 0) for k in ("vehicle", "pedestrian", "cyclist", "other")},
                "num_steps": len(sc.timestamps_seconds),
                "current_index": sc.current_time_index,
                "sdc_id": str(sc.tracks[sc.sdc_track_index].id),
                "map_features": {k: kinds.get(k, 0) for k in _KINDS},
                "lanes_with_signal_states": len(lanes_with_states),
            }
        )
    return out


@pytest.mark.data
@pytest.mark.parametrize("name", ["motion_data_one_scenario.tfrecord", "womd_scenario_input.tfrecord"])
def test_inspect_womd_counts_match_raw_protos(capsys, womd_dir: Path, name: str) -> None:
    path = womd_dir / name
    records = _inspect_json(capsys, str(path))
    raw = _raw_womd_counts(path)
    assert len(records) == len(raw) == 1
    for rec, want in zip(records, raw):
        assert rec["format"] == "womd" and rec["reader"] == "womd" and rec["dt"] == pytest.approx(0.1)
        for key, value in want.items():
            assert rec[key] == value, key


@pytest.mark.data
def test_inspect_demo_counts_match_feather_rows(capsys, demo_cache_dir: Path) -> None:
    from prosim.io import trajdata_proto as tp

    records = _inspect_json(capsys, str(demo_cache_dir))
    assert len(records) == 16
    env = demo_cache_dir / "waymo_train"
    seen = set()
    for rec in records:
        scene_dir = Path(rec["path"])
        assert scene_dir.parent == env
        seen.add(scene_dir.name)
        agents = feather.read_table(scene_dir / "agent_data_dt0.10.feather", columns=["agent_id", "scene_ts"])
        assert rec["num_agents"] == len(pc.unique(agents.column("agent_id")))
        assert sum(rec["agents_by_type"].values()) == rec["num_agents"]
        assert rec["num_steps"] == pc.max(agents.column("scene_ts")).as_py() + 1 == 91
        assert rec["scenario_id"] is None and rec["format"] == "trajdata" and rec["sdc_id"] == "ego"
        vm = tp.VectorizedMap()
        vm.ParseFromString((env / "maps" / f"waymo_train_{scene_dir.name.split('_')[1]}.pb").read_bytes())
        kinds = Counter(e.WhichOneof("element_data") for e in vm.elements)
        assert rec["map_features"]["lane"] == kinds["road_lane"]
        assert rec["map_features"]["crosswalk"] == kinds["ped_crosswalk"]
        tls = feather.read_table(scene_dir / "tls_data_dt0.10.feather")
        known = tls.filter(pc.not_equal(tls.column("status"), 0))
        assert rec["lanes_with_signal_states"] == len(pc.unique(known.column("lane_id")))
    assert seen == {f"scene_{i}" for i in range(16)}


@pytest.mark.data
def test_inspect_every_shared_dir_prints_one_line_per_scene(capsys, data_root: Path) -> None:
    dirs = [
        str(data_root / d)
        for d in ("womd", "prosim_demo", "scenarionet", "gpudrive_json", "av2")
        if (data_root / d).exists()
    ]
    records = _inspect_json(capsys, *dirs)
    assert len(records) >= 3 + 16
    for rec in records:
        assert set(rec) >= {
            "scenario_id",
            "format",
            "num_agents",
            "agents_by_type",
            "num_steps",
            "dt",
            "current_index",
            "sdc_id",
            "map_features",
            "lanes_with_signal_states",
        }
        assert rec["num_agents"] == sum(rec["agents_by_type"].values())
    womd = [r for r in records if Path(r["source"]).parent == data_root / "womd"]
    assert main(["inspect", str(data_root / "womd")]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[:3] == ["SCENARIO_ID", "FORMAT", "AGENTS"]
    assert len(table) == len(womd) + 2 and table[-1] == f"{len(womd)} scenes"
    assert [line.split()[0] for line in table[1:-1]] == [r["scenario_id"] for r in womd]


@pytest.mark.data
def test_inspect_native_cache_matches_source(capsys, womd_dir: Path, tmp_path: Path) -> None:
    src = womd_dir / "motion_data_one_scenario.tfrecord"
    direct = _inspect_json(capsys, str(src))
    assert main(["convert", str(src), "--out", str(tmp_path / "c"), "--no-progress"]) == 0
    capsys.readouterr()
    cached = _inspect_json(capsys, str(tmp_path / "c"))
    assert [r["reader"] for r in cached] == ["prosim"]
    strip = lambda r: {k: v for k, v in r.items() if k not in ("source", "reader")}
    assert [strip(r) for r in cached] == [strip(r) for r in direct]


def test_inspect_synthetic_cache_table_and_json(capsys, tmp_path: Path) -> None:
    import numpy as np

    from prosim.io.cache import CacheWriter
    from prosim.scene import MapBuilder, MapFeatureKind, SceneSource, make_scene

    mb = MapBuilder()
    mb.add(1, MapFeatureKind.LANE, np.array([[0.0, 0.0], [10.0, 0.0]]))
    mb.add(2, MapFeatureKind.STOP_SIGN, np.array([[5.0, 1.0]]))
    scene = make_scene(
        scenario_id=None,
        agent_ids=["a", "b"],
        agent_types=np.array([1, 2]),
        position=np.zeros((2, 5, 2)),
        heading=np.zeros((2, 5)),
        velocity=np.zeros((2, 5, 2)),
        size=np.ones((2, 3)),
        valid=np.ones((2, 5), bool),
        current_index=2,
        sdc_index=1,
        source=SceneSource("synthetic", "mem"),
        frame_name="x",
        map_builder=mb,
        incomplete=["no signals"],
    )
    with CacheWriter(tmp_path / "c") as w:
        w.add(scene)
    (rec,) = _inspect_json(capsys, str(tmp_path / "c"))
    assert rec["scenario_id"] is None and rec["sdc_id"] == "b" and rec["num_steps"] == 5
    assert rec["agents_by_type"] == {"vehicle": 1, "pedestrian": 1, "cyclist": 0, "other": 0}
    assert rec["map_features"]["lane"] == 1 and rec["map_features"]["stop_sign"] == 1
    assert rec["incomplete"] == ["no signals"]
    assert main(["inspect", str(tmp_path / "c")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].split()[:3] == ["-", "synthetic", "2"] and "INCOMPLETE: no signals" in lines[1]


def test_inspect_table_left_aligns_text_columns_whatever_they_look_like(capsys, tmp_path: Path) -> None:
    import numpy as np

    from prosim.io.cache import CacheWriter
    from prosim.scene import MapBuilder, MapFeatureKind, SceneSource, make_scene

    # a hex id that starts with a digit, next to a longer id; a numeric SDC id next to a longer one
    want = [("1c365f15b70ebdbf", ["7", "b"], "7"), ("scene-with-a-longer-id-0", ["a", "ego"], "ego")]
    with CacheWriter(tmp_path / "c") as w:
        for sid, ids, sdc in want:
            mb = MapBuilder()
            mb.add(1, MapFeatureKind.LANE, np.array([[0.0, 0.0], [10.0, 0.0]]))
            w.add(
                make_scene(
                    scenario_id=sid,
                    agent_ids=ids,
                    agent_types=np.array([1, 2]),
                    position=np.zeros((2, 5, 2)),
                    heading=np.zeros((2, 5)),
                    velocity=np.zeros((2, 5, 2)),
                    size=np.ones((2, 3)),
                    valid=np.ones((2, 5), bool),
                    current_index=2,
                    sdc_index=ids.index(sdc),
                    source=SceneSource("synthetic", "mem"),
                    frame_name="x",
                    map_builder=mb,
                )
            )
    assert main(["inspect", str(tmp_path / "c")]) == 0
    header, *rows, total = capsys.readouterr().out.splitlines()
    assert total == "2 scenes" and len(rows) == 2
    for line, (sid, _, sdc) in zip(rows, want):
        # text columns start where their header starts ...
        assert line.startswith(sid + " ")
        assert line[header.index("FORMAT") :].startswith("synthetic ")
        assert line[header.index("SDC") :].startswith(sdc + " ")
        # ... numbers end where their header ends
        end = header.index("AGENTS") + len("AGENTS")
        assert line[:end].endswith(" 2") and line[end] == " "
        end = header.index("LANE") + len("LANE")
        assert line[:end].endswith(" 1") and line[end] == " "


def test_inspect_errors_exit_2_with_one_line(capsys, tmp_path: Path) -> None:
    bad = tmp_path / "notes.txt"
    bad.write_text("hello")
    for args in (
        ["inspect", str(bad)],
        ["inspect", str(tmp_path / "missing.tfrecord")],
        ["inspect", "--format", "nosuch", str(bad)],
    ):
        assert main(args) == 2
        cap = capsys.readouterr()
        assert cap.out == ""
        lines = cap.err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in cap.err
        assert lines[0].startswith("prosim inspect: error: ") and str(tmp_path) in lines[0]
    proc = subprocess.run(
        [sys.executable, "-m", "prosim", "inspect", str(bad)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and proc.stdout == ""
    proc = subprocess.run(
        [sys.executable, "-m", "prosim", "--debug", "inspect", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode != 0 and "Traceback" in proc.stderr


def test_inspect_help() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "prosim", "inspect", "--help"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0 and "--json" in proc.stdout and "scenario_id" in proc.stdout
