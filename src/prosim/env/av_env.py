"""The AV-under-test Gymnasium environment: your policy drives the SDC among promptable prosim agents.

:class:`ProsimAVEnv` wraps :class:`prosim.sim.Simulator` step by step. The SDC is an EXTERNAL agent
moved by the action; every other agent valid at the scene's current step is driven by prosim (a
ProSim checkpoint or a baseline such as IDM, re-planned every ``replan_every`` steps), and observes
the SDC at every re-plan, so it reacts to it in closed loop. Prompts (``ScenePrompts``) condition the
prosim agents, e.g. ``text="<A4> cuts in front of <ego>."`` or a goal for ``<A4>`` ahead of the ego.

Actions (:class:`ActionMode`):

* ``BICYCLE`` (default): ``[accel m/s^2, steer rad]`` through the kinematic bicycle model
  (:mod:`prosim.sim.kinematics`, wheelbase = 0.6 x SDC length, limits from ``EnvConfig.limits``).
* ``POSE``: ``[dx, dy, dheading]`` the next pose relative to the current one, in the ego frame
  (metres, radians), applied directly (speed = travelled distance / dt).

Observation (a ``Dict``; everything in the **ego frame**: origin at the SDC's current position,
x along its heading, y to its left; metres, m/s, radians):

==================  ================  =======  ====================================================
key                 shape             dtype    meaning
==================  ================  =======  ====================================================
``ego``             ``[6]``           float32  speed, length, width, goal x, goal y, goal progress
``agents``          ``[N, 9]``        float32  x, y, cos h, sin h, vx, vy, length, width, type
``agents_mask``     ``[N]``           int8     1 for a real agent row (nearest first, within radius)
``map``             ``[S, P, 2]``     float32  map segment points (lanes, lines, edges, crosswalks)
``map_mask``        ``[S, P]``        int8     1 for a real point
``map_type``        ``[S]``           int64    :class:`prosim.batch.MapTokenType` id (0 padding)
==================  ================  =======  ====================================================

``N = EnvConfig.max_agents``, ``S = EnvConfig.max_map_segments``, ``P`` =
``BatchConfig.segment_points`` (20). Padding rows are zeros. ``type`` is the
:class:`prosim.scene.AgentType` value.

``info``: ``collision`` (bool, the SDC box overlaps another agent's box now), ``collided_with``
(agent ids), ``offroad`` (bool, the SDC centre is more than ``offroad_distance`` m from every lane
centreline), ``goal_distance`` (m, to the SDC's logged final position), ``goal_progress``
(``1 - goal_distance / initial goal_distance``, clipped to [0, 1]), ``step``, ``scenario_id``,
``prompt_events`` (the prompt changes so far: ``{"source", "name", "step"}`` per schedule entry that
took effect and per trigger that fired; see :class:`prosim.prompts.Trigger`).

Scenarios: a prompt file that names its scene and scripts the other agents with triggers (conditions on
distances, times to collision, time and speeds of named agents, ``ego`` included) loads with
:meth:`ProsimAVEnv.from_scenario`; ``examples/scenarios/`` has a cut-in, a hard-braking lead, a
pedestrian crossing and an unprotected left turn.

Reward: metres of progress towards the goal this step, minus ``collision_penalty`` when colliding
and ``offroad_penalty`` when off-road. ``terminated``: goal reached (within ``goal_radius``) or,
with ``terminate_on_collision``, a collision. ``truncated``: ``episode_steps`` steps done.

``reset(seed=s)`` is deterministic: the same seed gives the same scene choice and the same prosim
agents (their sampling draws only from a torch generator seeded from ``s``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from prosim.batch import BatchConfig
from prosim.config import check_ints
from prosim.errors import ConfigError
from prosim.geometry import boxes_overlap
from prosim.scene import MapFeatureKind, Scene
from prosim.sim import Controller, SimConfig, Simulator
from prosim.sim.kinematics import BicycleLimits, bicycle_step

AGENT_FEATURES = ("x", "y", "cos_heading", "sin_heading", "vx", "vy", "length", "width", "type")
EGO_FEATURES = ("speed", "length", "width", "goal_x", "goal_y", "goal_progress")


class ActionMode(str, Enum):
    """How the action moves the SDC (see the module docstring)."""

    BICYCLE = "bicycle"
    POSE = "pose"


@dataclass(frozen=True)
class EnvConfig:
    """Settings of :class:`ProsimAVEnv`.

    Attributes:
        policy: who drives the other agents: any spec of the policy registry (:mod:`prosim.policies`): a
            checkpoint path or run directory, ``"default"`` / ``"prosim"``, ``"untrained"``, or a baseline
            name (``"idm"``, ``"const-velocity"``, ``"log-replay"``). Default: the shipped checkpoint, so
            that a scenario's prompts and triggers are followed (the baselines ignore prompts).
            Ignored when a policy object is passed to the env.
        action: :class:`ActionMode`.
        episode_steps: steps per episode (at most 80 at 10 Hz with the default SimConfig).
        replan_every: prosim agents re-plan every this many steps (reaction time = up to this x dt). The
            default is the shipped checkpoint's own interval (10 steps, 1 s). At 5, an interval it never
            trained at, the car behind the ego of embedded#13 drove 29.7 m in 8 s, against 19.7 m at 10
            (IDM: 19.9 m).
        max_agents: ``N`` observed agents (nearest to the SDC).
        max_map_segments: ``S`` observed map segments (nearest to the SDC).
        obs_radius: metres; agents and map beyond it are not observed.
        offroad_distance: metres from the nearest lane centreline beyond which the SDC is off-road.
        goal_radius: metres; the episode terminates when the SDC is this close to its goal.
        collision_penalty / offroad_penalty: reward terms (per step).
        terminate_on_collision: end the episode at the first collision.
        limits: bicycle-model control limits (``BICYCLE``); ``POSE`` actions are bounded by
            ``max_pose_delta`` ``(dx, dy, dheading)``.
        device: torch device of the simulation.
    """

    policy: str = "default"
    action: ActionMode = ActionMode.BICYCLE
    episode_steps: int = 80
    replan_every: int = 10
    max_agents: int = 32
    max_map_segments: int = 64
    obs_radius: float = 80.0
    offroad_distance: float = 3.0
    goal_radius: float = 2.0
    collision_penalty: float = 10.0
    offroad_penalty: float = 1.0
    terminate_on_collision: bool = False
    limits: BicycleLimits = field(default_factory=BicycleLimits)
    max_pose_delta: tuple[float, float, float] = (5.0, 2.0, 0.5)
    device: str = "cpu"

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "action", ActionMode(self.action))
        except ValueError:
            raise ConfigError(
                f"unknown action mode {self.action!r}; expected one of {[m.value for m in ActionMode]}",
                field="EnvConfig.action",
            ) from None
        check_ints(self, ("episode_steps", "replan_every", "max_agents", "max_map_segments"))
        for name in ("obs_radius", "offroad_distance", "goal_radius"):
            if not float(getattr(self, name)) > 0:
                raise ConfigError(
                    f"expected a positive number, got {getattr(self, name)!r}", field=f"EnvConfig.{name}"
                )


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from point ``p [2]`` to segments ``a, b [K, 2]``: ``[K]``."""
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-9), 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * ab - p, axis=-1)


class ProsimAVEnv(gym.Env):
    """Gymnasium environment: the SDC is driven by the action, everyone else by prosim.

    Args:
        scenes: one scene, a list of scenes (``reset`` picks one with its seed), or a scene spec
            string (``prosim.api.load_scene``, e.g. ``"embedded#13"``).
        prompts: None, one ``ScenePrompts`` (single scene) or a list aligned with ``scenes``.
        config: :class:`EnvConfig`.
        policy: a :class:`prosim.sim.RolloutPolicy` object (overrides ``config.policy``).

    Observation, action, reward and ``info`` are documented in the module docstring.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        scenes: Scene | Sequence[Scene] | str,
        prompts: Any | Sequence[Any] | None = None,
        config: EnvConfig = EnvConfig(),
        policy: Any | None = None,
        render_mode: str | None = None,
    ) -> None:
        import prosim.api as ps

        if isinstance(scenes, str):
            scenes = [ps.load_scene(scenes)]
        elif isinstance(scenes, Scene):
            scenes = [scenes]
        self.scenes: list[Scene] = list(scenes)
        if not self.scenes:
            raise ConfigError("the env needs at least one scene", field="scenes")
        if prompts is None or not isinstance(prompts, (list, tuple)):
            prompts = [prompts] + [None] * (len(self.scenes) - 1)
        if len(prompts) != len(self.scenes):
            raise ConfigError(f"got {len(prompts)} prompts for {len(self.scenes)} scenes", field="prompts")
        self.prompts = [None if p is None else p.validate_for(s) for p, s in zip(prompts, self.scenes)]
        self.config = config
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(f"unknown render mode {render_mode!r}; expected rgb_array", field="render_mode")
        self.render_mode = render_mode
        #: what ``config.policy`` resolved to (:class:`prosim.policies.PolicyInfo`); None for a policy object
        self.policy_info: Any | None = None
        if policy is None:
            policy, info = ps.load_policy(config.policy, device=config.device)
            self.prompts = [ps.usable_prompts(p, info) for p in self.prompts]
            self.policy_info = info
        steps = config.episode_steps
        if steps > 80:
            raise ConfigError(
                f"episode_steps {steps} exceeds the 80-step model horizon", field="EnvConfig.episode_steps"
            )
        self._batch_cfg = BatchConfig()
        # the sim always covers the full 8 s horizon (prompt times are relative to it); episodes may stop earlier
        self.sim = Simulator(
            policy,
            SimConfig(
                future_steps=80, replan_every=config.replan_every, device=config.device, batch=self._batch_cfg
            ),
        )
        n, s, p = config.max_agents, config.max_map_segments, self._batch_cfg.segment_points
        inf = np.float32(np.inf)
        self.observation_space = spaces.Dict(
            {
                "ego": spaces.Box(-inf, inf, (len(EGO_FEATURES),), np.float32),
                "agents": spaces.Box(-inf, inf, (n, len(AGENT_FEATURES)), np.float32),
                "agents_mask": spaces.MultiBinary(n),
                "map": spaces.Box(-inf, inf, (s, p, 2), np.float32),
                "map_mask": spaces.MultiBinary((s, p)),
                "map_type": spaces.Box(0, 255, (s,), np.int64),
            }
        )
        if config.action == ActionMode.BICYCLE:
            lim = config.limits
            self.action_space = spaces.Box(
                np.array([-lim.max_decel, -lim.max_steer], np.float32),
                np.array([lim.max_accel, lim.max_steer], np.float32),
                dtype=np.float32,
            )
        else:
            dx, dy, dh = config.max_pose_delta
            self.action_space = spaces.Box(
                np.array([-1.0, -dy, -dh], np.float32), np.array([dx, dy, dh], np.float32), dtype=np.float32
            )
        self._state: Any = None
        self._scene_i = 0

    @classmethod
    def from_scenario(
        cls,
        path: Any,
        config: EnvConfig = EnvConfig(),
        policy: Any | None = None,
        render_mode: str | None = None,
    ) -> ProsimAVEnv:
        """The env of a prompt file that names its scene (:func:`prosim.api.load_scenario`)."""
        import prosim.api as ps

        scene, prompts = ps.load_scenario(path)
        return cls(scene, prompts, config=config, policy=policy, render_mode=render_mode)

    # ------------------------------------------------------------------ helpers
    @property
    def scene(self) -> Scene:
        return self.scenes[self._scene_i]

    @property
    def state(self) -> Any:
        """The live :class:`prosim.sim.SimState` (rows = 1)."""
        return self._state

    def _ego_frame(self, xy: np.ndarray) -> np.ndarray:
        c, s = np.cos(self._ego[2]), np.sin(self._ego[2])
        d = xy - self._ego[:2]
        return np.stack([d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c], -1)

    def _observe(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        cfg, st = self.config, self._state
        pose = st.current_pose()[0].cpu().numpy().astype(np.float64)  # [A, 3]
        valid = st.current_valid()[0].cpu().numpy()
        vel = st.current_velocity()[0].cpu().numpy().astype(np.float64)
        b = st.batch
        size = b.agent_size[0].cpu().numpy().astype(np.float64)
        atype = b.agent_type[0].cpu().numpy()
        sdc = self._sdc
        ego = pose[sdc]
        self._ego = ego
        # agents: nearest first within the radius
        dist = np.linalg.norm(pose[:, :2] - ego[:2], axis=-1)
        ok = valid.copy()
        ok[sdc] = False
        ok &= dist <= cfg.obs_radius
        order = np.flatnonzero(ok)[np.argsort(dist[ok], kind="stable")][: cfg.max_agents]
        n = len(order)
        agents = np.zeros((cfg.max_agents, len(AGENT_FEATURES)), np.float32)
        rel_h = pose[order, 2] - ego[2]
        c, s = np.cos(ego[2]), np.sin(ego[2])
        v = vel[order]
        agents[:n, 0:2] = self._ego_frame(pose[order, :2])
        agents[:n, 2], agents[:n, 3] = np.cos(rel_h), np.sin(rel_h)
        agents[:n, 4] = v[:, 0] * c + v[:, 1] * s
        agents[:n, 5] = -v[:, 0] * s + v[:, 1] * c
        agents[:n, 6:8] = size[order, :2]
        agents[:n, 8] = atype[order]
        mask = np.zeros(cfg.max_agents, np.int8)
        mask[:n] = 1
        # map: nearest segments
        pts, pmask = self._map_points, self._map_point_mask
        dseg = np.where(pmask, np.linalg.norm(pts - ego[:2], axis=-1), np.inf).min(1)
        near = np.flatnonzero(dseg <= cfg.obs_radius)
        near = near[np.argsort(dseg[near], kind="stable")][: cfg.max_map_segments]
        s_n, p_n = cfg.max_map_segments, pts.shape[1]
        mp = np.zeros((s_n, p_n, 2), np.float32)
        mm = np.zeros((s_n, p_n), np.int8)
        mt = np.zeros(s_n, np.int64)
        k = len(near)
        mp[:k] = np.where(pmask[near][..., None], self._ego_frame(pts[near]), 0.0)
        mm[:k] = pmask[near]
        mt[:k] = self._map_type[near]
        # info
        goal_d = float(np.linalg.norm(self._goal - ego[:2]))
        progress = float(np.clip(1.0 - goal_d / max(self._goal_d0, 1e-6), 0.0, 1.0))
        speed = float(np.hypot(*vel[sdc])) if st.step > 0 else self._speed
        g = self._ego_frame(self._goal)
        obs = {
            "ego": np.array([speed, size[sdc, 0], size[sdc, 1], g[0], g[1], progress], np.float32),
            "agents": agents,
            "agents_mask": mask,
            "map": mp,
            "map_mask": mm,
            "map_type": mt,
        }
        others = np.flatnonzero(valid & (dist < 15.0))
        others = others[others != sdc]
        pose_t, size_t = (
            torch.as_tensor(pose, dtype=torch.float64),
            torch.as_tensor(size, dtype=torch.float64),
        )
        idx = torch.as_tensor(others)
        hits = boxes_overlap(
            pose_t[sdc, :2], pose_t[sdc, 2], size_t[sdc, :2], pose_t[idx, :2], pose_t[idx, 2], size_t[idx, :2]
        ).numpy()
        ids = [self.scene.agents.ids[int(self._agent_index[i])] for i in others[hits]]
        lane_d = (
            float(_segment_distance(ego[:2], self._lane_a, self._lane_b).min()) if len(self._lane_a) else 0.0
        )
        info = {
            "collision": bool(len(ids)),
            "collided_with": ids,
            "offroad": bool(lane_d > cfg.offroad_distance),
            "lane_distance": lane_d,
            "goal_distance": goal_d,
            "goal_progress": progress,
            "step": int(st.step),
            "scenario_id": self.scene.scenario_id or "",
            "prompt_events": [
                {"source": e.source, "name": e.name, "step": int(e.step)} for e in st.prompt_events
            ],
        }
        return obs, info

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start an episode. ``options={"scene": i}`` picks scene ``i`` (default: drawn with the seed)."""
        super().reset(seed=seed)
        options = options or {}
        if "scene" in options:
            i = int(options["scene"])
            if not 0 <= i < len(self.scenes):
                raise ConfigError(
                    f"scene {i} out of range (0..{len(self.scenes) - 1})", field="options.scene"
                )
            self._scene_i = i
        else:
            self._scene_i = int(self.np_random.integers(len(self.scenes)))
        sim_seed = int(self.np_random.integers(2**31 - 1))
        scene = self.scene
        with torch.no_grad():
            self._state = self.sim.reset(
                [scene],
                [self.prompts[self._scene_i]],
                num_rollouts=1,
                seed=sim_seed,
                controllers={"sdc": Controller.EXTERNAL},
            )
        b = self._state.batch
        self._sdc = int(b.sdc_slot[0])
        self._agent_index = b.agent_index[0].cpu().numpy()
        self._map_points = b.map_points[0].cpu().numpy().astype(np.float64)
        self._map_point_mask = b.map_point_mask[0].cpu().numpy().astype(bool)
        self._map_type = b.map_type[0].cpu().numpy().astype(np.int64)
        lanes = [
            scene.map.polyline(f)[:, :2]
            for f in range(scene.map.num_features)
            if int(scene.map.kinds[f]) == int(MapFeatureKind.LANE) and len(scene.map.polyline(f)) >= 2
        ]
        self._lane_a = np.concatenate([p[:-1] for p in lanes]) if lanes else np.zeros((0, 2))
        self._lane_b = np.concatenate([p[1:] for p in lanes]) if lanes else np.zeros((0, 2))
        ci, sdc_i = scene.current_index, scene.sdc_index
        valid_t = np.flatnonzero(scene.agents.valid[sdc_i])
        last = int(valid_t[valid_t <= ci + self.config.episode_steps].max())
        self._goal = scene.agents.position[sdc_i, last, :2].astype(np.float64)
        self._speed = float(np.hypot(*scene.agents.velocity[sdc_i, ci, :2]))
        self._ego = self._state.current_pose()[0, self._sdc].cpu().numpy().astype(np.float64)
        self._goal_d0 = float(np.linalg.norm(self._goal - self._ego[:2]))
        self._wheelbase = 0.6 * float(b.agent_size[0, self._sdc, 0])
        self._prev_goal_d = self._goal_d0
        return self._observe()

    def _next_pose(self, action: np.ndarray) -> np.ndarray:
        cfg = self.config
        x, y, h = self._ego
        act = np.asarray(action, np.float64).reshape(-1)
        if not np.isfinite(act).all():
            raise ConfigError(f"action {act.tolist()} has non-finite values", field="action")
        if cfg.action == ActionMode.BICYCLE:
            if act.shape != (2,):
                raise ConfigError(
                    f"bicycle action must be [accel, steer], got shape {list(act.shape)}", field="action"
                )
            nx, ny, nh, nv = bicycle_step(
                x, y, h, self._speed, act[0], act[1], self.sim.config.dt, self._wheelbase, cfg.limits
            )
            self._speed = float(nv)
            return np.array([nx, ny, nh])
        if act.shape != (3,):
            raise ConfigError(
                f"pose action must be [dx, dy, dheading], got shape {list(act.shape)}", field="action"
            )
        lo, hi = self.action_space.low, self.action_space.high
        d = np.clip(act, lo, hi)
        c, s = np.cos(h), np.sin(h)
        nx, ny = x + d[0] * c - d[1] * s, y + d[0] * s + d[1] * c
        self._speed = float(np.hypot(d[0], d[1]) / self.sim.config.dt)
        nh = (h + d[2] + np.pi) % (2 * np.pi) - np.pi
        return np.array([nx, ny, nh])

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._state is None:
            raise ConfigError("call reset() before step()", field="step")
        if self._state.step >= self.config.episode_steps:
            raise ConfigError("the episode is over; call reset()", field="step")
        pose = self._next_pose(action)
        with torch.no_grad():
            self.sim.step(self._state, external=torch.tensor(pose, dtype=torch.float32))
        obs, info = self._observe()
        cfg = self.config
        reward = (
            (self._prev_goal_d - info["goal_distance"])
            - cfg.collision_penalty * info["collision"]
            - cfg.offroad_penalty * info["offroad"]
        )
        self._prev_goal_d = info["goal_distance"]
        terminated = info["goal_distance"] < cfg.goal_radius or (
            cfg.terminate_on_collision and info["collision"]
        )
        truncated = bool(self._state.step >= cfg.episode_steps and not terminated)
        return obs, float(reward), bool(terminated), truncated, info

    def rollout(self) -> Any:
        """The episode so far as a :class:`prosim.sim.Rollout` (``[1, 1, A, steps, ...]``)."""
        return self.sim.to_rollout(self._state)

    def render(self) -> np.ndarray | None:
        """``rgb_array``: ``[H, W, 3]`` uint8 of the current step (log history + the episode so far)."""
        if self.render_mode != "rgb_array" or self._state is None:
            return None
        from prosim.viz.render import SceneRenderer, Trajectories

        r = self.rollout()
        traj = Trajectories.from_future(
            self.scene, r.position[0, 0], r.heading[0, 0], r.valid[0, 0], r.agent_index[0]
        )
        ren = SceneRenderer(
            self.scene, traj, self.prompts[self._scene_i], view_radius=50.0, center=self._ego[:2]
        )
        try:
            return ren.to_rgb(traj.current_index + self._state.step)
        finally:
            ren.close()


def make_env(scene: str | Scene = "embedded#13", **config: Any) -> ProsimAVEnv:
    """``ProsimAVEnv(scene, config=EnvConfig(**config))``."""
    return ProsimAVEnv(scene, config=EnvConfig(**config))


__all__ = ["AGENT_FEATURES", "EGO_FEATURES", "ActionMode", "EnvConfig", "ProsimAVEnv", "make_env"]
