"""Shared fixtures. Real scenes are read from ``PROSIM_TEST_DATA`` (default ``../shared/data``).

Tests that need them use the ``data_root`` fixture: they skip with a reason when the data is absent,
except under CI (``CI=true``), where missing data is an error.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from prosim.utils.data import test_data_root


def _require(path: Path) -> Path:
    if not path.exists():
        reason = f"real test data not found at {path} (set PROSIM_TEST_DATA)"
        if os.environ.get("CI"):
            pytest.fail(reason + " -- CI must not skip data tests")
        pytest.skip(reason)
    return path


@pytest.fixture(scope="session")
def data_root() -> Path:
    return _require(test_data_root())


@pytest.fixture(scope="session")
def womd_dir(data_root: Path) -> Path:
    return _require(data_root / "womd")


@pytest.fixture(scope="session")
def demo_cache_dir(data_root: Path) -> Path:
    return _require(data_root / "prosim_demo" / "trajdata_cache")


@pytest.fixture(scope="session")
def womd_corpus_archive(data_root: Path) -> Path:
    """The 252-scene real WOMD corpus archive (``womd_json_corpus/womd_json_corpus.tar.xz``)."""
    return _require(data_root / "womd_json_corpus" / "womd_json_corpus.tar.xz")


@pytest.fixture
def single_torch_thread():
    """Run a test with one torch thread: tiny tensors, and OpenMP busy-waiting with 2 threads on a
    shared 2-core machine can make them an order of magnitude slower."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def many_agents_scene(num_agents: int = 300, context_agents: int = 0, scenario_id: str = "many-agents"):
    """A synthetic scene with ``num_agents`` vehicles valid at every step (so all are simulated): rows of 30
    cars 10 m apart on parallel straight lanes 3.5 m apart, each logged at 8 m/s along +x; agent 0 is the SDC.
    ``context_agents`` more are valid only at steps 0-4 (log context, not simulated)."""
    import numpy as np

    from prosim.scene import AgentType, MapBuilder, MapFeatureKind, SceneSource, make_scene

    n, t, ci = num_agents + context_agents, 91, 10
    k = np.arange(n)
    row, col = k // 30, k % 30
    time = (np.arange(t) - ci) * 0.1
    pos = np.zeros((n, t, 3))
    pos[..., 0] = (10.0 * col - 150.0)[:, None] + 8.0 * time[None, :]
    pos[..., 1] = (3.5 * row)[:, None]
    vel = np.zeros((n, t, 2))
    vel[..., 0] = 8.0
    valid = np.ones((n, t), bool)
    valid[num_agents:, 5:] = False
    mb = MapBuilder()
    xs = np.arange(-200.0, 600.0, 2.0)
    for r in range(int(row.max()) + 1):
        mb.add(
            100 + r,
            MapFeatureKind.LANE,
            np.stack([xs, np.full_like(xs, 3.5 * r)], 1),
            subtype=2,
            speed_limit=15.0,
        )
    for fid, y in ((10, -1.75), (11, 3.5 * int(row.max()) + 1.75)):
        mb.add(fid, MapFeatureKind.ROAD_EDGE, np.stack([xs, np.full_like(xs, y)], 1), subtype=1)
    return make_scene(
        scenario_id=scenario_id,
        agent_ids=[f"car{i}" for i in range(n)],
        agent_types=np.full(n, int(AgentType.VEHICLE)),
        position=pos,
        heading=np.zeros((n, t)),
        velocity=vel,
        size=np.tile([4.5, 2.0, 1.6], (n, 1)),
        valid=valid,
        current_index=ci,
        sdc_index=0,
        source=SceneSource("synthetic", "tests"),
        frame_name="test",
        map_builder=mb,
        tracks_to_predict=[0, num_agents - 1],
    )


@pytest.fixture
def make_many_agents_scene():
    """The :func:`many_agents_scene` factory."""
    return many_agents_scene


# ----------------------------------------------------------------- tiny models for the prompt-change tests
def _tiny_model(seed: int = 0, zero_residual: bool = True, replan_every: int = 10, **config):
    import torch

    from prosim.model import ProSimModel
    from prosim.model.synthetic import tiny_model_config

    torch.manual_seed(seed)
    model = ProSimModel(tiny_model_config(replan_every=replan_every, **config)).eval()
    if not zero_residual:
        return model
    with torch.no_grad():  # zero residual: the plan mean is the constant-velocity prior
        last = model.policy.head[-1]
        last.weight.zero_()
        last.bias.zero_()
        last.bias[-(model.policy.modes * model.config.horizon * 6) :].view(-1, 6)[:, 3:] = -2.0
    return model


def _goal_seeking(model):
    """Wrap ``model.policy.forward``: agents with a goal in the re-plan prompts move straight at it
    (arriving at the goal time), plus the Policy's own sampled noise; the rest keep the model's plan.
    The policy token still enters through a small term, so a changed token would show."""
    import torch

    inner = model.policy.forward

    def forward(pi, step, pos, heading, velocity, *rest, **options):
        out = inner(pi, step, pos, heading, velocity, *rest, **options)
        prompts = rest[-1]
        k = out.trajectory.shape[2]
        j = torch.arange(1, k + 1, dtype=pos.dtype).view(1, 1, k, 1)
        traj = out.trajectory.clone()
        traj[..., :2] = traj[..., :2] + 1e-3 * pi[..., None, :2]  # the token matters
        if prompts is not None and prompts.goal is not None:
            dt = model.config.dt
            steps_left = ((prompts.goal[..., 2] - float(step) * dt) / dt).clamp_min(1.0)  # [B', A]
            frac = (j / steps_left[..., None, None]).clamp(max=1.0)  # arrive at the goal time, then hold
            target = pos.unsqueeze(-2) + frac * (prompts.goal[..., None, :2] - pos.unsqueeze(-2))
            cv = pos.unsqueeze(-2) + j * (velocity * dt).unsqueeze(-2)
            seek = out.trajectory[..., :2] + (target - cv)  # keeps the Policy's sampled noise
            g = prompts.goal_mask[..., None, None]
            traj[..., :2] = torch.where(g, seek, traj[..., :2])
        out.trajectory = traj
        return out

    model.policy.forward = forward
    return model


@pytest.fixture
def tiny_prompt_model():
    """Factory ``(goal_seeking=False, zero_residual=True, seed=0, replan_every=10, **config) -> ProSimModel``: a
    tiny untrained model whose head residual is zero (the plan mean is the constant-velocity prior, the
    plan noise small); with ``goal_seeking`` its Policy also steers every agent with a goal in the
    re-plan prompts straight at it (a scripted stand-in for a model that follows goals). ``config``: more
    :class:`prosim.model.ModelConfig` fields."""

    def make(
        goal_seeking: bool = False,
        zero_residual: bool = True,
        seed: int = 0,
        replan_every: int = 10,
        **config,
    ):
        model = _tiny_model(seed, zero_residual, replan_every, **config)
        return _goal_seeking(model) if goal_seeking else model

    return make
