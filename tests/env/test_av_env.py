"""The AV-under-test Gymnasium env: check_env, determinism, closed-loop reaction to the ego, info."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import prosim.api as ps
from prosim.env import ActionMode, EnvConfig, ProsimAVEnv
from prosim.errors import ConfigError
from prosim.scene import AgentType
from prosim.synth.embedded import embedded_scenes


def find_follower(scene, max_gap: float = 30.0) -> int | None:
    """The nearest moving vehicle right behind the SDC in its lane (ego frame: -gap < x < 0, |y| < 1.5 m,
    heading within 0.3 rad), at the current step; None if there is none."""
    ci, ag, s = scene.current_index, scene.agents, scene.sdc_index
    d = ag.position[:, ci, :2] - ag.position[s, ci, :2]
    h = ag.heading[s, ci]
    x = d[:, 0] * np.cos(h) + d[:, 1] * np.sin(h)
    y = -d[:, 0] * np.sin(h) + d[:, 1] * np.cos(h)
    dh = np.abs((ag.heading[:, ci] - h + np.pi) % (2 * np.pi) - np.pi)
    moving = np.linalg.norm(ag.velocity[:, ci, :2], axis=-1) > 1.0
    ok = ag.valid[:, ci] & (x < 0) & (x > -max_gap) & (np.abs(y) < 1.5) & (dh < 0.3) & moving
    ok &= ag.types == int(AgentType.VEHICLE)
    ok[s] = False
    cand = np.flatnonzero(ok)
    return int(cand[np.argmax(x[cand])]) if len(cand) else None


@pytest.fixture(scope="module")
def case():
    """An embedded scene where a vehicle follows the SDC (embedded#13, a T-junction, when it has one)."""
    n = len(embedded_scenes())
    for i in [13, *range(n)]:
        scene = ps.load_scene(f"embedded#{i}")
        f = find_follower(scene)
        if f is not None:
            return scene, scene.agents.ids[f]
    pytest.fail("no embedded scene has a vehicle following the SDC")


@pytest.fixture(scope="module")
def scene(case):
    return case[0]


@pytest.fixture(scope="module")
def follower(case):
    return case[1]


@pytest.mark.filterwarnings("ignore:.*(infinity|symmetric and normalized).*:UserWarning")
@pytest.mark.parametrize("mode", [ActionMode.BICYCLE, ActionMode.POSE])
def test_check_env(scene, mode):
    env = ProsimAVEnv(scene, config=EnvConfig(action=mode, episode_steps=15))
    check_env(env, skip_render_check=True)


def test_gym_make(scene):
    env = gym.make("prosim/AV-v0", scenes=scene, config=EnvConfig(episode_steps=5))
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert info["step"] == 0 and not info["collision"]


def _episode(scene, accel: float, seed: int = 0, steps: int = 80, policy: str = "idm"):
    env = ProsimAVEnv(scene, config=EnvConfig(policy=policy, episode_steps=steps))
    obs, info = env.reset(seed=seed)
    infos, rewards, done = [info], [], False
    while not done:
        obs, reward, term, trunc, info = env.step(np.array([accel, 0.0], np.float32))
        assert env.observation_space.contains(obs)
        infos.append(info)
        rewards.append(reward)
        done = term or trunc
    return env.rollout(), infos, rewards


def _travel(rollout, slot: int) -> float:
    p = rollout.position[0, 0, slot]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=-1).sum())


def _check_follower_reacts_to_braking_ego(scene, follower, policy: str) -> None:
    normal, info_n, _ = _episode(scene, 0.0, policy=policy)
    braking, info_b, _ = _episode(scene, -8.0, policy=policy)
    ids = list(normal.agent_ids[0])
    f, sdc = ids.index(follower), int(normal.sdc_slot[0])
    assert _travel(braking, sdc) < 0.2 * _travel(normal, sdc)  # the ego really stopped
    assert not np.allclose(normal.position[0, 0, f], braking.position[0, 0, f], atol=0.5)
    assert _travel(braking, f) < _travel(normal, f) - 3.0  # the follower slowed down for it
    assert not info_b[-1]["collision"]  # ... and did not run into it
    # agents far from the ego are not affected by its braking within the episode's first step
    assert np.allclose(normal.position[0, 0, :, 0], braking.position[0, 0, :, 0], atol=1e-4)
    assert info_n[-1]["goal_progress"] > info_b[-1]["goal_progress"]


def test_follower_reacts_to_braking_ego(scene, follower):
    """The env feeds the ego's state to the other agents at every re-plan (IDM as the reactive reference)."""
    _check_follower_reacts_to_braking_ego(scene, follower, "idm")


def test_the_shipped_model_follower_reacts_to_braking_ego(scene, follower):
    """The shipped model's follower keeps driving behind a cruising ego and slows down behind a braking one
    (the weights before the unprompted rounds stayed stopped behind the slow vehicle ahead either way)."""
    _check_follower_reacts_to_braking_ego(scene, follower, "default")


def test_reset_is_deterministic(scene):
    a, infos_a, rew_a = _episode(scene, 0.5, seed=3, steps=20)
    b, infos_b, rew_b = _episode(scene, 0.5, seed=3, steps=20)
    np.testing.assert_array_equal(a.position, b.position)
    assert rew_a == rew_b and infos_a[-1] == infos_b[-1]


def test_observation_is_ego_frame(scene, follower):
    env = ProsimAVEnv(scene, config=EnvConfig(episode_steps=3))
    obs, _ = env.reset(seed=0)
    n = int(obs["agents_mask"].sum())
    assert n > 0 and obs["agents_mask"][:n].all() and not obs["agents_mask"][n:].any()
    assert np.all(obs["agents"][n:] == 0)
    d = np.linalg.norm(obs["agents"][:n, :2], axis=-1)
    assert np.all(np.diff(d) >= -1e-4)  # nearest first
    st = env.state
    sdc = int(st.batch.sdc_slot[0])
    pose = st.current_pose()[0].numpy()
    # the follower sits behind the ego: negative x in the ego frame, small |y|
    slot = int(np.flatnonzero(st.batch.agent_index[0].numpy() == scene.agents.index_of(follower))[0])
    c, s = np.cos(pose[sdc, 2]), np.sin(pose[sdc, 2])
    dx, dy = pose[slot, :2] - pose[sdc, :2]
    local = np.array([dx * c + dy * s, -dx * s + dy * c])
    row = int(np.argmin(np.linalg.norm(obs["agents"][:n, :2] - local, axis=-1)))
    np.testing.assert_allclose(obs["agents"][row, :2], local, atol=1e-3)
    assert local[0] < 0 and abs(local[1]) < 3.0
    assert obs["map_mask"].any() and (obs["map_type"][obs["map_mask"].any(1) == 1] > 0).all()
    assert obs["ego"][0] > 0  # moving at the start


def test_collision_and_offroad_reported(scene, follower):
    env = ProsimAVEnv(scene, config=EnvConfig(policy="idm", action=ActionMode.POSE, episode_steps=40))
    env.reset(seed=0)
    collided, offroad = False, False
    for _ in range(40):  # drive backwards into the follower
        _, _, _, _, info = env.step(np.array([-1.0, 0.0, 0.0], np.float32))
        collided |= info["collision"]
        if collided:
            assert info["collided_with"] == [follower]
            break
    assert collided
    env.reset(seed=0)
    for _ in range(20):
        _, _, _, _, info = env.step(np.array([0.0, 2.0, 0.0], np.float32))
        offroad |= info["offroad"]
    assert offroad


def test_bad_action_and_config(scene):
    env = ProsimAVEnv(scene, config=EnvConfig(episode_steps=2))
    env.reset(seed=0)
    with pytest.raises(ConfigError, match="action"):
        env.step(np.array([1.0, 0.0, 0.0]))
    with pytest.raises(ConfigError, match="action"):
        EnvConfig(action="teleport")
    with pytest.raises(ConfigError, match="episode_steps"):
        EnvConfig(episode_steps=0)


def test_prompts_reach_the_policy(scene, follower):
    """With a model policy, a goal prompt for another agent changes that agent's plan (closed loop)."""
    import torch

    from prosim.model import ModelConfig, ProSimModel

    torch.manual_seed(0)
    model = ProSimModel(ModelConfig(hidden_dim=32, encoder_layers=1, replan_every=5)).eval()
    i = scene.agents.index_of(follower)
    p = ps.prompts(
        scene, goals={i: (scene.agents.position[i, 10, 0] + 30.0, scene.agents.position[i, 10, 1], 3.0)}
    )
    out = []
    for prompts in (None, p):
        env = ProsimAVEnv(
            scene, prompts=prompts, config=EnvConfig(episode_steps=10, replan_every=5), policy=model
        )
        env.reset(seed=0)
        for _ in range(10):
            env.step(np.array([0.0, 0.0], np.float32))
        out.append(env.rollout().position[0, 0])
    assert not np.allclose(out[0], out[1])


def test_render_rgb_array(scene):
    env = ProsimAVEnv(scene, config=EnvConfig(episode_steps=3), render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.array([0.0, 0.0], np.float32))
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8 and img.std() > 5
    assert ProsimAVEnv(scene, config=EnvConfig(episode_steps=3)).render() is None
