"""WOSAC-style realism meta-metric (Waymo Open Sim Agents Challenge 2024; 2025 variant as an option).

Written from the public description of the challenge's metric, pinned in
``shared/specs/wosac_realism_metric.md`` (read from ``waymo-open-dataset`` ``wdl_limited/sim_agents_metrics``
at the 2024 wheel 1.6.4 and the ``challenge_2024_config.textproto`` / ``challenge_2025_sim_agents_config
.textproto`` configs). Section numbers ``§n`` below refer to that spec. No code of Waymo's is used.

Protocol (§1)
-------------
* A scene has ``T = 91`` steps at ``dt = 0.1`` s with ``current_index = 10``: 11 history steps, 80 future.
* **Sim agents** = every agent valid at ``current_index``, in scene order. A submission gives each of
  them ``M`` (32 in the challenge) rollouts of 80 future ``(x, y, z, heading)``, scene frame:
  ``simulated [M, A_sim, 80, 4]``.
* **Evaluated agents** = the SDC ∪ ``tracks_to_predict`` (those valid at ``current_index``). Only they
  are scored; all sim agents are obstacles.
* History steps come from the log (per-step sizes and validity) and are prepended to the simulated 80
  steps; the future box size is the logged size at ``current_index``. Sim futures are all valid; the log
  uses its logged validity. Every feature is computed on the 91-step series, then sliced to the future.

Usage
-----
>>> result = score_scene(scene, simulated)            # doctest: +SKIP
>>> result.metametric, result.likelihoods["linear_speed"], result.buckets["kinematic"]  # doctest: +SKIP

:func:`aggregate_results` averages over scenes (the dataset score), :func:`log_replay_rollouts` builds
the oracle submission.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from enum import Enum
from typing import Any

import numpy as np
import torch

from prosim.errors import ProsimError
from prosim.geometry import (
    FAR_DISTANCE,
    Z_STRETCH,
    RoadEdgeSegments,
    box_corners,
    morton_order,
    pairwise_box_signed_distance,
    signed_distance_to_polylines,
)
from prosim.scene import AgentType, LaneType, MapFeatureKind, Scene, SignalState
from prosim.utils.logonce import warn_counted

log = logging.getLogger(__name__)

#: Future steps in a WOSAC rollout (80 at 10 Hz = 8 s; ``submission_specs.N_SIMULATION_STEPS``).
N_FUTURE_STEPS = 80
#: Rollouts per scenario in the challenge (``submission_specs.N_ROLLOUTS``).
N_ROLLOUTS = 32

#: Time to collision is clipped at 5 s (``interaction_features.MAXIMUM_TIME_TO_COLLISION``).
MAX_TTC_S = 5.0
#: An object ahead counts as "followed" if the heading difference is at most 75° ...
TTC_MAX_HEADING_DIFF = math.radians(75.0)
#: ... and either its lateral overlap exceeds 0.5 m ...
TTC_SMALL_OVERLAP_M = 0.5
#: ... or the heading difference is at most 10° (``interaction_features._get_object_following_mask``).
TTC_MAX_HEADING_DIFF_SMALL_OVERLAP = math.radians(10.0)


class Challenge(str, Enum):
    """Which challenge's config and feature set to reproduce (§3, §8)."""

    WOSAC_2024 = "2024"
    WOSAC_2025 = "2025"


class Estimator(str, Enum):
    """Per-feature likelihood estimator (§3)."""

    HISTOGRAM = "histogram"
    BERNOULLI = "bernoulli"


class Bucket(str, Enum):
    """Leaderboard bucket of a feature (§5)."""

    KINEMATIC = "kinematic"
    INTERACTIVE = "interactive"
    MAP_BASED = "map_based"


@dataclass(frozen=True)
class FeatureSpec:
    """One feature's estimator settings (the challenge config's ``FeatureConfig``).

    Attributes:
        name: feature name (``linear_speed``, ``collision_indication``, ...).
        estimator: histogram (time series, ``independent_timesteps = true``) or Bernoulli (per object).
        weight: meta-metric weight.
        bucket: leaderboard bucket.
        min_val, max_val, num_bins: histogram range and bin count (values are clipped to the range).
        pseudocount: additive smoothing per bin (0.1 for histograms; Bernoulli: the proto default 0.001).
    """

    name: str
    estimator: Estimator
    weight: float
    bucket: Bucket
    min_val: float = -0.5
    max_val: float = 1.5
    num_bins: int = 2
    pseudocount: float = 0.1


def _h(name: str, lo: float, hi: float, bins: int, w: float, bucket: Bucket) -> FeatureSpec:
    return FeatureSpec(name, Estimator.HISTOGRAM, w, bucket, lo, hi, bins, 0.1)


def _b(name: str, w: float, bucket: Bucket) -> FeatureSpec:
    # Bernoulli = 2-bin histogram with edges (-0.5, 0.5, 1.5) on 0/1 values, pseudocount 0.001 (§3)
    return FeatureSpec(name, Estimator.BERNOULLI, w, bucket, -0.5, 1.5, 2, 0.001)


_K, _I, _M = Bucket.KINEMATIC, Bucket.INTERACTIVE, Bucket.MAP_BASED

#: 2024 config (``challenge_2024_config.textproto``; table in §3). Weights sum to 1.
WOSAC_2024_FEATURES: tuple[FeatureSpec, ...] = (
    _h("linear_speed", 0.0, 25.0, 10, 0.05, _K),
    _h("linear_acceleration", -12.0, 12.0, 11, 0.05, _K),
    _h("angular_speed", -0.628, 0.628, 11, 0.05, _K),
    _h("angular_acceleration", -3.14, 3.14, 11, 0.05, _K),
    _h("distance_to_nearest_object", -5.0, 40.0, 10, 0.10, _I),
    _b("collision_indication", 0.25, _I),
    _h("time_to_collision", 0.0, 5.0, 10, 0.10, _I),
    _h("distance_to_road_edge", -20.0, 40.0, 10, 0.10, _M),
    _b("offroad_indication", 0.25, _M),
)

#: 2025 config (``challenge_2025_sim_agents_config.textproto``; §3, §8): road-edge weight 0.05 and the
#: traffic-light violation (Bernoulli, weight 0.05, map bucket). Bins unchanged.
WOSAC_2025_FEATURES: tuple[FeatureSpec, ...] = tuple(
    FeatureSpec(f.name, f.estimator, 0.05, f.bucket, f.min_val, f.max_val, f.num_bins, f.pseudocount)
    if f.name == "distance_to_road_edge"
    else f
    for f in WOSAC_2024_FEATURES
) + (_b("traffic_light_violation", 0.05, _M),)


@dataclass(frozen=True)
class RealismConfig:
    """Settings of the realism metric.

    Attributes:
        challenge: which challenge to reproduce (sets the defaults below via :meth:`for_challenge`).
        features: per-feature estimator settings and weights.
        ttc_vehicles_only: score time-to-collision only for vehicles (2025) or all types (2024).
        z_stretch: vertical weight in the nearest road-edge search (3, §2).
        distance_cutoff_m: box pairs whose distance is certainly above this are not computed (they get
            1e10). Exact for the score as long as it is >= the ``distance_to_nearest_object`` histogram
            maximum (40 m): every such value is clipped to the top bin anyway. None computes all pairs.
    """

    challenge: Challenge = Challenge.WOSAC_2024
    features: tuple[FeatureSpec, ...] = WOSAC_2024_FEATURES
    ttc_vehicles_only: bool = False
    z_stretch: float = Z_STRETCH
    distance_cutoff_m: float | None = 40.0

    @classmethod
    def for_challenge(cls, challenge: Challenge | str) -> RealismConfig:
        ch = Challenge(challenge)
        if ch is Challenge.WOSAC_2025:
            return cls(ch, WOSAC_2025_FEATURES, ttc_vehicles_only=True)
        return cls(ch, WOSAC_2024_FEATURES, ttc_vehicles_only=False)

    def feature(self, name: str) -> FeatureSpec:
        for f in self.features:
            if f.name == name:
                return f
        raise KeyError(name)


class RolloutMismatchError(ProsimError, ValueError):
    """Simulated trajectories do not match the scene (agent count / ids, steps, channels, NaN)."""


# --------------------------------------------------------------------------------------------------
# Scene preparation
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneTracks:
    """The log, restricted to the sim agents, as 91-step arrays (float64, scene frame).

    Attributes:
        sim_index: ``[A]`` indices into ``scene.agents`` of the sim agents (valid at ``current_index``).
        eval_slots: ``[E]`` positions in ``sim_index`` of the evaluated agents.
        position: ``[A, T, 3]``; heading ``[A, T]``; valid ``[A, T]``; types ``[A]``.
        size: ``[A, T, 3]`` (length, width, height): logged per step in the history, the logged size at
            ``current_index`` in the future (§1).
    """

    scene: Scene
    sim_index: np.ndarray
    eval_slots: np.ndarray
    position: np.ndarray
    heading: np.ndarray
    size: np.ndarray
    valid: np.ndarray
    types: np.ndarray

    @property
    def agent_ids(self) -> list[str]:
        return [self.scene.agents.ids[i] for i in self.sim_index]

    @property
    def eval_ids(self) -> list[str]:
        return [self.scene.agents.ids[self.sim_index[s]] for s in self.eval_slots]


def sim_agent_indices(scene: Scene) -> np.ndarray:
    """``[A_sim]`` scene agent indices that must be simulated: valid at ``current_index`` (§1)."""
    return np.flatnonzero(scene.agents.valid[:, scene.current_index])


def prepare_tracks(scene: Scene) -> SceneTracks:
    """Extract the sim agents' logged tracks and the evaluated set from ``scene``."""
    ci = scene.current_index
    if scene.num_steps - ci - 1 < 1:
        raise ProsimError(f"scene has no future steps after current_index {ci}", field="current_index")
    sim_index = sim_agent_indices(scene)
    ag = scene.agents
    wanted = {int(i) for i in scene.tracks_to_predict} | {scene.sdc_index}
    eval_slots = np.array([k for k, i in enumerate(sim_index) if int(i) in wanted], dtype=np.int64)
    if eval_slots.size == 0:
        raise ProsimError(
            "no evaluated agent (SDC or tracks_to_predict) is valid at the current step",
            path=scene.source.path,
            record=scene.source.record,
            field="tracks_to_predict",
        )
    size = ag.size[sim_index].astype(np.float64).copy()
    size[:, ci + 1 :] = size[:, ci : ci + 1]
    return SceneTracks(
        scene=scene,
        sim_index=sim_index,
        eval_slots=eval_slots,
        position=ag.position[sim_index].astype(np.float64),
        heading=ag.heading[sim_index].astype(np.float64),
        size=size,
        valid=ag.valid[sim_index].copy(),
        types=ag.types[sim_index].copy(),
    )


def road_edge_segments(scene: Scene, device: str | torch.device = "cpu") -> RoadEdgeSegments:
    """All road edges (boundary and median) of ``scene`` as segments (float32, scene frame)."""
    return RoadEdgeSegments.from_polylines(scene.map.polylines_of(MapFeatureKind.ROAD_EDGE)).to(device)


def check_simulated(
    tracks: SceneTracks,
    simulated: np.ndarray,
    agent_ids: Sequence[str] | None = None,
    where: str | None = None,
) -> np.ndarray:
    """Validate ``simulated [M, A_sim, F, 4]`` against the scene; returns it in sim-agent order (float64).

    With ``agent_ids`` (the submission's order) the agents are matched by id and reordered; an unknown,
    duplicate or missing id is an error naming it. ``F`` must be the scene's future length (80 for WOMD).
    """
    sim = np.asarray(simulated, dtype=np.float64)
    n_future = tracks.position.shape[1] - tracks.scene.current_index - 1
    n_agents = len(tracks.sim_index)
    sid = tracks.scene.scenario_id
    if sim.ndim != 4 or sim.shape[2] != n_future or sim.shape[3] != 4:
        raise RolloutMismatchError(
            f"simulated trajectories have shape {list(sim.shape)}; expected [M, {n_agents}, {n_future}, 4] "
            f"(x, y, z, heading) for scenario {sid}",
            path=where,
            field="simulated",
        )
    if sim.shape[0] < 1:
        raise RolloutMismatchError("no rollouts; expected M >= 1", path=where, field="simulated")
    if agent_ids is not None:
        ids = [str(i) for i in agent_ids]
        expected = tracks.agent_ids
        pos = {a: k for k, a in enumerate(ids)}
        if len(pos) != len(ids):
            dup = next(a for k, a in enumerate(ids) if ids.index(a) != k)
            raise RolloutMismatchError(f"agent id {dup!r} appears twice", path=where, field="agent_ids")
        missing = [a for a in expected if a not in pos]
        extra = [a for a in ids if a not in set(expected)]
        if missing or extra:
            raise RolloutMismatchError(
                f"agents do not match the scenario {sid}'s {n_agents} sim agents (valid at the current step): "
                f"missing {missing[:5]}{'...' if len(missing) > 5 else ''}, "
                f"unexpected {extra[:5]}{'...' if len(extra) > 5 else ''}",
                path=where,
                field="agent_ids",
            )
        if sim.shape[1] != len(ids):
            raise RolloutMismatchError(
                f"{sim.shape[1]} agents in the array but {len(ids)} ids", path=where, field="simulated"
            )
        sim = sim[:, [pos[a] for a in expected]]
    elif sim.shape[1] != n_agents:
        raise RolloutMismatchError(
            f"simulated trajectories have {sim.shape[1]} agents; scenario {sid} has {n_agents} sim agents "
            f"(valid at step {tracks.scene.current_index})",
            path=where,
            field="simulated",
        )
    bad = ~np.isfinite(sim)
    if bad.any():
        m, a, t, c = np.argwhere(bad)[0]
        raise RolloutMismatchError(
            f"non-finite value in rollout {m}, agent {tracks.agent_ids[a]!r}, step {t}, channel "
            f"{'xyzh'[c]}; expected finite numbers",
            path=where,
            field="simulated",
        )
    return sim


# --------------------------------------------------------------------------------------------------
# Features (§2)
# --------------------------------------------------------------------------------------------------


def _wrap(a: np.ndarray) -> np.ndarray:
    """``(a + pi) mod 2pi - pi`` (floor mod, the challenge's ``_wrap_angle``)."""
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


def central_diff(x: np.ndarray) -> np.ndarray:
    """``(x[i+1] - x[i-1]) / 2`` over the last axis, NaN at both ends (same shape)."""
    out = np.full(x.shape, np.nan, dtype=np.float64)
    out[..., 1:-1] = 0.5 * (x[..., 2:] - x[..., :-2])
    return out


def kinematic_features(position: np.ndarray, heading: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """Linear/angular speed and acceleration from ``position [..., T, 3]`` and ``heading [..., T]``.

    Central differences (2024+): ``linear_speed = |cd(xyz)| / dt`` (3-D, m/s), ``linear_acceleration =
    cd(speed) / dt`` (m/s²), ``angular_speed = wrap(2 cd(h)) / 2 / dt`` (rad/s), ``angular_acceleration =
    wrap(2 cd(dh_step)) / 2 / dt²`` (rad/s²). NaN where the stencil leaves the series. Shapes ``[..., T]``.
    """
    d = np.stack([central_diff(position[..., k]) for k in range(3)], axis=-1)
    speed = np.linalg.norm(d, axis=-1) / dt
    accel = central_diff(speed) / dt
    dh_step = _wrap(central_diff(heading) * 2.0) / 2.0
    d2h_step = _wrap(central_diff(dh_step) * 2.0) / 2.0
    return {
        "linear_speed": speed,
        "linear_acceleration": accel,
        "angular_speed": dh_step / dt,
        "angular_acceleration": d2h_step / dt**2,
    }


def time_to_collision(
    position: np.ndarray,
    heading: np.ndarray,
    size: np.ndarray,
    valid: np.ndarray,
    eval_slots: np.ndarray,
    dt: float,
) -> np.ndarray:
    """WOSAC time to collision with the object followed ahead, ``[S, E, T]`` seconds in ``[0, 5]``.

    Args:
        position: ``[S, A, T, 3]`` (only xy used); heading ``[S, A, T]``; size ``[S|1, A, T, 3]``;
            valid ``[S|1, A, T]`` of the other objects (the ego's own validity is not checked).
        eval_slots: ``[E]`` ego agents.

    The quirks are the challenge's (§2): heading difference not wrapped; 2-D speeds ``|cd(xy)|/dt``;
    no object followed, a non-positive or NaN relative speed → 5 s.
    """
    xy = position[..., :2]
    speed = np.linalg.norm(np.stack([central_diff(xy[..., 0]), central_diff(xy[..., 1])], -1), axis=-1) / dt
    e = eval_slots
    ego_xy, ego_h, ego_size, ego_speed = xy[:, e], heading[:, e], size[:, e], speed[:, e]  # [S, E, T, ..]
    yaw_diff = np.abs(heading[:, None, :, :] - ego_h[:, :, None, :])  # [S, E, A, T]
    c, s = np.abs(np.cos(yaw_diff)), np.abs(np.sin(yaw_diff))
    hl, hw = 0.5 * size[:, None, :, :, 0], 0.5 * size[:, None, :, :, 1]
    long_off = hl * c + hw * s
    lat_off = hl * s + hw * c
    rel = xy[:, None, :, :, :] - ego_xy[:, :, None, :, :]
    ch, sh = np.cos(ego_h)[:, :, None], np.sin(ego_h)[:, :, None]
    dx = ch * rel[..., 0] + sh * rel[..., 1]
    dy = -sh * rel[..., 0] + ch * rel[..., 1]
    long_dist = dx - 0.5 * ego_size[:, :, None, :, 0] - long_off
    lat_overlap = np.abs(dy) - 0.5 * ego_size[:, :, None, :, 1] - lat_off
    follow = (
        (long_dist > 0)
        & (yaw_diff <= TTC_MAX_HEADING_DIFF)
        & (lat_overlap < 0)
        & ((lat_overlap < -TTC_SMALL_OVERLAP_M) | (yaw_diff <= TTC_MAX_HEADING_DIFF_SMALL_OVERLAP))
    )
    follow &= np.broadcast_to(valid[:, None, :, :], follow.shape)
    masked = np.where(follow, long_dist, long_dist + FAR_DISTANCE)
    ahead = np.argmin(masked, axis=2)  # [S, E, T]
    dist = np.take_along_axis(masked, ahead[:, :, None, :], axis=2)[:, :, 0]
    other_speed = np.take_along_axis(
        np.broadcast_to(speed[:, None], masked.shape), ahead[:, :, None, :], axis=2
    )[:, :, 0]
    rel_speed = ego_speed - other_speed
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc = np.where(
            rel_speed > 0, np.minimum(dist / np.where(rel_speed > 0, rel_speed, 1.0), MAX_TTC_S), MAX_TTC_S
        )
    return ttc


def distance_to_nearest_object(
    position: torch.Tensor,
    heading: torch.Tensor,
    size: torch.Tensor,
    valid: torch.Tensor,
    eval_slots: np.ndarray,
    cutoff: float | None,
) -> torch.Tensor:
    """Signed distance between rounded boxes, min over the other valid agents: ``[S, E, T]`` metres.

    Inputs ``[S, A, T, ...]`` (torch); pairs with an invalid box, self pairs (and pairs certainly beyond
    ``cutoff``) count as 1e10.
    """
    pos = position[..., :2].permute(0, 2, 1, 3)  # [S, T, A, 2]
    d = pairwise_box_signed_distance(
        pos,
        heading.transpose(1, 2),
        size[..., 0].transpose(1, 2),
        size[..., 1].transpose(1, 2),
        valid.transpose(1, 2),
        query=torch.as_tensor(eval_slots),
        cutoff=cutoff,
        rounded=True,
    )
    return d.amin(-1).transpose(1, 2)  # [S, E, T]


def distance_to_road_edge(
    position: torch.Tensor,
    heading: torch.Tensor,
    size: torch.Tensor,
    segments: RoadEdgeSegments,
    z_stretch: float,
) -> torch.Tensor:
    """Max over the 4 bottom corners of the signed distance to the road edge (> 0 off-road), metres.

    Inputs ``[..., 3]`` centres, ``[...]`` headings, ``[..., 3]`` sizes; output ``[...]``. Invalid steps
    are not masked here (see :func:`compute_features`).
    """
    corners = box_corners(position[..., :2], heading, size[..., 0], size[..., 1])  # [..., 4, 2]
    z = (position[..., 2] - 0.5 * size[..., 2])[..., None, None].expand(*corners.shape[:-1], 1)
    pts = torch.cat([corners, z], dim=-1)
    sd = signed_distance_to_polylines(pts, segments, z_stretch=z_stretch)
    return sd.amax(-1)


@dataclass
class Features:
    """Per-object features of one sample set, future steps only.

    Attributes:
        series: name -> ``[S, E, F]`` time series (NaN where undefined).
        per_step: name -> ``[S, E, F]`` bool per-step flags (collision, offroad, TL violation).
        ade: ``[S, E]`` average displacement error (metres; only meaningful for sim samples).
    """

    series: dict[str, np.ndarray]
    per_step: dict[str, np.ndarray]
    ade: np.ndarray


def compute_features(
    tracks: SceneTracks,
    position: np.ndarray,
    heading: np.ndarray,
    valid: np.ndarray,
    segments: RoadEdgeSegments,
    config: RealismConfig,
) -> Features:
    """Compute every feature for ``S`` samples of the full series.

    Args:
        tracks: the scene's log (:func:`prepare_tracks`).
        position: ``[S, A, T, 3]`` full series (log history + future), scene frame, metres.
        heading: ``[S, A, T]`` radians.
        valid: ``[S, A, T]`` validity used for obstacles and road-edge masking.
    """
    scene = tracks.scene
    ci, dt = scene.current_index, scene.dt
    fut = slice(ci + 1, None)
    e = tracks.eval_slots
    size = np.broadcast_to(tracks.size[None], position.shape)
    kin = kinematic_features(position[:, e], heading[:, e], dt)
    series = {k: v[..., fut] for k, v in kin.items()}

    # interactive features on the future steps (history is the log for every sample)
    pos_f, head_f, size_f, valid_f = (
        position[:, :, fut],
        heading[:, :, fut],
        size[:, :, fut],
        valid[:, :, fut],
    )

    def tp(a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32)

    with torch.no_grad():
        dist = (
            distance_to_nearest_object(
                tp(pos_f), tp(head_f), tp(size_f), torch.as_tensor(valid_f), e, config.distance_cutoff_m
            )
            .double()
            .numpy()
        )
        dist = np.where(valid_f[:, e], dist, FAR_DISTANCE)
        road = (
            distance_to_road_edge(
                tp(pos_f[:, e]), tp(head_f[:, e]), tp(size_f[:, e]), segments, config.z_stretch
            )
            .double()
            .numpy()
        )
        road = np.where(valid_f[:, e], road, -FAR_DISTANCE)
    ttc = time_to_collision(position, heading, size, valid, e, dt)[..., fut]
    series.update(distance_to_nearest_object=dist, time_to_collision=ttc, distance_to_road_edge=road)
    per_step = {"collision_indication": dist < 0.0, "offroad_indication": road > 0.0}
    if any(f.name == "traffic_light_violation" for f in config.features):
        per_step["traffic_light_violation"] = traffic_light_violation(tracks, position[:, e], valid[:, e])[
            ..., fut
        ]

    # ADE over the 91-step series: 3-D error summed over log-valid steps / number of log-valid steps
    lv = tracks.valid[e]  # [E, T]
    err = np.linalg.norm(position[:, e] - tracks.position[None, e], axis=-1)
    ade = (err * lv).sum(-1) / np.maximum(lv.sum(-1), 1)
    return Features(series, per_step, ade)


def _nearest_segment_plus_quirk(xy: np.ndarray, a: np.ndarray, b: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Index ``[N]`` of the segment minimising the challenge's ``|(p - a) + clip(t)(b - a)|`` per point.

    That value is the distance from ``p`` to the point ``a - clip(t)(b - a)`` of the segment mirrored
    through ``a`` (``[a, 2a - b]``), which gives exact pruning bounds per chunk of Z-ordered points: a
    lower bound from the mirrored segment's bounding box, an upper bound ``|c - a| + |b - a|`` from the
    farthest chunk-box corner ``c``. Ties resolve to the lowest index, like a global argmin.
    """
    p = torch.as_tensor(xy, dtype=torch.float64)
    ta, tb = torch.as_tensor(a, dtype=torch.float64), torch.as_tensor(b, dtype=torch.float64)
    ab = tb - ta
    den = (ab * ab).sum(-1)
    den_safe = torch.where(den > 0, den, torch.ones_like(den))
    seg_len = torch.sqrt(den)
    mirror = 2 * ta - tb
    m_lo, m_hi = torch.minimum(ta, mirror), torch.maximum(ta, mirror)
    order = morton_order(p)
    out = torch.empty(p.shape[0], dtype=torch.long)
    for i in range(0, p.shape[0], chunk):
        rows = order[i : i + chunk]
        q = p[rows]
        lo, hi = q.amin(0), q.amax(0)
        corners = torch.stack([lo, torch.stack([lo[0], hi[1]]), hi, torch.stack([hi[0], lo[1]])])
        upper = (torch.linalg.vector_norm(corners[:, None] - ta[None], dim=-1).amax(0) + seg_len).amin()
        gap = torch.clamp_min(torch.maximum(m_lo - hi, lo - m_hi), 0.0)
        keep = (torch.linalg.vector_norm(gap, dim=-1) <= upper * (1 + 1e-9) + 1e-9).nonzero().squeeze(-1)
        ap = q[:, None] - ta[keep][None]
        t = torch.clamp(torch.where(den[keep] > 0, (ap * ab[keep]).sum(-1) / den_safe[keep], 0.0), 0.0, 1.0)
        quirk = torch.linalg.vector_norm(ap + t[..., None] * ab[keep], dim=-1)
        out[rows] = keep[quirk.argmin(-1)]
    return out.numpy()


def traffic_light_violation(tracks: SceneTracks, position: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Red-light running per step (2025 feature, §8), ``[S, E, T]`` bool over the full series.

    For each (object, step) the nearest surface-street lane is found with the challenge's formula
    ``|(p - a) + clip(t)(b - a)|`` (a quirk: a plus sign instead of the true point-to-segment distance).
    A violation at step ``t`` needs: the object valid, the lane's signal state at ``t`` STOP or ARROW_STOP,
    and the object's projection on the lane segment nearest to the lane's stop point going from below the
    stop point's projection at ``t-1`` to above it at ``t``. All False when the scene has no
    surface-street lane or no signal states.
    """
    scene = tracks.scene
    s_, e_, t_ = position.shape[:3]
    out = np.zeros((s_, e_, t_), dtype=bool)
    lanes = [
        int(i)
        for i in scene.map.indices_of(MapFeatureKind.LANE)
        if int(scene.map.subtypes[i]) == int(LaneType.SURFACE_STREET)
    ]
    sig = scene.signals
    if not lanes or sig.num_lanes == 0:
        return out
    seg_a, seg_b, seg_lane = [], [], []
    for li in lanes:
        pl = scene.map.polyline(li)[:, :2].astype(np.float64)
        if len(pl) < 2:
            continue
        seg_a.append(pl[:-1]), seg_b.append(pl[1:]), seg_lane.append(np.full(len(pl) - 1, li))
    if not seg_a:
        return out
    a, b, lane_of = np.concatenate(seg_a), np.concatenate(seg_b), np.concatenate(seg_lane)
    xy = position[..., :2].reshape(-1, 2)
    nearest = lane_of[_nearest_segment_plus_quirk(xy, a, b)].reshape(s_, e_, t_)
    red = (sig.states == int(SignalState.STOP)) | (sig.states == int(SignalState.ARROW_STOP))  # [L, T]
    for k in range(sig.num_lanes):
        li = int(sig.lane_index[k])
        if li < 0 or li not in set(lanes):
            continue
        pl = scene.map.polyline(li)[:, :2].astype(np.float64)
        stop = sig.stop_points[k, :2].astype(np.float64)
        # lane segment nearest to the stop point; project the stop point and the objects onto its line
        # (unclipped; comparing metric projections = comparing the challenge's relative t)
        sa, sb = pl[:-1], pl[1:]
        sab = sb - sa
        sden = np.maximum((sab**2).sum(-1), 1e-12)
        st = np.clip(((stop - sa) * sab).sum(-1) / sden, 0.0, 1.0)
        # the same "+" formula as the object-to-lane search (the challenge uses one helper for both)
        j = int(np.argmin(np.linalg.norm((stop - sa) + st[:, None] * sab, axis=-1)))
        direction = sab[j] / math.sqrt(sden[j])
        stop_proj = float((stop - sa[j]) @ direction)
        proj = (position[..., :2] - sa[j]) @ direction  # [S, E, T]
        crossed = np.zeros_like(out)
        crossed[..., 1:] = (proj[..., :-1] < stop_proj) & (proj[..., 1:] > stop_proj)
        on_lane = nearest == li
        out |= crossed & on_lane & valid & red[k][None, None, :t_]
    return out


# --------------------------------------------------------------------------------------------------
# Estimators and aggregation (§3, §4)
# --------------------------------------------------------------------------------------------------


def _bin_index(values: np.ndarray, spec: FeatureSpec) -> np.ndarray:
    """Histogram bin of each value: clipped to the range, ``[e_k, e_{k+1})``, last bin closed, NaN -> last."""
    edges = np.linspace(spec.min_val, spec.max_val, spec.num_bins + 1).astype(np.float32)
    v = np.clip(values.astype(np.float32), np.float32(spec.min_val), np.float32(spec.max_val))
    idx = np.searchsorted(edges, v, side="right") - 1
    idx = np.clip(idx, 0, spec.num_bins - 1)
    return np.where(np.isnan(v), spec.num_bins - 1, idx)


def histogram_log_likelihood(log_values: np.ndarray, sim_values: np.ndarray, spec: FeatureSpec) -> np.ndarray:
    """Per-object histogram log-likelihood of the log values (``independent_timesteps = true``).

    Args:
        log_values: ``[E, F]`` (or ``[E]``) log samples per object.
        sim_values: ``[M, E, F]`` (or ``[M, E]``) sim samples; each object's histogram pools all ``M·F``.

    Returns:
        ``log_values``-shaped ``ln p(bin(log value))`` with ``p_k = (n_k + c) / Σ (n_k + c)``.
    """
    e = log_values.shape[0]
    sim_bins = _bin_index(np.moveaxis(sim_values, 0, 1).reshape(e, -1), spec)  # [E, M*F]
    counts = np.zeros((e, spec.num_bins), dtype=np.float64)
    np.add.at(counts, (np.repeat(np.arange(e), sim_bins.shape[1]), sim_bins.reshape(-1)), 1.0)
    counts += spec.pseudocount
    prob = counts / counts.sum(-1, keepdims=True)
    log_bins = _bin_index(log_values.reshape(e, -1), spec)
    ll = np.log(np.take_along_axis(prob, log_bins, axis=1))
    return ll.reshape(log_values.shape)


def _shift_and(mask: np.ndarray) -> np.ndarray:
    """``m[t-1] & m[t+1]`` with False at both ends (the challenge's speed-validity rule)."""
    out = np.zeros_like(mask)
    out[..., 1:-1] = mask[..., :-2] & mask[..., 2:]
    return out


def feature_masks(log_valid: np.ndarray, types: np.ndarray, ttc_vehicles_only: bool) -> dict[str, np.ndarray]:
    """Averaging masks ``[E, F]`` for the time-series features from the future log validity (§4)."""
    speed = _shift_and(log_valid)
    accel = _shift_and(speed)
    ttc = log_valid & (types[:, None] == int(AgentType.VEHICLE)) if ttc_vehicles_only else log_valid
    return {
        "linear_speed": speed,
        "angular_speed": speed,
        "linear_acceleration": accel,
        "angular_acceleration": accel,
        "distance_to_nearest_object": log_valid,
        "distance_to_road_edge": log_valid,
        "time_to_collision": ttc,
    }


@dataclass
class RealismResult:
    """Scores of one scene.

    Attributes:
        scenario_id: the scene's id.
        challenge: the config reproduced.
        num_rollouts, num_sim_agents, num_evaluated: sizes.
        evaluated_ids: agent ids of the evaluated objects.
        likelihoods: feature -> likelihood in [0, 1] (``exp`` of the mean log-likelihood).
        metametric: ``Σ_f w_f · likelihood_f`` (the composite realism score).
        buckets: kinematic / interactive / map_based weighted means.
        ade, min_ade: metres (§4: mean over rollouts and objects; min over rollouts of the object mean).
        rates: simulated collision / offroad (/ traffic-light) rates: fraction of (rollout, object) pairs.
        log_rates: the same indications for the log itself (fraction of objects).
        per_object_log_likelihood: feature -> ``[E]`` mean log-likelihood per object (NaN if no valid step).
    """

    scenario_id: str | None
    challenge: str
    num_rollouts: int
    num_sim_agents: int
    num_evaluated: int
    evaluated_ids: list[str]
    likelihoods: dict[str, float]
    metametric: float
    buckets: dict[str, float]
    ade: float
    min_ade: float
    rates: dict[str, float]
    log_rates: dict[str, float]
    per_object_log_likelihood: dict[str, list[float]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def bucket_scores(likelihoods: Mapping[str, float], config: RealismConfig) -> dict[str, float]:
    """``Σ_{f∈bucket} w_f L_f / Σ_{f∈bucket} w_f`` per bucket (§5)."""
    out = {}
    for b in Bucket:
        fs = [f for f in config.features if f.bucket is b and f.weight > 0]
        w = sum(f.weight for f in fs)
        out[b.value] = float(sum(f.weight * likelihoods[f.name] for f in fs) / w) if w > 0 else float("nan")
    return out


def metametric(likelihoods: Mapping[str, float], config: RealismConfig) -> float:
    """The composite: ``Σ_f w_f · likelihood_f``."""
    return float(sum(f.weight * likelihoods[f.name] for f in config.features))


def score_scene(
    scene: Scene,
    simulated: np.ndarray,
    config: RealismConfig | None = None,
    *,
    agent_ids: Sequence[str] | None = None,
    where: str | None = None,
) -> RealismResult:
    """Score ``M`` simulated rollouts of one scene with the WOSAC realism meta-metric.

    Args:
        scene: the logged scene (its full agent arrays; sim agents = valid at ``current_index``).
        simulated: ``[M, A_sim, F, 4]`` future (x, y, z, heading) per rollout and sim agent, scene frame,
            metres / radians, ``F = num_steps - current_index - 1`` (80 for WOMD).
        config: the challenge settings (default 2024).
        agent_ids: the agent id of each row of ``simulated`` (matched to the scene); default: the sim
            agents in scene order.
        where: a file name for error messages.

    Returns:
        :class:`RealismResult`.
    """
    config = config or RealismConfig()
    tracks = prepare_tracks(scene)
    sim = check_simulated(tracks, simulated, agent_ids, where)
    m = sim.shape[0]
    ci = scene.current_index
    segments = road_edge_segments(scene)
    if segments.num_segments == 0:
        warn_counted(
            log,
            "realism.no_road_edges",
            "%d scenes had no road edges (distance_to_road_edge +1e10 there)",
            "scenario %s has no road edges: distance_to_road_edge is +1e10 everywhere",
            scene.scenario_id,
        )

    # log sample (S = 1, logged validity) and sim samples (S = M, history from the log, future valid)
    hist = slice(0, ci + 1)
    pos = np.concatenate(
        [
            np.broadcast_to(tracks.position[None, :, hist], (m,) + tracks.position[:, hist].shape),
            sim[..., :3],
        ],
        axis=2,
    )
    head = np.concatenate(
        [np.broadcast_to(tracks.heading[None, :, hist], (m,) + tracks.heading[:, hist].shape), sim[..., 3]],
        axis=2,
    )
    valid = np.concatenate(
        [
            np.broadcast_to(tracks.valid[None, :, hist], (m,) + tracks.valid[:, hist].shape),
            np.ones(sim.shape[:3], dtype=bool),
        ],
        axis=2,
    )
    all_pos = np.concatenate([tracks.position[None], pos], 0)
    all_head = np.concatenate([tracks.heading[None], head], 0)
    all_valid = np.concatenate([tracks.valid[None], valid], 0)
    feats = compute_features(tracks, all_pos, all_head, all_valid, segments, config)

    e = tracks.eval_slots
    log_valid = tracks.valid[e][:, ci + 1 :]  # [E, F]
    types = tracks.types[e]
    masks = feature_masks(log_valid, types, config.ttc_vehicles_only)
    likelihoods: dict[str, float] = {}
    per_object: dict[str, list[float]] = {}
    rates: dict[str, float] = {}
    log_rates: dict[str, float] = {}
    for spec in config.features:
        if spec.estimator is Estimator.HISTOGRAM:
            values = feats.series[spec.name]
            ll = histogram_log_likelihood(values[0], values[1:], spec)  # [E, F]
            mk = masks[spec.name]
            n = mk.sum()
            likelihoods[spec.name] = float(np.exp((ll * mk).sum() / n)) if n else float("nan")
            with np.errstate(invalid="ignore", divide="ignore"):
                per_object[spec.name] = ((ll * mk).sum(-1) / mk.sum(-1)).tolist()
        else:
            flags = feats.per_step[spec.name] & log_valid[None]
            if spec.name == "traffic_light_violation":
                flags = flags & (types[None, :, None] == int(AgentType.VEHICLE))
            ind = flags.any(-1).astype(np.float64)  # [S, E]
            ll = histogram_log_likelihood(ind[0], ind[1:], spec)  # [E]
            likelihoods[spec.name] = float(np.exp(ll.mean()))
            per_object[spec.name] = ll.tolist()
            key = spec.name.removesuffix("_indication")  # collision, offroad, traffic_light_violation
            rates[key] = float(ind[1:].mean())
            log_rates[key] = float(ind[0].mean())
    ade_sim = feats.ade[1:]  # [M, E]
    return RealismResult(
        scenario_id=scene.scenario_id,
        challenge=config.challenge.value,
        num_rollouts=m,
        num_sim_agents=len(tracks.sim_index),
        num_evaluated=len(e),
        evaluated_ids=tracks.eval_ids,
        likelihoods=likelihoods,
        metametric=metametric(likelihoods, config),
        buckets=bucket_scores(likelihoods, config),
        ade=float(ade_sim.mean()),
        min_ade=float(ade_sim.mean(1).min()),
        rates=rates,
        log_rates=log_rates,
        per_object_log_likelihood=per_object,
    )


def aggregate_results(
    results: Sequence[RealismResult], config: RealismConfig | None = None
) -> dict[str, Any]:
    """Dataset score: the plain mean over scenes of every field; buckets from the mean likelihoods (§5)."""
    config = config or RealismConfig()
    if not results:
        raise ProsimError("no scene results to aggregate", field="results")
    names = [f.name for f in config.features]
    lik = {n: float(np.mean([r.likelihoods[n] for r in results])) for n in names}
    rate_keys = sorted(set().union(*[r.rates for r in results]))
    return {
        "challenge": config.challenge.value,
        "num_scenes": len(results),
        "metametric": float(np.mean([r.metametric for r in results])),
        "likelihoods": lik,
        "buckets": bucket_scores(lik, config),
        "ade": float(np.mean([r.ade for r in results])),
        "min_ade": float(np.mean([r.min_ade for r in results])),
        "rates": {k: float(np.mean([r.rates[k] for r in results])) for k in rate_keys},
    }


# --------------------------------------------------------------------------------------------------
# Reference submissions
# --------------------------------------------------------------------------------------------------


class InvalidFill(str, Enum):
    """What a log-replay rollout holds at steps where the log has no observation (§6)."""

    #: the WOMD proto's values for an invalid state, (0, 0, 0) in the *source* frame, heading 0
    #: (what ``converters.scenario_to_joint_scene`` copies: the canonical WOSAC oracle)
    SOURCE_ZERO = "source_zero"
    #: hold the last valid pose (no ghost far away, but the agent stays present as an obstacle)
    HOLD = "hold"


def log_replay_rollouts(
    scene: Scene, num_rollouts: int = N_ROLLOUTS, invalid: InvalidFill | str = InvalidFill.SOURCE_ZERO
) -> np.ndarray:
    """The oracle submission: ``num_rollouts`` copies of the logged future, ``[M, A_sim, F, 4]``."""
    fill = InvalidFill(invalid)
    ci = scene.current_index
    idx = sim_agent_indices(scene)
    pos = scene.agents.position[idx, ci + 1 :].astype(np.float64)
    head = scene.agents.heading[idx, ci + 1 :].astype(np.float64)
    val = scene.agents.valid[idx, ci + 1 :]
    if fill is InvalidFill.SOURCE_ZERO:
        pos = np.where(val[..., None], pos, -np.asarray(scene.frame.origin, dtype=np.float64))
        head = np.where(val, head, 0.0)
    else:
        full_p = scene.agents.position[idx, :].astype(np.float64)
        full_h = scene.agents.heading[idx, :].astype(np.float64)
        full_v = scene.agents.valid[idx, :]
        t = np.arange(full_v.shape[1])
        last = np.maximum.accumulate(np.where(full_v, t[None], 0), axis=1)[:, ci + 1 :]
        pos = np.take_along_axis(full_p, last[..., None], axis=1)
        head = np.take_along_axis(full_h, last, axis=1)
    one = np.concatenate([pos, head[..., None]], axis=-1)
    return np.broadcast_to(one[None], (num_rollouts,) + one.shape).copy()


def lift_to_xyzh(scene: Scene, xy_heading: np.ndarray, agent_index: np.ndarray | None = None) -> np.ndarray:
    """Add z to 2-D rollouts ``[M, A, F, 3]`` (x, y, heading) -> ``[M, A, F, 4]``.

    z is each agent's logged z at ``current_index`` held over the future (2-D simulators have no z).
    ``agent_index`` gives each row's scene agent index (default: the sim agents in scene order).
    """
    arr = np.asarray(xy_heading, dtype=np.float64)
    if arr.ndim != 4 or arr.shape[-1] != 3:
        raise RolloutMismatchError(
            f"expected [M, A, F, 3] (x, y, heading), got {list(arr.shape)}", field="simulated"
        )
    idx = sim_agent_indices(scene) if agent_index is None else np.asarray(agent_index)
    z = scene.agents.position[idx, scene.current_index, 2].astype(np.float64)
    zz = np.broadcast_to(z[None, :, None, None], arr.shape[:3] + (1,))
    return np.concatenate([arr[..., :2], zz, arr[..., 2:3]], axis=-1)


class MissingAgents(str, Enum):
    """What :func:`simulated_from_arrays` does with sim agents absent from a rollout."""

    ERROR = "error"  #: raise :class:`RolloutMismatchError` naming them
    LOG = "log"  #: replay their log (as :func:`log_replay_rollouts`; they are obstacles only)


def simulated_from_arrays(
    scene: Scene,
    agent_ids: Sequence[str],
    position: np.ndarray,
    heading: np.ndarray,
    z: np.ndarray | None = None,
    valid: np.ndarray | None = None,
    *,
    invalid: InvalidFill | str = InvalidFill.SOURCE_ZERO,
    missing: MissingAgents | str = MissingAgents.ERROR,
) -> np.ndarray:
    """Build the metric's ``[M, A_sim, F, 4]`` input from a simulator's per-slot arrays.

    Args:
        scene: the logged scene.
        agent_ids: ``[A]`` id of each slot ("" or ids not in the scene's sim agents are ignored).
        position: ``[M, A, F, 2]`` scene-frame xy; heading ``[M, A, F]``; z ``[M, A, F]`` (default: each
            agent's logged z at ``current_index``, held); valid ``[M, A, F]`` (default all valid).
        invalid: where steps the rollout marks invalid are put. WOSAC requires every sim step to be
            present; SOURCE_ZERO (default) puts them at the source-frame origin, far from the scene,
            as the canonical log replay does; HOLD keeps the last valid pose (the current step's log
            pose if none).
        missing: what to do with sim agents that no slot carries (e.g. dropped by ``max_agents``).
    """
    fill, miss = InvalidFill(invalid), MissingAgents(missing)
    pos = np.asarray(position, dtype=np.float64)
    head = np.asarray(heading, dtype=np.float64)
    m, a, f = head.shape
    if pos.shape != (m, a, f, 2) or len(agent_ids) != a:
        raise RolloutMismatchError(
            f"position {list(pos.shape)}, heading {list(head.shape)} and {len(agent_ids)} "
            "agent ids disagree; expected [M, A, F, 2], [M, A, F] and A ids",
            field="simulated",
        )
    idx = sim_agent_indices(scene)
    ci = scene.current_index
    ids = [scene.agents.ids[i] for i in idx]
    slot_of = {str(k): s for s, k in enumerate(agent_ids) if str(k)}
    absent = [k for k in ids if k not in slot_of]
    if absent and miss is MissingAgents.ERROR:
        raise RolloutMismatchError(
            f"{len(absent)} of scenario {scene.scenario_id}'s {len(ids)} sim agents are not "
            f"in the rollout: {absent[:5]}{'...' if len(absent) > 5 else ''}",
            field="agent_ids",
        )
    out = log_replay_rollouts(scene, m, InvalidFill.SOURCE_ZERO)
    if out.shape[2] != f:
        raise RolloutMismatchError(
            f"rollout has {f} future steps; scenario {scene.scenario_id} has {out.shape[2]}",
            field="simulated",
        )
    vz = np.broadcast_to(
        scene.agents.position[idx, ci, 2].astype(np.float64)[None, :, None], (m, len(idx), f)
    )
    zz = None if z is None else np.asarray(z, dtype=np.float64)
    ok = np.ones((m, a, f), bool) if valid is None else np.asarray(valid, dtype=bool)
    far = -np.asarray(scene.frame.origin, dtype=np.float64)
    for k, agent in enumerate(ids):
        s = slot_of.get(agent)
        if s is None:
            continue
        xyz = np.concatenate([pos[:, s], (vz[:, k] if zz is None else zz[:, s])[..., None]], -1)
        h = head[:, s].copy()
        v = ok[:, s]
        if not v.all():
            if fill is InvalidFill.SOURCE_ZERO:
                xyz = np.where(v[..., None], xyz, far)
                h = np.where(v, h, 0.0)
            else:
                t = np.arange(f)
                last = np.maximum.accumulate(np.where(v, t[None], -1), axis=1)  # [M, F]
                start = np.concatenate(
                    [
                        scene.agents.position[idx[k], ci].astype(np.float64),
                        [float(scene.agents.heading[idx[k], ci])],
                    ]
                )
                full = np.concatenate([xyz, h[..., None]], -1)
                held = np.take_along_axis(full, np.maximum(last, 0)[..., None], axis=1)
                held = np.where((last >= 0)[..., None], held, start)
                xyz, h = held[..., :3], held[..., 3]
        out[:, k, :, :3] = xyz
        out[:, k, :, 3] = h
    return out


def simulated_from_rollout(
    scene: Scene,
    rollout: Any,
    b: int,
    where: str | None = None,
    *,
    invalid: InvalidFill | str = InvalidFill.SOURCE_ZERO,
    missing: MissingAgents | str = MissingAgents.ERROR,
) -> np.ndarray:
    """Scene ``b`` of a :class:`prosim.sim.Rollout` as the metric's ``[M, A_sim, F, 4]`` (x, y, z, heading),
    scene frame: the one Rollout -> WOSAC adapter (``prosim eval`` and rollout files use it).

    Slots map to scene agents through ``rollout.agent_index[b]`` (padding: ``agent_mask`` False or index
    -1); a slot's own ``agent_ids`` entry, where given, must name the same agent. Rows follow
    :func:`sim_agent_indices`; ``F`` = the scene's future length (a longer rollout is cut, a shorter one
    raises). Invalid steps and absent agents are handled as in :func:`simulated_from_arrays` (default: the
    source-frame origin with heading 0, exactly like :func:`log_replay_rollouts`, the canonical oracle; a
    missing sim agent raises). Every mismatch is a :class:`RolloutMismatchError` naming ``where``, the
    scenario and the agent.
    """
    miss = MissingAgents(missing)
    sim_idx = sim_agent_indices(scene)
    index = np.asarray(rollout.agent_index[b])
    mask = np.asarray(rollout.agent_mask[b])
    slot_of = {int(i): k for k, i in enumerate(index) if mask[k] and i >= 0}
    sid = scene.scenario_id or f"scene{b}"
    lacking = [scene.agents.ids[int(i)] for i in sim_idx if int(i) not in slot_of]
    if lacking and miss is MissingAgents.ERROR:
        raise RolloutMismatchError(
            f"scenario {sid} has {len(sim_idx)} agents valid at the current step but the rollout has "
            f"{len(slot_of)} agents and lacks {len(lacking)} of them (first {lacking[0]!r})",
            path=where,
            field=f"agent_ids[{b}]",
        )
    ids = np.asarray(rollout.agent_ids[b])
    slot_ids = [""] * len(index)
    for i, k in slot_of.items():
        if str(ids[k]) and str(ids[k]) != scene.agents.ids[i]:
            raise RolloutMismatchError(
                f"scenario {sid}: slot {k} is agent {str(ids[k])!r} but agent_index points at "
                f"{scene.agents.ids[i]!r}",
                path=where,
                field=f"agent_ids[{b}]",
            )
        slot_ids[k] = scene.agents.ids[i]
    f = scene.num_steps - scene.current_index - 1
    t = int(rollout.num_steps)
    if t < f:
        raise RolloutMismatchError(
            f"scenario {sid} has {f} future steps but the rollout covers {t}; realism needs the whole future",
            path=where,
            field="position",
        )
    try:
        return simulated_from_arrays(
            scene,
            slot_ids,
            np.asarray(rollout.position[b])[:, :, :f],
            np.asarray(rollout.heading[b])[:, :, :f],
            np.asarray(rollout.z[b])[:, :, :f],
            np.asarray(rollout.valid[b])[:, :, :f],
            invalid=invalid,
            missing=miss,
        )
    except RolloutMismatchError as err:
        raise err.with_context(path=where) from None
