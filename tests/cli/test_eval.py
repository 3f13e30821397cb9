"""``prosim eval``: the baseline table on real WOMD scenes (acceptance), JSON on stdout, output files, errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from prosim.cli import main

BASELINES = "log-replay,const-velocity,idm"


@pytest.fixture(scope="module")
def womd_run(womd_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path, str]:
    """One CLI run: the three baselines on the real WOMD scenario, M = 4, the Table 1 conditions at 50 %
    (kept small: the numbers in docs/EVALUATION.md use M = 32, all conditions and 25/50/75/100 %)."""
    out = tmp_path_factory.mktemp("eval_womd")
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(
            [
                "eval",
                "--model",
                BASELINES,
                "--data",
                str(womd_dir / "motion_data_one_scenario.tfrecord"),
                "--rollouts",
                "4",
                "--conditions",
                "table1",
                "--prompts",
                "50",
                "--out",
                str(out),
                "--json",
                "--no-progress",
            ]
        )
    assert rc == 0
    text = buf.getvalue()
    return json.loads(text), out, text


@pytest.mark.data
@pytest.mark.slow
def test_baseline_table_on_real_womd(womd_run) -> None:
    summary, out, stdout = womd_run
    assert stdout.count("\n") == 1 and stdout.startswith("{")  # one JSON object and nothing else
    assert summary["num_scenes"] == 1 and summary["data_label"] == "womd"
    models = summary["models"]
    assert list(models) == ["log-replay", "const-velocity", "idm"]
    real = {m: models[m]["realism"] for m in ("log-replay", "const-velocity", "idm")}
    lr, cv, idm = real["log-replay"], real["const-velocity"], real["idm"]
    # log replay is at the top on every feature; constant velocity is clearly below it
    for feat, v in lr["likelihoods"].items():
        assert v >= max(cv["likelihoods"][feat], idm["likelihoods"][feat]) - 1e-6, feat
    assert lr["metametric"] > cv["metametric"] + 0.3
    assert lr["metametric"] > idm["metametric"] > cv["metametric"]
    for bucket in ("kinematic", "interactive", "map_based"):
        assert lr["buckets"][bucket] > cv["buckets"][bucket] + 0.1, bucket
    assert lr["min_ade"] == 0.0 and cv["min_ade"] > 0.5
    assert lr["metametric"] == pytest.approx(0.807, abs=0.01)  # 0.8070 at M = 32 (tests/eval/test_realism.py)
    # controllability: baselines ignore prompts -> % Gain exactly 0; log replay's is undefined
    for name in ("const-velocity", "idm"):
        ctrl = models[name]["controllability"]
        assert ctrl["ade"]["none"] > 0.5
        assert all(r["gain_percent"] == pytest.approx(0.0, abs=1e-9) for r in ctrl["table1"])
        assert ctrl["prompt_quantity"] is None  # one ratio: no ablation
        assert ctrl["prompt_following"]["goal"]["goal"]["n"] > 0
    assert all(r["gain_percent"] is None for r in models["log-replay"]["controllability"]["table1"])
    # runtime
    for name in ("log-replay", "const-velocity", "idm"):
        rt = models[name]["runtime"]["total"]
        assert rt["scenes_per_s"] > 0 and rt["agent_steps_per_s"] > 0
    # the table rows are ordered as asked and the files are there
    assert [r["model"] for r in summary["realism_table"]][:3] == ["log-replay", "const-velocity", "idm"]
    for name in ("summary.json", "summary.md", "realism_scenes.json", "realism.png", "gain_idm.png"):
        assert (out / name).stat().st_size > 0, name
    assert (out / "realism.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "summary.md").read_text()
    assert "| log-replay | womd | 1 | 4 |" in md and "paper Table 2 (WOSAC 2024 test)" in md
    assert "Table 1: realism and controllability (idm, womd, 50% of prompts" in md
    assert "Agent-steps/s" in md
    assert json.loads((out / "summary.json").read_text()) == summary
    per_scene = json.loads((out / "realism_scenes.json").read_text())
    assert per_scene["idm"][0]["scenario_id"] == "637f20cafde22ff8"
    assert not list(out.glob(".*.tmp"))  # atomic writes leave no temporaries


def _err(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err
    return err


@pytest.mark.data
def test_corrupt_or_mismatched_rollout_files_are_one_line_errors(
    womd_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from prosim.io import open_source
    from prosim.sim import ConstantVelocity, Rollout, Simulator

    data = str(womd_dir / "motion_data_one_scenario.tfrecord")
    bad = tmp_path / "broken.npz"
    bad.write_bytes(b"\x00" * 64)
    err = _err(capsys, ["eval", "--rollout-file", str(bad), "--data", data, "--out", str(tmp_path / "o")])
    assert "broken.npz" in err and "rollout" in err
    # one agent valid at the current step removed: the agent count no longer matches the scene
    scene = open_source(data).load(0)
    ro = Simulator(ConstantVelocity()).rollout([scene], num_rollouts=1)
    fields = {
        k: np.array(getattr(ro, k))
        for k in (
            "position",
            "heading",
            "velocity",
            "z",
            "valid",
            "agent_ids",
            "agent_index",
            "agent_type",
            "agent_size",
            "agent_mask",
            "controller",
            "sdc_slot",
            "scenario_ids",
            "origin",
            "current_index",
        )
    }
    live = np.flatnonzero(fields["valid"][0, 0, :, 0])
    drop = int(live[-1])
    fields["agent_mask"][0, drop] = False
    fields["valid"][0, :, drop] = False
    fields["agent_ids"][0, drop] = ""
    path = Rollout(**fields, dt=ro.dt).save(tmp_path / "fewer.npz")
    err = _err(capsys, ["eval", "--rollout-file", str(path), "--data", data, "--out", str(tmp_path / "o")])
    assert "fewer.npz" in err and "agents valid at the current step" in err
    assert not (tmp_path / "o" / "summary.json").exists()


@pytest.mark.data
def test_a_submission_for_other_scenarios_is_a_one_line_error(
    womd_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sub = womd_dir / "sim_agents_test_submission.binproto"  # scenario 637f20cafde22ff8 only
    err = _err(
        capsys,
        [
            "eval",
            "--submission",
            str(sub),
            "--data",
            str(womd_dir / "womd_scenario_input.tfrecord"),
            "--out",
            str(tmp_path / "o"),
            "--no-controllability",
        ],
    )
    assert "sim_agents_test_submission.binproto" in err and "637f20cafde22ff8" in err


def test_bad_arguments_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _err(capsys, ["eval", "--model", "nonsense", "--data", str(tmp_path), "--out", str(tmp_path / "o")])
    assert "nonsense" in err and "--model" in err
    err = _err(capsys, ["eval", "--data", str(tmp_path), "--out", str(tmp_path / "o")])
    assert "nothing to evaluate" in err
    err = _err(
        capsys,
        [
            "eval",
            "--model",
            "idm",
            "--prompts",
            "0,50",
            "--data",
            str(tmp_path),
            "--out",
            str(tmp_path / "o"),
        ],
    )
    assert "--prompts" in err
    err = _err(
        capsys,
        [
            "eval",
            "--model",
            "idm",
            "--data",
            str(tmp_path / "missing.tfrecord"),
            "--out",
            str(tmp_path / "o"),
        ],
    )
    assert "missing.tfrecord" in err
    ckpt = tmp_path / "fake.safetensors"
    ckpt.write_bytes(b"not a checkpoint")
    err = _err(capsys, ["eval", "--model", str(ckpt), "--data", str(tmp_path), "--out", str(tmp_path / "o")])
    assert "fake.safetensors" in err


def test_threads_sets_the_torch_threads_before_anything_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import torch

    err = _err(
        capsys,
        ["eval", "--threads", "0", "--model", "idm", "--data", str(tmp_path), "--out", str(tmp_path / "o")],
    )
    assert "--threads" in err and ">= 1" in err
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        err = _err(capsys, ["eval", "--threads", "1", "--data", str(tmp_path), "--out", str(tmp_path / "o")])
        assert "nothing to evaluate" in err and torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_help_lists_the_options(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as ex:
        main(["eval", "--help"])
    assert ex.value.code == 0
    text = capsys.readouterr().out
    for opt in (
        "--model",
        "--data",
        "--prompts",
        "--rollouts",
        "--max-scenes",
        "--out",
        "--json",
        "--seed",
        "--no-realism",
        "--no-controllability",
        "--rollout-file",
        "--held-out",
        "--workers",
        "log-replay",
        "const-velocity",
        "idm",
    ):
        assert opt in text, opt
