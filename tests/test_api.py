"""The few-lines Python API (the snippet in docs/USAGE.md), run for real."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import prosim.api as ps
from prosim import policies
from prosim.errors import ConfigError, PromptValidationError, ProsimError
from prosim.sim import Rollout

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "USAGE.md"


def _doc_snippet(doc: Path = DOC) -> str:
    text = doc.read_text()
    block = text.split("<!-- api-snippet", 1)[1].split("```python", 1)[1].split("```", 1)[0]
    if ps.default_checkpoint() is None:  # no trained checkpoint installed yet: run the snippet on IDM
        block = block.replace('ps.simulator("default")', 'ps.simulator("idm")')
    return block


def test_usage_snippet_runs(tmp_path, monkeypatch):
    """The Python snippet of docs/USAGE.md, executed verbatim (in a temp dir)."""
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(_doc_snippet(), str(DOC), "exec"), ns)  # noqa: S102 - our own documentation
    scene, rollout, prompts = ns["scene"], ns["rollout"], ns["prompts"]
    assert rollout.position.shape[:2] == (1, 2)
    assert (tmp_path / "out.mp4").stat().st_size > 10_000
    assert Rollout.load(tmp_path / "out.npz").num_rollouts == 2
    i = 1  # "A1"
    assert [p.agent for p in prompts.agents] == [
        scene.agents.ids[i]
    ] and prompts.text == "<A_1> keeps its lane."
    p = prompts.agents[0]
    assert (p.goal.x, p.goal.y, p.goal.t) == (-24.0, 11.0, 4.0) and len(p.sketch.points) == 3
    assert [a.tag.value for a in p.actions] == ["KeepSpeed"]
    slot = int(np.flatnonzero(rollout.agent_index[0] == i)[0])
    traj = ps.trajectories(scene, rollout)
    np.testing.assert_allclose(traj.position[i, scene.current_index + 1 :], rollout.position[0, 0, slot])


def test_readme_snippet_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(_doc_snippet(ROOT / "README.md"), "README.md", "exec"), ns)  # noqa: S102 - our own README
    assert ns["rollout"].num_rollouts == 2 and (tmp_path / "out.mp4").stat().st_size > 10_000


def test_render_formats(tmp_path):
    scene = ps.load_scene("embedded#7")
    rollout = ps.simulator("const-velocity", future_steps=10).rollout([scene], None, num_rollouts=2, seed=0)
    small = {"figsize": (3.0, 3.0), "dpi": 60}
    gif = ps.render(scene, rollout, None, tmp_path / "out.gif", m=1, **small)
    strip = ps.render(scene, rollout, None, tmp_path / "out.png", **small)
    assert gif.stat().st_size > 2_000 and strip.stat().st_size > 2_000
    with pytest.raises(ProsimError, match="suffix"):
        ps.render(scene, rollout, None, tmp_path / "out.avi")


def test_agent_names_and_errors():
    scene = ps.load_scene("embedded#13")
    assert ps.agent_index(scene, "A3") == ps.agent_index(scene, "<A_3>") == ps.agent_index(scene, 3) == 3
    assert ps.agent_index(scene, "ego") == scene.sdc_index
    assert ps.agent_index(scene, scene.agents.ids[5]) == 5
    with pytest.raises(PromptValidationError, match="out of range"):
        ps.agent_index(scene, 10_000)
    with pytest.raises(PromptValidationError, match="unknown agent"):
        ps.agent_index(scene, "nobody")
    with pytest.raises(PromptValidationError, match="goal"):
        ps.prompts(scene, goals={1: (1.0,)})
    with pytest.raises(PromptValidationError, match="tag"):
        ps.prompts(scene, actions={1: [("Teleport", 0, 1)]})


def test_policies(monkeypatch, tmp_path):
    for name in ("idm", "const-velocity", "log-replay", "cv", "log"):
        _, info = ps.load_policy(name)
        assert not info.follows_prompts and "baseline" in info.label
    monkeypatch.setenv(ps.MODEL_ENV, str(tmp_path / "missing.safetensors"))
    with pytest.raises(ConfigError, match="PROSIM_MODEL"):
        ps.load_policy("default")
    monkeypatch.delenv(ps.MODEL_ENV)
    model, info = ps.load_policy("untrained", seed=1)
    assert "UNTRAINED" in info.label and info.follows_prompts
    ckpt = tmp_path / "m.safetensors"
    model.save(ckpt)
    monkeypatch.setenv(ps.MODEL_ENV, str(ckpt))
    _, info = ps.load_policy("default")
    assert info.kind == "checkpoint" and info.path == ckpt
    scene = ps.load_scene("embedded#7")
    sim = ps.simulator(str(ckpt), future_steps=10)
    r = (
        sim.rollout([scene], [ps.prompts(scene, text="<A_1> slows down.")], seed=0)
        if info.supports_text
        else sim.rollout(
            [scene], [ps.usable_prompts(ps.prompts(scene, text="<A_1> slows down."), info)], seed=0
        )
    )
    assert r.num_steps == 10
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    model.save(run_dir / "model.safetensors")
    assert ps.load_policy(str(run_dir))[1].path == run_dir / "model.safetensors"
    monkeypatch.setenv(ps.MODEL_ENV, str(run_dir))
    assert ps.default_checkpoint() == run_dir / "model.safetensors"
    monkeypatch.delenv(ps.MODEL_ENV)
    models = tmp_path / "assets_models"
    (models / "default").mkdir(parents=True)
    model.save(models / "default" / "model.safetensors")
    monkeypatch.setattr(policies, "models_dir", lambda: models)  # where the registry looks
    assert ps.default_checkpoint() == models / "default" / "model.safetensors"
    with pytest.raises(ConfigError, match="nor a checkpoint file"):
        ps.load_policy("no/such/file.safetensors")
