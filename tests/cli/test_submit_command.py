"""``prosim submit`` on the real WOMD scenario and ``prosim eval --submission`` of what it wrote; one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from prosim.cli import main

SCEN = "motion_data_one_scenario.tfrecord"
HEAD = [
    "--account-name",
    "me@lab.org",
    "--method-name",
    "prosim-test",
    "--authors",
    "A. One,B. Two",
    "--affiliation",
    "Lab",
    "--no-progress",
]


@pytest.fixture(autouse=True)
def _one_thread(single_torch_thread):
    yield


@pytest.mark.data
def test_submit_then_eval_submission_matches_eval_model(
    womd_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = str(womd_dir / SCEN)
    out = tmp_path / "sub"
    assert (
        main(["submit", "--model", "const-velocity", "--data", data, "--out", str(out), "-M", "4", *HEAD])
        == 0
    )
    text = capsys.readouterr().out
    assert "1 scenarios x 4 rollouts in 1 shards" in text and "submission.tar.gz" in text
    from prosim.io.womd_proto import read_submission

    msg = read_submission(out / "submission.binproto-00000-of-00001")
    assert list(msg.authors) == ["A. One", "B. Two"] and msg.num_model_parameters == "0"
    assert not msg.uses_public_model_pretraining and msg.acknowledge_complies_with_closed_loop_requirement
    sr = msg.scenario_rollouts[0]
    assert sr.scenario_id == "637f20cafde22ff8" and len(sr.joint_scenes) == 4
    assert all(len(t.center_x) == 80 for js in sr.joint_scenes for t in js.simulated_trajectories)
    for target in (out, out / "submission.tar.gz"):
        assert (
            main(
                [
                    "eval",
                    "--data",
                    data,
                    "--submission",
                    str(target),
                    "--model",
                    "const-velocity",
                    "-M",
                    "4",
                    "--no-controllability",
                    "--json",
                    "--no-progress",
                    "--out",
                    str(tmp_path / "ev"),
                ]
            )
            == 0
        )
        models = json.loads(capsys.readouterr().out)["models"]
        sub = next(v for k, v in models.items() if k.startswith("submission-"))["realism"]
        mem = models["const-velocity"]["realism"]
        assert sub["metametric"] == pytest.approx(mem["metametric"], abs=1e-6)
        assert sub["num_rollouts"] == 4


@pytest.mark.data
def test_bad_input_is_one_line(womd_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = str(womd_dir / SCEN)
    out = tmp_path / "sub"
    bad_head = [h if h != "me@lab.org" else "me" for h in HEAD]
    assert (
        main(["submit", "--model", "const-velocity", "--data", data, "--out", str(out), "-M", "2", *bad_head])
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--account-name" in err and not out.exists()
    assert main(["submit", "--model", "nope", "--data", data, "--out", str(out), *HEAD]) == 2
    assert "--model" in capsys.readouterr().err and not out.exists()
    # a partial submission directory
    assert (
        main(["submit", "--model", "const-velocity", "--data", data, "--out", str(out), "-M", "2", *HEAD])
        == 0
    )
    capsys.readouterr()
    (out / "submission.binproto-00000-of-00001").rename(out / "submission.binproto-00000-of-00002")
    assert (
        main(
            [
                "eval",
                "--data",
                data,
                "--submission",
                str(out),
                "--no-controllability",
                "--no-progress",
                "--out",
                str(tmp_path / "ev"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(out) in err and "submission.binproto-00001-of-00002" in err
    # resuming with other settings names the setting; nothing is rewritten
    (out / "submission.binproto-00000-of-00002").rename(out / "submission.binproto-00000-of-00001")
    before = (out / "submission.binproto-00000-of-00001").read_bytes()
    assert (
        main(["submit", "--model", "const-velocity", "--data", data, "--out", str(out), "-M", "3", *HEAD])
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "config.rollouts" in err
    assert (out / "submission.binproto-00000-of-00001").read_bytes() == before
    # a submission of another scenario
    other = str(womd_dir / "womd_scenario_input.tfrecord")
    assert (
        main(
            [
                "eval",
                "--data",
                other,
                "--submission",
                str(out),
                "--no-controllability",
                "--no-progress",
                "--out",
                str(tmp_path / "ev2"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "637f20cafde22ff8" in err and str(out) in err
