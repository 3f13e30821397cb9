"""``prosim simulate``: the rollout file round-trips; bad prompts and agents are one-line errors (exit 2)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import prosim.api as ps
from prosim.cli import main
from prosim.cli.commands.demo import pick_agents
from prosim.prompts import save_prompts
from prosim.sim import IDM, Rollout, SimConfig, Simulator


@pytest.fixture(scope="module")
def scene():
    return ps.load_scene("embedded#13")


def test_simulate_roundtrip_matches_python_api(tmp_path, capsys, scene):
    out, video = tmp_path / "r.npz", tmp_path / "r.mp4"
    i = pick_agents(scene)[0]
    goal = scene.agents.position[i, scene.current_index + 40, :2]
    prompts = ps.prompts(
        scene, goals={scene.agents.ids[i]: (*goal, 4.0)}, actions={i: [("KeepSpeed", 0.0, 3.0)]}
    )
    save_prompts(prompts, tmp_path / "p.json")
    assert (
        main(
            [
                "simulate",
                "--scene",
                "embedded#13",
                "--prompts",
                str(tmp_path / "p.json"),
                "--model",
                "idm",
                "--rollouts",
                "2",
                "--seed",
                "5",
                "--steps",
                "40",
                "--out",
                str(out),
                "--video",
                str(video),
            ]
        )
        == 0
    )
    assert str(out) in capsys.readouterr().out
    r = Rollout.load(out)
    assert r.position.shape[:2] == (1, 2) and r.num_steps == 40 and r.seed == 5
    assert str(r.scenario_ids[0]) == scene.scenario_id
    r.check_scenes([scene])
    direct = Simulator(IDM(), SimConfig(future_steps=40)).rollout([scene], [prompts], num_rollouts=2, seed=5)
    np.testing.assert_array_equal(r.position, direct.position)
    np.testing.assert_array_equal(r.valid, direct.valid)
    assert video.stat().st_size > 10_000
    r.save(tmp_path / "again.npz")  # and saves back identically
    again = Rollout.load(tmp_path / "again.npz")
    for k in ("position", "heading", "velocity", "valid", "agent_ids", "controller"):
        np.testing.assert_array_equal(getattr(again, k), getattr(r, k))


@pytest.mark.parametrize(
    "edit,field",
    [
        (lambda d: d["agents"][0].update(agent="ghost"), "agents[0].agent"),
        (lambda d: d["agents"][0]["goal"].update(t=12.0), "agents[0].goal.t"),
        (
            lambda d: d["agents"][0].update(actions=[{"tag": "Moonwalk", "t_start": 0, "t_end": 1}]),
            "agents[0].actions[0].tag",
        ),
        (lambda d: d.update(text="<A_500> stops."), "text"),
    ],
)
def test_simulate_bad_prompt_is_one_line_error(tmp_path, capsys, scene, edit, field):
    d = {
        "version": "1.0",
        "agents": [
            {"agent": scene.agents.ids[pick_agents(scene)[0]], "goal": {"x": 1.0, "y": 2.0, "t": 4.0}}
        ],
    }
    edit(d)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(d))
    code = main(
        [
            "simulate",
            "--scene",
            "embedded#13",
            "--prompts",
            str(path),
            "--model",
            "idm",
            "--out",
            str(tmp_path / "r.npz"),
        ]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0, err
    assert f"field {field}" in err and str(path) in err
    assert not (tmp_path / "r.npz").exists()


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--model", "nonsense"], "field model"),
        (["--rollouts", "0"], "field rollouts"),
        (["--out", "r.txt"], "field out"),
        (["--scene", "embedded#99"], "out of range"),
    ],
)
def test_simulate_bad_arguments(tmp_path, capsys, args, needle):
    base = {"--scene": "embedded#13", "--model": "idm", "--out": str(tmp_path / "r.npz")}
    for k, v in zip(args[::2], args[1::2]):
        base[k] = v
    code = main(["simulate", *[x for kv in base.items() for x in kv]])
    err = capsys.readouterr().err.strip()
    assert code == 2 and needle in err and err.count("\n") == 0, err


def test_simulate_untrained_model_is_labelled(tmp_path, capsys):
    assert (
        main(
            [
                "simulate",
                "--scene",
                "embedded#7",
                "--model",
                "untrained",
                "--steps",
                "20",
                "--out",
                str(tmp_path / "u.npz"),
            ]
        )
        == 0
    )
    assert "UNTRAINED" in capsys.readouterr().out
    assert Rollout.load(tmp_path / "u.npz").num_steps == 20


def test_simulate_real_womd_by_scenario_id_log_replay(tmp_path, capsys, womd_dir):
    """A real WOMD Scenario addressed as PATH#scenario_id; log replay reproduces the logged future."""
    from prosim.io import open_source

    path = womd_dir / "motion_data_one_scenario.tfrecord"
    scene = open_source(path).load(0)
    out = tmp_path / "womd.npz"
    assert (
        main(
            ["simulate", "--scene", f"{path}#{scene.scenario_id}", "--model", "log-replay", "--out", str(out)]
        )
        == 0
    )
    r = Rollout.load(out)
    assert str(r.scenario_ids[0]) == scene.scenario_id
    r.check_scenes([scene])
    ci = scene.current_index
    idx = r.agent_index[0]
    live = (idx >= 0) & scene.agents.valid[np.maximum(idx, 0), ci]
    log_pos = scene.agents.position[idx[live]][:, ci + 1 : ci + 81, :2]
    log_ok = scene.agents.valid[idx[live]][:, ci + 1 : ci + 81]
    np.testing.assert_array_equal(r.valid[0, 0, live], log_ok)
    np.testing.assert_allclose(r.position[0, 0, live][log_ok], log_pos[log_ok], atol=1e-4)


def test_simulate_runs_a_shipped_scenario_file_as_it_is(tmp_path, capsys):
    from pathlib import Path

    scenario = Path(__file__).resolve().parents[2] / "examples" / "scenarios" / "hard_brake_lead.json"
    out = tmp_path / "r.npz"
    assert main(["simulate", "--prompts", str(scenario), "--out", str(out), "--steps", "30"]) == 0
    text = capsys.readouterr().out
    assert "trigger 'lead brakes hard' took effect at 1 s" in text
    assert Rollout.load(out).scenario_ids[0] == "sumo-s2024-j000013-tjunction-w0"
    # without --scene a prompt file must name its scene
    (tmp_path / "p.json").write_text(json.dumps({"agents": []}))
    assert main(["simulate", "--prompts", str(tmp_path / "p.json"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "p.json" in err and "field scene" in err and err.count("\n") == 0
    assert main(["simulate", "--out", str(out)]) == 2
    assert "field scene" in capsys.readouterr().err


def test_simulate_says_which_sentences_the_grammar_read(tmp_path, capsys, scene):
    """The shipped model reads text through the sentence grammar too; simulate names the sentences it did not
    read as tags (they reach the model through its text module only)."""
    i = pick_agents(scene)[0]
    template = f"<A{i}> keeps its lane during the whole scene."
    free = f"please make <A{i}> do a little dance"
    prompts = ps.prompts(scene, text=f"{template}\n{free}")
    save_prompts(prompts, tmp_path / "p.json")
    args = ["simulate", "--scene", "embedded#13", "--prompts", str(tmp_path / "p.json"), "--steps", "20"]
    assert main([*args, "--out", str(tmp_path / "r.npz")]) == 0
    out = capsys.readouterr().out
    assert "text: 1 of 2 sentence(s) read as tags by the sentence grammar" in out and repr(free) in out
    from prosim.cli.commands.simulate import _text_reading_line

    # a model that reads text through its text module alone (the paper's design)
    assert "read by the model's text module only" in _text_reading_line(None)


@pytest.mark.parametrize(
    ("flags", "expected"), [([], None), (["--no-forward-only"], False), (["--forward-only"], True)]
)
def test_simulate_hands_the_rule_flags_to_the_simulator(tmp_path, monkeypatch, flags, expected):
    """``--[no-]forward-only`` (like the guard flags) overrides the model's own setting; absent, it is left to it."""
    import prosim.sim

    seen = {}
    real = prosim.sim.Simulator

    def spy(policy, config):
        seen["config"] = config
        return real(policy, config)

    monkeypatch.setattr(prosim.sim, "Simulator", spy)  # ``run`` imports it from prosim.sim when called
    argv = [
        "simulate",
        "--scene",
        "embedded#13",
        "--model",
        "const-velocity",
        "--out",
        str(tmp_path / "r.npz"),
    ]
    assert main(argv + flags + ["--no-collision-guard"]) == 0
    assert seen["config"].forward_only is expected and seen["config"].collision_guard is False
