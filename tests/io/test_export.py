"""Scenario export (prosim.io.export, prosim.sim.as_scene, ``prosim export``): a rollout written as a WOMD
Scenario and as a ScenarioNet pickle reads back into the same scene arrays, and the ScenarioNet output passes
MetaDrive's own ScenarioDescription checks (metadrive-simulator installed by the test, without its assets)."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from prosim.cli import main
from prosim.errors import FormatError
from prosim.io.export import to_scenarionet, write_scenarionet, write_womd
from prosim.io.registry import load_scene
from prosim.scene import Scene
from prosim.sim import ConstantVelocity, SimConfig, Simulator
from prosim.sim.as_scene import rollout_scene

pytestmark = pytest.mark.data
SCEN = "motion_data_one_scenario.tfrecord"
METADRIVE = "metadrive-simulator==0.4.3"


@pytest.fixture(autouse=True)
def _one_thread(single_torch_thread):
    yield


@pytest.fixture(scope="module")
def womd_scene(womd_dir: Path) -> Scene:
    return load_scene(womd_dir / SCEN)


@pytest.fixture(scope="module")
def rolled(womd_scene: Scene):
    ro = Simulator(ConstantVelocity(), SimConfig()).rollout([womd_scene], num_rollouts=2, seed=0)
    return ro, rollout_scene(ro, 0, 1, womd_scene)


def assert_same_scene(a: Scene, b: Scene) -> None:
    """The arrays a reader gives back (source frame compared, float32 tolerance)."""
    assert a.scenario_id == b.scenario_id and a.agents.ids == b.agents.ids
    assert a.current_index == b.current_index and a.sdc_index == b.sdc_index and a.dt == pytest.approx(b.dt)
    np.testing.assert_array_equal(a.agents.valid, b.agents.valid)
    np.testing.assert_array_equal(a.agents.types, b.agents.types)
    oa, ob = np.asarray(a.frame.origin), np.asarray(b.frame.origin)
    va = a.agents.valid[..., None]
    np.testing.assert_allclose(
        np.where(va, a.agents.position + oa, 0), np.where(va, b.agents.position + ob, 0), atol=2e-3
    )
    np.testing.assert_allclose(a.agents.heading, b.agents.heading, atol=1e-5)
    np.testing.assert_allclose(a.agents.velocity, b.agents.velocity, atol=1e-4)
    np.testing.assert_allclose(a.agents.size, b.agents.size, atol=1e-5)
    np.testing.assert_array_equal(a.tracks_to_predict, b.tracks_to_predict)
    np.testing.assert_array_equal(a.objects_of_interest, b.objects_of_interest)
    assert a.map.num_features == b.map.num_features
    np.testing.assert_array_equal(a.map.feature_ids, b.map.feature_ids)
    np.testing.assert_array_equal(a.map.kinds, b.map.kinds)
    np.testing.assert_array_equal(a.map.subtypes, b.map.subtypes)
    np.testing.assert_array_equal(a.map.point_offsets, b.map.point_offsets)
    np.testing.assert_allclose(a.map.points + oa, b.map.points + ob, atol=2e-3)
    np.testing.assert_allclose(a.map.speed_limit, b.map.speed_limit, atol=1e-4, equal_nan=True)
    ea = sorted(map(tuple, np.c_[a.map.edges, a.map.edge_relations].tolist()))
    eb = sorted(map(tuple, np.c_[b.map.edges, b.map.edge_relations].tolist()))
    assert ea == eb
    np.testing.assert_array_equal(a.signals.lane_ids, b.signals.lane_ids)
    np.testing.assert_array_equal(a.signals.states, b.signals.states)
    np.testing.assert_allclose(a.signals.stop_points + oa, b.signals.stop_points + ob, atol=2e-3)


def test_rollout_scene_is_the_log_then_the_simulation(womd_scene: Scene, rolled) -> None:
    ro, sc = rolled
    ci = womd_scene.current_index
    assert sc.num_steps == ci + 1 + 80 and sc.frame.origin == womd_scene.frame.origin
    k = int(ro.sdc_slot[0])
    i = sc.agents.ids.index(womd_scene.sdc_id)
    np.testing.assert_allclose(
        sc.agents.position[i, : ci + 1], womd_scene.agents.position[womd_scene.sdc_index, : ci + 1]
    )
    np.testing.assert_allclose(sc.agents.position[i, ci + 1 :, :2], ro.position[0, 1, k], atol=1e-4)
    np.testing.assert_allclose(sc.agents.position[i, ci + 1 :, 2], ro.z[0, 1, k], atol=1e-4)
    assert sc.agents.valid[:, ci].sum() == womd_scene.agents.valid[:, ci].sum()
    # agents that only exist in the log's future are not in the simulated world
    late = [a for j, a in enumerate(womd_scene.agents.ids) if not womd_scene.agents.valid[j, : ci + 1].any()]
    assert late and not set(late) & set(sc.agents.ids)


def test_womd_export_reads_back_into_the_same_scene(rolled, tmp_path: Path) -> None:
    _, sc = rolled
    path = write_womd(sc, tmp_path / "r.tfrecord")
    back = load_scene(path)
    assert back.source.format == "womd"
    assert_same_scene(sc, back)


def test_scenarionet_export_reads_back_into_the_same_scene(rolled, tmp_path: Path) -> None:
    _, sc = rolled
    sd = to_scenarionet(sc, {"prompts": {"agents": [{"agent": "A1"}]}, "policy": "const-velocity"})
    single = write_scenarionet(sd, tmp_path / "one.pkl")
    assert_same_scene(sc, load_scene(single))
    ds = write_scenarionet(sd, tmp_path / "dataset")
    assert (
        ds.parent.joinpath("dataset_summary.pkl").is_file()
        and ds.parent.joinpath("dataset_mapping.pkl").is_file()
    )
    back = load_scene(tmp_path / "dataset")
    assert back.source.format == "scenarionet"
    assert_same_scene(sc, back)
    with open(single, "rb") as fh:
        raw = pickle.load(fh)
    assert raw["metadata"]["prosim"]["policy"] == "const-velocity"


def _metadrive_dir() -> Path:
    """metadrive-simulator (no dependencies, no assets) in a cache dir outside the shared environment."""
    root = Path(os.environ.get("PROSIM_METADRIVE_DIR", Path.home() / ".cache" / "prosim" / "metadrive-0.4.3"))
    if (root / "metadrive" / "scenario" / "scenario_description.py").is_file():
        return root
    cmd = [
        sys.executable,
        "-m",
        "pip",
        "install",
        "--quiet",
        "--no-deps",
        "--no-compile",
        "--target",
        str(root),
        METADRIVE,
    ]
    res = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=900)
    if res.returncode != 0:
        reason = f"could not install {METADRIVE}: {res.stderr.strip()[-300:]}"
        if os.environ.get("CI"):
            pytest.fail(reason)
        pytest.skip(reason)
    return root


# MetaDrive's package __init__ imports panda3d and pygame (and the engine fetches assets); its scenario
# description module needs neither, so it is loaded with the package's own files but without that __init__.
_CHECK = r"""
import importlib.util, pickle, sys, types
root = sys.argv[1]
pkg = types.ModuleType("metadrive"); pkg.__path__ = [root + "/metadrive"]; sys.modules["metadrive"] = pkg
utils = types.ModuleType("metadrive.utils"); utils.__path__ = [root + "/metadrive/utils"]
sys.modules["metadrive.utils"] = utils
from metadrive.scenario.scenario_description import ScenarioDescription as SD
from metadrive.type import MetaDriveType
for path in sys.argv[2:]:
    with open(path, "rb") as fh:
        data = pickle.load(fh)          # what metadrive.scenario.utils.read_scenario_data does
    SD.sanity_check(data, check_self_type=True, valid_check=True)
    sd = SD(data)
    ours = sd[SD.METADATA][SD.SUMMARY.OBJECT_SUMMARY]
    for k, v in sd[SD.TRACKS].items():  # prosim's summaries are MetaDrive's
        theirs = SD.get_object_summary(v, k)
        assert set(theirs) == set(ours[k]), (theirs, ours[k])
        for key, val in theirs.items():
            assert abs(val - ours[k][key]) < 1e-3 if isinstance(val, float) else val == ours[k][key], (k, key)
    assert sd.get_sdc_track()["type"] == MetaDriveType.VEHICLE
    summary = SD.get_number_summary(sd)
    objects = {k: SD.get_object_summary(v, k) for k, v in sd[SD.TRACKS].items()}
    assert all(MetaDriveType.is_lane(f["type"]) or f["type"] for f in sd[SD.MAP_FEATURES].values())
    print(path, "ok", summary[SD.SUMMARY.NUM_OBJECTS], summary[SD.SUMMARY.NUM_TRAFFIC_LIGHTS],
          round(SD.sdc_moving_dist(sd), 2), len(objects))
"""


def test_scenarionet_export_passes_metadrives_checks(rolled, tmp_path: Path) -> None:
    _, sc = rolled
    root = _metadrive_dir()
    path = write_scenarionet(to_scenarionet(sc, {"policy": "const-velocity"}), tmp_path / "x.pkl")
    res = subprocess.run(
        [sys.executable, "-c", _CHECK, str(root), str(path)],
        check=False,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    _, ok, n_obj, n_lights, sdc_dist, n_tracks = res.stdout.split()
    assert ok == "ok" and int(n_obj) == sc.num_agents == int(n_tracks)
    i = sc.sdc_index
    xy = (sc.agents.position[i] + np.asarray(sc.frame.origin, np.float32))[sc.agents.valid[i], :2].astype(
        np.float64
    )
    assert int(n_lights) == sc.signals.num_lanes
    assert float(sdc_dist) == pytest.approx(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum(), abs=0.01)
    # and a broken one fails them (the check can fail): an invalid step with a non-zero position
    bad = to_scenarionet(sc)
    tid = next(iter(bad["tracks"]))
    st = bad["tracks"][tid]["state"]
    st["position"][~st["valid"]] = 5.0 if (~st["valid"]).any() else st["position"][0]
    st["valid"][0] = False
    st["position"][0] = 5.0
    p2 = write_scenarionet(bad, tmp_path / "bad.pkl")
    res = subprocess.run(
        [sys.executable, "-c", _CHECK, str(root), str(p2)],
        check=False,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode != 0 and "Valid array mismatches" in res.stderr


def test_export_cli_and_bad_input(womd_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scene = str(womd_dir / SCEN)
    r = tmp_path / "r.npz"
    assert (
        main(["simulate", "--scene", scene, "--model", "const-velocity", "--rollouts", "2", "--out", str(r)])
        == 0
    )
    prompts = tmp_path / "p.json"
    sdc = load_scene(scene).sdc_id
    prompts.write_text(
        json.dumps({"version": "1.0", "agents": [{"agent": sdc, "goal": {"x": 10.0, "y": 0.0, "t": 4.0}}]})
    )
    assert (
        main(
            [
                "export",
                str(r),
                "--scene",
                scene,
                "--format",
                "scenarionet",
                "--out",
                str(tmp_path / "sn"),
                "--prompts",
                str(prompts),
                "--rollout-index",
                "1",
            ]
        )
        == 0
    )
    back = load_scene(tmp_path / "sn")
    assert back.num_steps == 91
    with open(next((tmp_path / "sn").glob("sd_*.pkl")), "rb") as fh:
        meta = pickle.load(fh)["metadata"]["prosim"]
    assert meta["rollout_index"] == 1 and meta["prompts"]["agents"][0]["goal"]["x"] == 10.0
    assert (
        main(["export", str(r), "--scene", scene, "--format", "womd", "--out", str(tmp_path / "w.tfrecord")])
        == 0
    )
    assert load_scene(tmp_path / "w.tfrecord").num_steps == 91
    capsys.readouterr()
    # a rollout of another scene: one line naming the file and both scenarios, nothing written
    other = str(womd_dir / "womd_scenario_input.tfrecord")
    out = tmp_path / "nope.tfrecord"
    assert main(["export", str(r), "--scene", other, "--format", "womd", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "r.npz" in err and "637f20cafde22ff8" in err and not out.exists()
    assert main(["export", str(r), "--scene", scene, "--format", "womd", "--out", str(out), "-m", "5"]) == 2
    assert "rollout index 5 outside the rollout's 2 rollouts" in capsys.readouterr().err and not out.exists()
    assert not list(tmp_path.glob(".*.tmp"))


def test_rollout_of_another_scene_is_refused(womd_dir: Path, rolled) -> None:
    ro, _ = rolled
    other = load_scene(womd_dir / "womd_scenario_input.tfrecord")
    with pytest.raises(FormatError, match="the rollout is of scenario '637f20cafde22ff8'"):
        rollout_scene(ro, 0, 0, other, where="r.npz")
