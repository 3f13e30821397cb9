"""A rule-based reactive baseline: the Intelligent Driver Model along lane paths, with yielding.

Per scene, once (:meth:`IDM.prepare`, numpy):

* every vehicle and cyclist valid at the current step is matched to its nearest aligned lane
  centreline (within 3.5 m and 60 degrees) and gets a path that follows lane EXIT connectivity
  (:mod:`prosim.sim.lanes`; successors chosen at random per rollout, or the straightest one). The
  agent's lateral offset from the centreline fades out over ``blend_distance``. Agents off lanes and
  pedestrians follow a straight line along their heading (pedestrians: their velocity direction).
* agents slower than ``parked_speed`` that are off lanes (or more than ``parked_lateral`` m from the
  centreline) are parked and stay where they are.
* desired speed ``v0 = max(current speed, lane speed limit or default_speed)``, times a per-rollout
  factor ``1 + speed_noise * N(0, 1)`` clipped to [0.7, 1.3].

Every re-plan (:meth:`IDM.plan`, torch, vectorised over rows and agents; the only loop is over the k
planned steps):

* obstacles on the path ahead: the ``candidates`` nearest agents are projected onto the agent's
  path window (``lookahead`` m). An agent within half the widths plus ``lateral_margin`` of the path
  is a leader (moving along the path with its projected speed, at least 0). An agent that is not on
  the path now but whose constant-velocity prediction (at ``yield_times``) first reaches it at
  ``tau_j``, while we would get there at ``t_me``, is yielded to (a stopped obstacle at the conflict
  point) if ``tau_j < t_me - yield_window``, or if ``|tau_j - t_me| <= yield_window`` and it has
  priority: agents that are not IDM-driven (log, external: they do not negotiate), then lower slots
  (the SDC first). Agents behind us and aligned with our path are ignored.
* red signals (``map_signal``/``SignalStates`` ARROW_STOP, STOP) on a lane of the path are stopped
  obstacles at the stop line if the agent can still stop with ``max_decel``; yellow (CAUTION,
  ARROW_CAUTION) if it can stop with ``comfort_decel``. Other states (GO, FLASHING_*, UNKNOWN) do not stop.
* IDM: ``a = a_max (1 - (v / v0)^delta - max_o (s*_o / gap_o)^2)``, ``s* = s0 + v T + v dv / (2 sqrt(a_max b))``,
  clipped to ``[-max_decel, a_max]``; obstacles move at constant speed during the k steps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np
import torch
from torch import Tensor

from prosim.batch import SceneBatch
from prosim.errors import ConfigError
from prosim.scene import AgentType, Scene
from prosim.scene.frames import wrap
from prosim.sim.config import Controller
from prosim.sim.lanes import RED_STATES, YELLOW_STATES, LaneGraph, build_paths
from prosim.sim.state import SimState


class RouteChoice(str, Enum):
    """How an IDM agent picks among lane successors: uniformly at random per rollout, or the
    successor with the smallest heading change."""

    RANDOM = "random"
    STRAIGHT = "straight"


@dataclass(frozen=True)
class IDMConfig:
    """IDM parameters (Treiber et al. 2000 typical urban values) and path / interaction settings.

    Attributes:
        max_accel: ``a_max`` m/s^2. comfort_decel: ``b`` m/s^2. max_decel: braking limit m/s^2.
        headway: ``T`` s. min_gap: ``s0`` m. delta: acceleration exponent.
        default_speed: desired speed (m/s) of vehicles where the lane has no speed limit;
            cyclist_speed for cyclists.
        speed_noise: relative std of the per-rollout desired-speed factor.
        route: :class:`RouteChoice`.
        path_spacing: metres between path samples; path_points: samples per path.
        lookahead: metres of path scanned for obstacles, sampled every window_spacing metres (agents
            are then projected on the local tangent). candidates: nearest agents examined.
        lateral_margin: extra metres beyond half the widths for "on my path".
        yield_times: prediction times (s) for crossing agents.
        yield_window: arrival-time difference (s) within which priority decides who goes first.
        parked_speed: m/s; parked_lateral: m (see the module docstring).
        blend_distance: m over which a lateral offset from the centreline fades.
        stop_margin: m kept before a stop line.
        respect_signals: stop at red / yellow signals.
    """

    max_accel: float = 1.5
    comfort_decel: float = 2.0
    max_decel: float = 8.0
    headway: float = 1.5
    min_gap: float = 2.0
    delta: float = 4.0
    default_speed: float = 11.0
    cyclist_speed: float = 5.0
    speed_noise: float = 0.1
    route: RouteChoice = RouteChoice.RANDOM
    path_spacing: float = 1.0
    path_points: int = 320
    lookahead: float = 80.0
    window_spacing: float = 4.0
    candidates: int = 8
    lateral_margin: float = 0.4
    yield_times: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0)
    yield_window: float = 1.0
    parked_speed: float = 0.5
    parked_lateral: float = 1.5
    blend_distance: float = 15.0
    stop_margin: float = 1.0
    respect_signals: bool = True

    def __post_init__(self) -> None:
        for name in ("max_accel", "comfort_decel", "max_decel", "headway", "path_spacing", "lookahead"):
            if not getattr(self, name) > 0:
                raise ConfigError(
                    f"expected a positive number, got {getattr(self, name)!r}", field=f"IDMConfig.{name}"
                )
        if self.path_points < 2 or self.candidates < 1:
            raise ConfigError("path_points must be >= 2 and candidates >= 1", field="IDMConfig")
        object.__setattr__(self, "route", RouteChoice(self.route))
        object.__setattr__(self, "yield_times", tuple(float(t) for t in self.yield_times))


@dataclass
class IDMContext:
    """Per-rollout IDM state (rows ``b * M + m``). Tensors on the simulation device.

    path ``[R, A, P, 2]``, path_heading ``[R, A, P]``, active ``[R, A]`` (moving IDM agents),
    v0 ``[R, A]``, s ``[R, A]`` arc length travelled along the path, v ``[R, A]`` speed,
    stops ``[R, A, S]`` stop-line arc lengths (inf none), stop_signal ``[R, A, S]`` signal row,
    signal_states ``[B, Ls, Tsrc]`` int64, current_index ``[B]``, row_scene ``[R]``, size ``[R, A, 3]``.
    """

    path: Tensor
    path_heading: Tensor
    active: Tensor
    v0: Tensor
    s: Tensor
    v: Tensor
    stops: Tensor
    stop_signal: Tensor
    signal_states: Tensor
    current_index: Tensor
    row_scene: Tensor
    size: Tensor
    slot: Tensor


class IDM:
    """Intelligent Driver Model agents following lanes, reacting to every other agent (see module doc).

    Needs the scenes (lane graph, signals): the Simulator passes them to :meth:`prepare`.
    """

    default_controller = Controller.POLICY
    requires_scenes = True

    def __init__(self, config: IDMConfig = IDMConfig()) -> None:
        self.config = config

    # ------------------------------------------------------------------ once per scene
    def prepare(
        self,
        batch: SceneBatch,
        num_rollouts: int,
        generator: torch.Generator,
        scenes: Sequence[Scene] | None = None,
    ) -> IDMContext:
        if scenes is None:
            raise ConfigError("IDM needs the scenes (lane graph and signals)", field="scenes")
        cfg = self.config
        m = int(num_rollouts)
        b, a = batch.agent_pos.shape[:2]
        device = batch.agent_pos.device
        seed = int(torch.randint(0, 2**31 - 1, (1,), generator=generator, device=generator.device).item())
        rng = np.random.default_rng(seed)
        h = (
            int((batch.source_step[0] == int(scenes[0].current_index)).nonzero()[0, 0].item()) + 1
        )  # window step of 'now'
        p = cfg.path_points
        path = np.zeros((b, m, a, p, 2), np.float32)
        path_h = np.zeros((b, m, a, p), np.float32)
        active = np.zeros((b, m, a), bool)
        v0 = np.zeros((b, m, a), np.float32)
        speed0 = np.zeros((b, m, a), np.float32)
        stops = np.full((b, m, a, 4), np.inf, np.float32)
        stop_sig = np.full((b, m, a, 4), -1, np.int64)
        nsig = max([s.signals.num_lanes for s in scenes] + [1])
        tsrc = max(s.num_steps for s in scenes)
        sig_states = np.zeros((b, nsig, tsrc), np.int64)
        current = np.array([s.current_index for s in scenes], np.int64)
        pos_all = batch.agent_pos[:, :, h - 1].cpu().numpy().astype(np.float64)
        head_all = batch.agent_heading[:, :, h - 1].cpu().numpy().astype(np.float64)
        vel_all = batch.agent_vel[:, :, h - 1].cpu().numpy().astype(np.float64)
        alive_all = (batch.agent_mask & batch.agent_valid[:, :, h - 1]).cpu().numpy()
        types_all = batch.agent_type.cpu().numpy()
        for i, scene in enumerate(scenes):  # per scene: lane graph, paths of all its agents at once
            sel = np.flatnonzero(alive_all[i])
            if scene.signals.num_lanes:
                st = scene.signals.states
                sig_states[i, : st.shape[0], : st.shape[1]] = st
                sig_states[i, : st.shape[0], st.shape[1] :] = st[:, -1:]
            if sel.size == 0:
                continue
            graph = LaneGraph.build(scene.map, spacing=1.0)
            pos, head, vel, types = pos_all[i, sel], head_all[i, sel], vel_all[i, sel], types_all[i, sel]
            spd = np.linalg.norm(vel, axis=1)
            ped = types == int(AgentType.PEDESTRIAN)
            vel_dir = np.arctan2(vel[:, 1], vel[:, 0])
            straight = np.where(ped & (spd > cfg.parked_speed), vel_dir, head)
            follow = (types == int(AgentType.VEHICLE)) | (types == int(AgentType.CYCLIST))
            paths = build_paths(
                graph,
                pos,
                head,
                straight,
                follow,
                m,
                rng,
                cfg.route is RouteChoice.RANDOM,
                p,
                cfg.path_spacing,
                cfg.blend_distance,
                scene.signals.lane_index.astype(np.int64),
                scene.signals.stop_points[:, :2].astype(np.float64),
            )
            n = sel.size
            shape = (n, m)
            path[i][:, sel] = paths.points.reshape(n, m, p, 2).transpose(1, 0, 2, 3)
            path_h[i][:, sel] = paths.heading.reshape(n, m, p).transpose(1, 0, 2)
            on = paths.on_lane.reshape(shape)[:, 0]
            lat = paths.lateral.reshape(shape)[:, 0]
            parked = (spd < cfg.parked_speed) & (~on | (lat > cfg.parked_lateral) | ped)
            limit = paths.lane_speed.reshape(shape)[:, 0]
            base = np.where(types == int(AgentType.CYCLIST), cfg.cyclist_speed, cfg.default_speed)
            want = np.where(np.isfinite(limit) & on, limit, base)
            want = np.where(ped, spd, np.maximum(spd, want))
            factor = np.clip(1.0 + cfg.speed_noise * rng.standard_normal((m, n)), 0.7, 1.3)
            active[i][:, sel] = ~parked[None, :]
            v0[i][:, sel] = np.maximum(want[None, :] * factor, 0.1)
            speed0[i][:, sel] = spd[None, :]
            if cfg.respect_signals:
                stops[i][:, sel] = paths.stops.reshape(n, m, -1).transpose(1, 0, 2)
                stop_sig[i][:, sel] = paths.stop_signal.reshape(n, m, -1).transpose(1, 0, 2)
        r = b * m

        def t(x: np.ndarray, dtype: torch.dtype = torch.float32) -> Tensor:
            return torch.as_tensor(x.reshape((r,) + x.shape[2:]), dtype=dtype, device=device)

        size = batch.agent_size.repeat_interleave(m, 0) if m > 1 else batch.agent_size
        return IDMContext(
            path=t(path),
            path_heading=t(path_h),
            active=t(active, torch.bool),
            v0=t(v0),
            s=torch.zeros(r, a, device=device),
            v=t(speed0),
            stops=t(stops),
            stop_signal=t(stop_sig, torch.long),
            signal_states=torch.as_tensor(sig_states, device=device),
            current_index=torch.as_tensor(current, device=device),
            row_scene=torch.arange(b, device=device).repeat_interleave(m),
            size=size.float(),
            slot=torch.arange(a, device=device),
        )

    # ------------------------------------------------------------------ every re-plan
    def _sample(self, ctx: IDMContext, s: Tensor) -> tuple[Tensor, Tensor]:
        """Path pose at arc length ``s [R, A, ...]`` -> positions ``[..., 2]`` and headings."""
        ds = self.config.path_spacing
        p = ctx.path.shape[2]
        r, a = s.shape[:2]
        flat = s.reshape(r, a, -1)
        u = flat / ds
        i0 = u.floor().long().clamp(0, p - 2)
        frac = (u - i0.float()).unsqueeze(-1)
        g0 = torch.gather(ctx.path, 2, i0[..., None].expand(-1, -1, -1, 2))
        g1 = torch.gather(ctx.path, 2, (i0 + 1)[..., None].expand(-1, -1, -1, 2))
        h0 = torch.gather(ctx.path_heading, 2, i0)
        h1 = torch.gather(ctx.path_heading, 2, i0 + 1)
        pos = g0 + (g1 - g0) * frac
        head = wrap(h0 + wrap(h1 - h0) * frac.squeeze(-1).clamp(0.0, 1.0))
        return pos.reshape(s.shape + (2,)), head.reshape(s.shape)

    def _obstacles(self, ctx: IDMContext, state: SimState, drive: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Gaps ``[R, A, O]`` (m, bumper to obstacle), obstacle speeds along the path ``[R, A, O]`` and
        validity for every IDM agent."""
        cfg = self.config
        pose = state.current_pose()
        now_valid = state.current_valid() & state.alive
        vel = state.current_velocity()
        r, a = now_valid.shape
        pos, head = pose[..., :2], pose[..., 2]
        length, width = ctx.size[..., 0], ctx.size[..., 1]
        k = min(cfg.candidates, max(a - 1, 1))
        # --- candidates: nearest valid others that are not clearly behind
        diff = pos[:, None, :, :] - pos[:, :, None, :]  # [R, A(i), A(j), 2]
        dist = diff.norm(dim=-1)
        fwd = diff[..., 0] * torch.cos(head)[..., None] + diff[..., 1] * torch.sin(head)[..., None]
        ok = now_valid[:, None, :] & ~torch.eye(a, dtype=torch.bool, device=pos.device)[None]
        ok = ok & (fwd > -length[:, :, None])
        dist = torch.where(ok, dist, torch.full_like(dist, float("inf")))
        if a > 1:
            cand_d, cand = dist.topk(k, dim=-1, largest=False)  # [R, A, K]
        else:
            cand_d = torch.full((r, a, 1), float("inf"), device=pos.device)
            cand = torch.zeros((r, a, 1), dtype=torch.long, device=pos.device)
        cand_ok = torch.isfinite(cand_d)

        def pick(x: Tensor) -> Tensor:
            idx = cand.reshape(r, a * k)
            if x.dim() == 2:
                return torch.gather(x, 1, idx).reshape(r, a, k)
            return torch.gather(x, 1, idx[..., None].expand(-1, -1, x.shape[-1])).reshape(
                r, a, k, x.shape[-1]
            )

        pj, vj, hj = pick(pos), pick(vel), pick(head)
        lj, wj = pick(length), pick(width)
        # --- path window ahead of each agent
        ds = cfg.path_spacing
        stride = max(1, round(cfg.window_spacing / ds))
        n_win = max(2, int(cfg.lookahead / (ds * stride)))
        p = ctx.path.shape[2]
        i0 = (ctx.s / ds).floor().long()
        widx = (i0[..., None] + torch.arange(n_win, device=pos.device) * stride).clamp_max(p - 1)  # [R, A, W]
        wpts = torch.gather(ctx.path, 2, widx[..., None].expand(-1, -1, -1, 2))
        whead = torch.gather(ctx.path_heading, 2, widx)
        wsig = widx.float() * ds - ctx.s[..., None]  # along-path from me
        taus = torch.tensor((0.0,) + cfg.yield_times, device=pos.device)  # [Tau]
        pred = pj[:, :, :, None, :] + vj[:, :, :, None, :] * taus[:, None]  # [R, A, K, Tau, 2]
        d = (pred[:, :, :, :, None, :] - wpts[:, :, None, None]).norm(dim=-1)  # [R, A, K, Tau, W]
        dmin, wi = d.min(-1)
        th = torch.gather(whead[:, :, None, None, :].expand(-1, -1, k, taus.numel(), -1), -1, wi[..., None])[
            ..., 0
        ]
        wp = torch.gather(
            wpts[:, :, None, None].expand(-1, -1, k, taus.numel(), -1, -1),
            -2,
            wi[..., None, None].expand(-1, -1, -1, -1, 1, 2),
        )[..., 0, :]
        rel = pred - wp
        along = torch.gather(
            wsig[:, :, None, None, :].expand(-1, -1, k, taus.numel(), -1), -1, wi[..., None]
        )[..., 0]
        along = along + rel[..., 0] * torch.cos(th) + rel[..., 1] * torch.sin(th)
        lateral = (-rel[..., 0] * torch.sin(th) + rel[..., 1] * torch.cos(th)).abs()
        dh = wrap(hj[..., None] - th)  # [R, A, K, Tau]
        ext_j = (lj[..., None] / 2 * torch.cos(dh)).abs() + (wj[..., None] / 2 * torch.sin(dh)).abs()
        side_j = (lj[..., None] / 2 * torch.sin(dh)).abs() + (wj[..., None] / 2 * torch.cos(dh)).abs()
        on_path = (lateral < width[:, :, None, None] / 2 + side_j + cfg.lateral_margin) & cand_ok[..., None]
        on_path = on_path & (along > 0) & (dmin < 3.0 * ds + width[:, :, None, None] + side_j)
        gap = along - length[:, :, None, None] / 2 - ext_j  # [R, A, K, Tau]
        # leaders: on the path now
        lead_ok = on_path[..., 0]
        lead_gap = gap[..., 0]
        lead_v = (vj[..., 0] * torch.cos(th[..., 0]) + vj[..., 1] * torch.sin(th[..., 0])).clamp_min(0.0)
        # yielding: j's constant-velocity prediction reaches our path ahead (first time tau_j) while we
        # arrive there at t_me: j clearly first -> yield; within +-yield_window s -> the agent with
        # priority goes first (agents we cannot negotiate with, i.e. not IDM-driven, then lower slots)
        tau = taus[None, None, None, :].expand_as(on_path)
        cross = on_path[..., 1:] & ~lead_ok[..., None]
        big = torch.full_like(along[..., 1:], float("inf"))
        tau_j = torch.where(cross, tau[..., 1:], big)
        first_idx = tau_j.argmin(-1, keepdim=True)  # [R, A, K, 1]
        tau_j = tau_j.gather(-1, first_idx)[..., 0]
        c_along = along[..., 1:].gather(-1, first_idx)[..., 0]
        c_gap = gap[..., 1:].gather(-1, first_idx)[..., 0]
        c_dh = dh[..., 1:].gather(-1, first_idx)[..., 0]
        t_me = c_along / ctx.v[..., None].clamp_min(0.1)
        j_driven = pick(drive.float()) > 0.5
        j_priority = ~j_driven | (cand < ctx.slot[None, :, None])
        w = cfg.yield_window
        behind_aligned = (fwd.gather(2, cand) < 0) & (c_dh.abs() < math.pi / 4)
        yield_ok = (
            torch.isfinite(tau_j)
            & ~behind_aligned
            & ((tau_j < t_me - w) | ((tau_j <= t_me + w) & j_priority))
        )
        yield_gap = torch.where(yield_ok, c_gap, big[..., 0])
        yield_any = yield_ok
        gaps = [lead_gap, yield_gap]
        speeds = [lead_v, torch.zeros_like(yield_gap)]
        valids = [lead_ok, yield_any]
        # red / yellow signals on the path
        if self.config.respect_signals and ctx.stops.shape[-1]:
            step = (ctx.current_index[ctx.row_scene] + 1 + state.step).clamp_max(
                ctx.signal_states.shape[-1] - 1
            )
            sig = ctx.stop_signal.clamp_min(0)  # [R, A, S]
            states = ctx.signal_states[ctx.row_scene[:, None, None], sig, step[:, None, None]]
            red = torch.zeros_like(states, dtype=torch.bool)
            for code in RED_STATES:
                red |= states == int(code)
            yellow = torch.zeros_like(red)
            for code in YELLOW_STATES:
                yellow |= states == int(code)
            sgap = ctx.stops - ctx.s[..., None] - length[..., None] / 2 - cfg.stop_margin
            v2 = ctx.v[..., None] ** 2
            can_hard = v2 / (2 * cfg.max_decel) <= sgap + 1.0
            can_soft = v2 / (2 * cfg.comfort_decel) <= sgap
            stop_ok = (
                (ctx.stop_signal >= 0)
                & torch.isfinite(sgap)
                & (sgap > -1.0)
                & ((red & can_hard) | (yellow & can_soft))
            )
            gaps.append(sgap)
            speeds.append(torch.zeros_like(sgap))
            valids.append(stop_ok)
        return torch.cat(gaps, -1), torch.cat(speeds, -1), torch.cat(valids, -1)

    def plan(self, ctx: IDMContext, state: SimState) -> Tensor:
        """Next ``k`` poses ``[B*M, A, k, 3]``: IDM along each agent's path."""
        cfg = self.config
        k = state.replan_every
        dt = state.dt
        drive = ctx.active & state.alive & (state.controller == Controller.POLICY)
        gap, v_obs, ok = self._obstacles(ctx, state, drive)
        inf = torch.full_like(gap, float("inf"))
        gap = torch.where(ok, gap, inf)
        s, v = ctx.s.clone(), ctx.v.clone()
        sqrt_ab = math.sqrt(cfg.max_accel * cfg.comfort_decel)
        out_s = []
        for _ in range(k):  # the k planned steps, vectorised over rows and agents
            dv = v[..., None] - v_obs
            s_star = cfg.min_gap + (v[..., None] * cfg.headway + v[..., None] * dv / (2 * sqrt_ab)).clamp_min(
                0.0
            )
            inter = torch.where(
                torch.isfinite(gap), (s_star / gap.clamp_min(0.05)) ** 2, torch.zeros_like(gap)
            )
            inter = inter.amax(-1)
            acc = cfg.max_accel * (1 - (v / ctx.v0).clamp_min(0.0) ** cfg.delta - inter)
            acc = torch.where((gap <= 0).any(-1), torch.full_like(acc, -cfg.max_decel), acc)
            acc = acc.clamp(-cfg.max_decel, cfg.max_accel)
            v_new = (v + acc * dt).clamp_min(0.0)
            step = 0.5 * (v + v_new) * dt
            gap = gap - step[..., None] + v_obs * dt
            s = s + step
            v = v_new
            out_s.append(s)
        s_seq = torch.stack(out_s, -1)  # [R, A, k]
        pos, head = self._sample(ctx, s_seq)
        now = state.current_pose()
        hold = now[:, :, None, :].expand(-1, -1, k, -1)
        plan = torch.cat([pos, head[..., None]], -1)
        plan = torch.where(drive[..., None, None], plan, hold)
        ctx.s = torch.where(drive, s, ctx.s)
        ctx.v = torch.where(drive, v, ctx.v)
        return plan

    def describe(self) -> dict[str, Any]:
        """The configuration as a JSON-able dict (for eval reports)."""
        return {k: (v.value if isinstance(v, Enum) else v) for k, v in self.config.__dict__.items()}
