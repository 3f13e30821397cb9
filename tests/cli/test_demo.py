"""``prosim demo``: runs from a clean directory, writes a non-empty video, strip, prompts and rollout."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import imageio.v3 as iio
import numpy as np
import pytest

import prosim.api as ps
from prosim.cli import main
from prosim.cli.commands.demo import demo_prompts
from prosim.prompts import load_prompts
from prosim.sim import Rollout


def test_demo_prompts_use_every_modality():
    scene = ps.load_scene("embedded#0")
    p = demo_prompts(scene)
    assert sum(a.goal is not None for a in p.agents) >= 1
    assert sum(a.sketch is not None for a in p.agents) >= 1
    assert sum(len(a.actions) > 0 for a in p.agents) >= 1
    assert p.text and "<A_" in p.text
    prompted = {a.agent for a in p.agents} | {
        scene.agents.ids[int(i)] for i in p.text_agent_indices() if i is not None
    }
    assert len(prompted) == 4


@pytest.mark.slow
def test_demo_writes_video_and_strip(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "PROSIM_MODEL"}
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "prosim.cli", "demo", "--out", str(tmp_path / "out")],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    wall = time.perf_counter() - t0
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "out"
    video, strip = out / "demo.mp4", out / "demo_strip.png"
    assert str(video) in proc.stdout and str(strip) in proc.stdout
    assert video.stat().st_size > 20_000 and strip.stat().st_size > 20_000
    import imageio.v2 as imageio

    reader = imageio.get_reader(video)
    frames = [f for f in reader]
    reader.close()
    assert len(frames) == 81 and frames[0].ndim == 3
    assert not np.array_equal(frames[0], frames[-1])  # the agents moved
    img = iio.imread(strip)
    assert img.shape[1] > 3 * img.shape[0]  # a strip of several frames
    rollout = Rollout.load(out / "rollout.npz")
    assert rollout.position.shape[3] == 80 and rollout.valid.any()
    prompts = load_prompts(out / "prompts.json")
    assert prompts.text and len(prompts.agents) == 3
    # the policy is named honestly in the output
    assert "policy:" in proc.stdout and ("IDM baseline" in proc.stdout or "ProSim" in proc.stdout)
    assert wall < 120, wall


def test_demo_bad_model_is_one_line_error(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--model", "no-such-model"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "field model" in err
