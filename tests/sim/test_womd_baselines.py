"""Baselines on a real WOMD scenario (read through the data fixtures)."""

from __future__ import annotations

import numpy as np
import pytest

from prosim.io.registry import open_source
from prosim.sim import IDM, ConstantVelocity, LogReplay, Rollout, Simulator

pytestmark = pytest.mark.data


@pytest.fixture(scope="module")
def womd_scene(womd_dir):
    return open_source(womd_dir / "motion_data_one_scenario.tfrecord").load(0)


def _overlapping_agents(ro: Rollout) -> float:
    """Fraction of (rollout, agent) pairs whose centre comes within 0.8 x the mean width of another."""
    p, v, w = ro.position[0], ro.valid[0], ro.agent_size[0, :, 1]
    d = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1)
    hit = (d < 0.4 * (w[:, None] + w[None, :])[None, :, :, None]) & v[:, :, None] & v[:, None]
    hit &= ~np.eye(p.shape[1], dtype=bool)[None, :, :, None]
    return float(hit.any(-1).any(-1)[:, ro.agent_mask[0]].mean())


def test_log_replay_is_exact_on_womd(womd_scene, tmp_path):
    scene = womd_scene
    ro = Simulator(LogReplay()).rollout([scene], num_rollouts=2)
    ro.check_scenes([scene])  # every agent valid at the current step is simulated
    idx = ro.agent_index[0]
    ok = idx >= 0
    c = scene.current_index
    gt = scene.agents.position[idx[ok], c + 1 : c + 81]
    gv = scene.agents.valid[idx[ok], c + 1 : c + 81] & scene.agents.valid[idx[ok], c][:, None]
    np.testing.assert_array_equal(ro.valid[0, 0][ok], gv)
    np.testing.assert_allclose(
        np.where(gv[..., None], ro.position[0, 0][ok], 0), np.where(gv[..., None], gt[..., :2], 0), atol=1e-5
    )
    np.testing.assert_allclose(np.where(gv, ro.z[0, 0][ok], 0), np.where(gv, gt[..., 2], 0), atol=1e-5)
    assert ro.scenario_ids[0] == scene.scenario_id
    back = Rollout.load(ro.save(tmp_path / "womd.npz"))
    back.check_scenes([scene])


def test_idm_and_constant_velocity_on_womd(womd_scene):
    scene = womd_scene
    cv = Simulator(ConstantVelocity()).rollout([scene], num_rollouts=1)
    idm = Simulator(IDM()).rollout([scene], num_rollouts=4, seed=0)
    for ro in (cv, idm):
        assert np.isfinite(ro.position).all() and np.isfinite(ro.velocity).all()
        alive = ro.agent_mask[0] & ro.valid[0, 0, :, 0]
        assert ro.valid[0][:, alive].all()
    speed = np.linalg.norm(idm.velocity[0], axis=-1)
    assert speed.max() < 30.0
    assert _overlapping_agents(idm) < _overlapping_agents(cv)
    assert _overlapping_agents(idm) <= 0.02
