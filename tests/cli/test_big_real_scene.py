"""A real WOMD scene with more than 128 agents valid at the current step (141: tfrecord-00079-of-01000_207 of
``womd_json_corpus``): ``prosim simulate`` and ``prosim eval`` simulate every one of them with the shipped model."""

from __future__ import annotations

import contextlib
import io
import json
import lzma
import tarfile
from pathlib import Path

import numpy as np
import pytest

from prosim.cli import main
from prosim.sim import Rollout

MEMBER = "womd_json_corpus/tfrecord-00079-of-01000_207.json"  # 36th of the archive's 252 files: a short read


@pytest.fixture(scope="module")
def big_scene(womd_corpus_archive: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The scene, streamed out of the corpus archive into a temporary folder (never into the repo)."""
    archive = womd_corpus_archive
    out = tmp_path_factory.mktemp("big_scene") / Path(MEMBER).name
    with lzma.open(archive) as xz, tarfile.open(fileobj=xz, mode="r|") as tar:
        for member in tar:
            if member.name == MEMBER:
                out.write_bytes(tar.extractfile(member).read())
                break
    assert out.is_file(), f"{MEMBER} is not in {archive}"
    return out


@pytest.mark.data
@pytest.mark.slow
def test_simulate_and_eval_every_agent_of_a_141_agent_scene(big_scene: Path, tmp_path: Path, capsys) -> None:
    import prosim.api as ps
    from prosim.labels import LabelConfig, label_scene
    from prosim.prompts import ScenePrompts, save_prompts

    scene = ps.load_scene(big_scene)
    live = np.flatnonzero(scene.agents.valid[:, scene.current_index])
    assert len(live) == 141
    # prompts of all four types, the text naming agents past 128 first (the default model reads 48 text tokens)
    full = label_scene(scene, LabelConfig(seed=0))
    agents = tuple(a for a in full.agents if scene.agents.index_of(a.agent) in set(live.tolist()))[:20]
    prompts = ScenePrompts(
        scenario_id=scene.scenario_id,
        agents=agents,
        text=f"<A_{live[-1]}> yields to <ego> . <A_{live[-2]}> slows down .",
    ).validate_for(scene)
    assert any(a.goal for a in agents) and any(a.sketch for a in agents) and any(a.actions for a in agents)
    save_prompts(prompts, tmp_path / "p.json")
    assert (
        main(
            [
                "simulate",
                "--scene",
                str(big_scene),
                "--prompts",
                str(tmp_path / "p.json"),
                "--model",
                "default",
                "--out",
                str(tmp_path / "r.npz"),
            ]
        )
        == 0
    )
    assert "141 of 141 agents valid at the current step simulated" in capsys.readouterr().out
    ro = Rollout.load(tmp_path / "r.npz")
    assert set(live.tolist()) <= set(ro.agent_index[0].tolist())
    slots = np.flatnonzero(np.isin(ro.agent_index[0], live))
    assert ro.valid[0, 0, slots].all()

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(
            [
                "eval",
                "--model",
                "prosim",
                "--data",
                str(big_scene),
                "--rollouts",
                "2",
                "--conditions",
                "table1",
                "--out",
                str(tmp_path / "eval"),
                "--json",
                "--no-progress",
            ]
        )
    assert rc == 0
    summary = json.loads(buf.getvalue())
    (ev,) = summary["models"].values()  # the shipped checkpoint ("default-model")
    assert summary["num_scenes"] == 1 and not summary["skipped_scenes"]
    assert ev["realism"]["num_scenes"] == 1 and np.isfinite(ev["realism"]["metametric"])
    rows = {r["condition"]: r for r in ev["controllability"]["table1"]}
    assert {"goal", "sketch", "action", "text"} <= set(rows)
    assert all(r["ade"] is not None and np.isfinite(r["ade"]) for r in rows.values())
