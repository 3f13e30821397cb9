"""WOSAC-style realism metric: features, estimators, aggregation, the oracle ordering, the sample submission."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from prosim.errors import FormatError, ProsimError
from prosim.eval import realism as R
from prosim.eval import wosac_io
from prosim.geometry import RoadEdgeSegments
from prosim.scene import AgentType, LaneType, MapBuilder, MapFeatureKind, SceneSource, SignalState, make_scene

ORIGIN = np.array([1000.0, 2000.0, 10.0])
T, CI, DT = 91, 10, 0.1
M = 8  # rollouts in the synthetic tests (the challenge uses 32; fewer keeps the tests fast)


RADIUS = 150.0  # the road curves left around (0, RADIUS)


def _arc(s: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray]:
    """Points at arc length ``s`` along the road centre line, lateral offset ``d`` (left positive)."""
    th = s / RADIUS
    xy = np.stack([(RADIUS - d) * np.sin(th), RADIUS - (RADIUS - d) * np.cos(th)], -1)
    return xy, th


def synthetic_scene(with_signal: bool = False, seed: int = 0):
    """A curved 8 m wide two-lane road (radius 150 m, edges at lateral offsets -4 and +4 m) with 6 vehicles.

    Speeds vary smoothly per agent (so the kinematic histograms are non-trivial) and the agents follow the
    curve (so constant velocity drifts off the road); the SDC is agent 0, tracks_to_predict are agents
    1..3; agents 0, 2, 4 drive in the right lane (offset -2 m). Coordinates are offset by ORIGIN.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(T) * DT
    a = 6
    pos = np.zeros((a, T, 3))
    head = np.zeros((a, T))
    lanes = [-2.0, 2.0, -2.0, 2.0, -2.0, 2.0]
    s0 = [0.0, 5.0, 25.0, 30.0, 50.0, 55.0]
    for i in range(a):
        speed = (
            8.0 + 1.5 * i + (1.0 + 0.5 * rng.random()) * np.sin(2 * np.pi * (0.3 + 0.2 * rng.random()) * t)
        )
        s = s0[i] + np.concatenate([[0.0], np.cumsum(speed[:-1] * DT)])
        xy, th = _arc(s, lanes[i] + 0.3 * np.sin(0.5 * t + i))
        pos[i, :, :2] = xy
        head[i] = th
    vel = np.gradient(pos[..., :2], DT, axis=1)
    pos += ORIGIN
    size = np.broadcast_to(np.array([4.5, 2.0, 1.6]), (a, 3))
    s_map = np.arange(-50.0, 400.0, 2.0)
    z = np.zeros((len(s_map), 1))
    right, _ = _arc(s_map, -4.0)
    left, _ = _arc(s_map, 4.0)
    lane, _ = _arc(s_map, -2.0)
    mb = MapBuilder()
    mb.add(1, MapFeatureKind.ROAD_EDGE, np.concatenate([right, z], 1) + ORIGIN, subtype=1)
    mb.add(2, MapFeatureKind.ROAD_EDGE, (np.concatenate([left, z], 1) + ORIGIN)[::-1], subtype=1)
    mb.add(
        3, MapFeatureKind.LANE, np.concatenate([lane, z], 1) + ORIGIN, subtype=int(LaneType.SURFACE_STREET)
    )
    lane2, _ = _arc(s_map, 2.0)
    mb.add(
        4, MapFeatureKind.LANE, np.concatenate([lane2, z], 1) + ORIGIN, subtype=int(LaneType.SURFACE_STREET)
    )
    kw = {}
    if with_signal:
        stop, _ = _arc(np.array([60.0]), -2.0)
        kw = {
            "signal_lane_ids": np.array([3]),
            "signal_states": np.full((1, T), int(SignalState.STOP), np.int8),
            "signal_stop_points": np.concatenate([stop, [[0.0]]], 1) + ORIGIN,
        }
    return make_scene(
        scenario_id="synthetic",
        agent_ids=[str(100 + i) for i in range(a)],
        agent_types=np.full(a, int(AgentType.VEHICLE)),
        position=pos,
        heading=head,
        velocity=vel,
        size=size,
        valid=np.ones((a, T), bool),
        current_index=CI,
        sdc_index=0,
        source=SceneSource("test", "synthetic"),
        frame_name="test",
        map_builder=mb,
        tracks_to_predict=[1, 2, 3],
        **kw,
    )


def constant_velocity(scene, m: int = 32) -> np.ndarray:
    idx = R.sim_agent_indices(scene)
    ci = scene.current_index
    p = scene.agents.position[idx, ci].astype(float)
    v = scene.agents.velocity[idx, ci].astype(float)
    h = scene.agents.heading[idx, ci].astype(float)
    t = np.arange(1, scene.num_steps - ci) * scene.dt
    xy = p[:, None, :2] + v[:, None, :] * t[None, :, None]
    n = len(t)
    one = np.concatenate(
        [
            xy,
            np.broadcast_to(p[:, None, 2:3], (len(idx), n, 1)),
            np.broadcast_to(h[:, None, None], (len(idx), n, 1)),
        ],
        -1,
    )
    return np.broadcast_to(one[None], (m,) + one.shape).copy()


def noisy_log(scene, m: int = 32, sigma: float = 0.3, seed: int = 0) -> np.ndarray:
    """The log future with i.i.d. position jitter of ``sigma`` metres per step."""
    lr = R.log_replay_rollouts(scene, m)
    rng = np.random.default_rng(seed)
    lr[..., :2] += rng.normal(0, sigma, lr[..., :2].shape)
    return lr


@pytest.fixture(scope="module")
def scene():
    return synthetic_scene()


# -- features -----------------------------------------------------------------------------------------


def test_kinematics_of_a_known_trajectory() -> None:
    t = np.arange(91) * 0.1
    # straight line at 10 m/s plus a circle at 0.2 rad/s with speed 5 m/s
    line = np.stack([10 * t, np.zeros_like(t), np.zeros_like(t)], -1)
    w, r = 0.2, 25.0
    circle = np.stack([r * np.sin(w * t), r * (1 - np.cos(w * t)), np.zeros_like(t)], -1)
    pos = np.stack([line, circle])
    head = np.stack([np.zeros_like(t), R._wrap(w * t)])
    k = R.kinematic_features(pos, head, 0.1)
    assert np.isnan(k["linear_speed"][:, [0, 90]]).all()
    assert np.isnan(k["linear_acceleration"][:, [0, 1, 89, 90]]).all()
    np.testing.assert_allclose(k["linear_speed"][0, 1:-1], 10.0, atol=1e-9)
    np.testing.assert_allclose(k["linear_acceleration"][0, 2:-2], 0.0, atol=1e-9)
    np.testing.assert_allclose(k["linear_speed"][1, 1:-1], r * w * np.sinc(w * 0.1 / np.pi), atol=1e-6)
    np.testing.assert_allclose(k["angular_speed"][1, 1:-1], w, atol=1e-9)
    np.testing.assert_allclose(k["angular_acceleration"][1, 2:-2], 0.0, atol=1e-6)
    # heading wrap across +-pi does not create a spike
    h = R._wrap(np.pi - 0.05 + 0.01 * np.arange(91))
    ang = R.kinematic_features(np.zeros((1, 91, 3)), h[None], 0.1)["angular_speed"]
    np.testing.assert_allclose(ang[0, 1:-1], 0.1, atol=1e-9)


def test_time_to_collision_for_a_follower_closing_in() -> None:
    t = np.arange(91) * 0.1
    # ego at 10 m/s, leader 15 m ahead at 5 m/s in the same lane, a third car in the next lane
    x = np.stack([10 * t, 15 + 5 * t, 8 + 2 * t])
    y = np.stack([np.zeros_like(t), np.zeros_like(t), np.full_like(t, 4.0)])
    pos = np.stack([x, y, np.zeros_like(x)], -1)[None]
    head = np.zeros((1, 3, 91))
    size = np.broadcast_to(np.array([4.0, 2.0, 1.5]), (1, 3, 91, 3))
    ttc = R.time_to_collision(pos, head, size, np.ones((1, 3, 91), bool), np.array([0, 2]), 0.1)
    gap = 15 + 5 * t - 10 * t - 4.0  # centre gap minus two half lengths
    expected = np.minimum(gap / 5.0, 5.0)
    k = slice(1, 60)
    np.testing.assert_allclose(ttc[0, 0, k], np.where(gap[k] > 0, expected[k], 5.0), atol=1e-9)
    assert ttc[0, 0, 90] == 5.0  # last step: NaN speed -> 5 s
    assert (ttc[0, 1] == 5.0).all()  # the car in the next lane follows nobody
    # a leader facing the other way (yaw difference > 75 deg) is not followed
    head2 = head.copy()
    head2[0, 1] = np.pi
    ttc2 = R.time_to_collision(pos, head2, size, np.ones((1, 3, 91), bool), np.array([0]), 0.1)
    assert (ttc2 == 5.0).all()


def test_collision_flag_for_a_planted_overlap(scene) -> None:
    sim = R.log_replay_rollouts(scene, M)
    # agent 1 (evaluated) sits on top of the SDC's logged pose for 10 future steps in every rollout
    sim[:, 1, 30:40] = sim[:, 0, 30:40]
    res = R.score_scene(scene, sim)
    base = R.score_scene(scene, R.log_replay_rollouts(scene, M))
    assert base.rates["collision"] == 0.0 and base.log_rates["collision"] == 0.0
    assert res.rates["collision"] == pytest.approx(0.5)  # SDC and agent 1, of 4 evaluated
    mismatch = math.log(0.001 / (M + 0.002))
    agree = math.log((M + 0.001) / (M + 0.002))
    assert res.likelihoods["collision_indication"] == pytest.approx(math.exp((2 * mismatch + 2 * agree) / 4))
    assert res.per_object_log_likelihood["collision_indication"][0] == pytest.approx(mismatch)
    # the feature itself: overlapping rounded boxes -> negative distance
    tracks = R.prepare_tracks(scene)
    ci = scene.current_index
    pos = np.concatenate([tracks.position[None, :, : ci + 1], sim[:1, ..., :3]], 2)
    head = np.concatenate([tracks.heading[None, :, : ci + 1], sim[:1, ..., 3]], 2)
    f = R.compute_features(
        tracks, pos, head, np.ones(pos.shape[:3], bool), R.road_edge_segments(scene), R.RealismConfig()
    )
    d = f.series["distance_to_nearest_object"][0]
    assert (d[0, 30:40] < 0).all() and (d[0, 41:] > 0).all()
    # identical boxes: the rounded-box distance is -(width - 2s) - 2s = -width... of the core, minus 2s
    s = 0.35 * 2.0
    assert d[0, 35] == pytest.approx(-(2.0 - 2 * s) - 2 * s, abs=1e-4)


def test_offroad_flag_and_distance_for_a_box_beyond_the_edge(scene) -> None:
    org = np.asarray(scene.frame.origin)
    sim = R.log_replay_rollouts(scene, M)
    # agent 2 drives 2 m beyond the left road edge (lateral offset 6 m), along the road
    xy, th = _arc(np.linspace(40, 100, 80), 6.0)
    sim[:, 2, :, :2] = xy + ORIGIN[:2] - org[:2]
    sim[:, 2, :, 3] = th
    res = R.score_scene(scene, sim)
    assert res.rates["offroad"] == pytest.approx(0.25)
    assert res.log_rates["offroad"] == 0.0
    # the feature on a straight edge: corners up to 3 m beyond the edge -> +3 m (off-road positive)
    edge = RoadEdgeSegments.from_polylines(
        [np.array([[50.0, 4.0, 0.0], [-50.0, 4.0, 0.0]]), np.array([[-50.0, -4.0, 0.0], [50.0, -4.0, 0.0]])]
    )
    box = torch.tensor([[4.5, 2.0, 1.6]])
    d = R.distance_to_road_edge(torch.tensor([[0.0, 6.0, 0.8]]), torch.zeros(1), box, edge, 3.0)
    assert d.item() == pytest.approx(3.0, abs=1e-5)
    on_road = R.distance_to_road_edge(torch.tensor([[0.0, 0.0, 0.8]]), torch.zeros(1), box, edge, 3.0)
    assert on_road.item() == pytest.approx(-3.0, abs=1e-5)  # 1 m half width, 4 m to each edge
    assert R.prepare_tracks(scene).eval_ids == ["100", "101", "102", "103"]


# -- estimators ---------------------------------------------------------------------------------------


def test_histogram_estimator_bins_pseudocounts_and_nan() -> None:
    spec = R.WOSAC_2024_FEATURES[0]  # linear speed: 0..25, 10 bins
    sim = np.array([[[1.0, 1.0, np.nan, 30.0]]])  # one object: bins 0, 0, last (NaN), last (clipped)
    ll = R.histogram_log_likelihood(np.array([[1.0, 24.0, np.nan, -3.0]]), sim, spec)
    p0 = (2 + 0.1) / (4 + 1.0)
    p9 = (2 + 0.1) / (4 + 1.0)
    assert ll[0].tolist() == pytest.approx([math.log(p0), math.log(p9), math.log(p9), math.log(p0)])
    assert R._bin_index(np.array([0.0, 2.5, 25.0, np.nan]), spec).tolist() == [0, 1, 9, 9]
    bern = R.WOSAC_2024_FEATURES[5]
    ll = R.histogram_log_likelihood(np.array([1.0]), np.zeros((32, 1)), bern)
    assert ll[0] == pytest.approx(-10.3735, abs=1e-3)  # the spec's systematic-mismatch value


def test_configs_document_the_challenge_weights() -> None:
    c24, c25 = R.RealismConfig.for_challenge("2024"), R.RealismConfig.for_challenge("2025")
    assert sum(f.weight for f in c24.features) == pytest.approx(1.0)
    assert sum(f.weight for f in c25.features) == pytest.approx(1.0)
    assert c25.feature("distance_to_road_edge").weight == 0.05 and c25.ttc_vehicles_only
    assert {
        b: round(sum(f.weight for f in c24.features if f.bucket.value == b), 6)
        for b in ("kinematic", "interactive", "map_based")
    } == {"kinematic": 0.2, "interactive": 0.45, "map_based": 0.35}


# -- whole metric ---------------------------------------------------------------------------------------


def test_log_replay_beats_noisy_and_constant_velocity_on_a_synthetic_scene(scene) -> None:
    log = R.score_scene(scene, R.log_replay_rollouts(scene, M))
    cv = R.score_scene(scene, constant_velocity(scene, M))
    noisy = R.score_scene(scene, noisy_log(scene, M))
    assert log.ade == 0.0 and log.min_ade == 0.0
    for name, v in log.likelihoods.items():
        assert 0.0 <= v <= 1.0
        assert v >= cv.likelihoods[name] - 1e-9, name
    assert log.metametric > cv.metametric + 0.2
    assert log.buckets["kinematic"] > cv.buckets["kinematic"] + 0.2
    assert log.buckets["map_based"] > cv.buckets["map_based"] + 0.5  # constant velocity leaves the curve
    assert log.metametric > noisy.metametric + 0.03
    assert log.buckets["kinematic"] > noisy.buckets["kinematic"] + 0.05
    assert noisy.ade > 0 and noisy.min_ade <= noisy.ade
    assert log.metametric == pytest.approx(
        sum(f.weight * log.likelihoods[f.name] for f in R.WOSAC_2024_FEATURES)
    )


def test_ade_counts_history_steps_in_the_denominator(scene) -> None:
    sim = R.log_replay_rollouts(scene, M)
    sim[..., 0] += 1.0
    res = R.score_scene(scene, sim)
    assert res.ade == pytest.approx(80 / 91)
    assert res.min_ade == pytest.approx(80 / 91)


def test_agent_ids_reorder_and_mismatches_are_clear_errors(scene) -> None:
    sim = R.log_replay_rollouts(scene, 4)
    ids = list(R.prepare_tracks(scene).agent_ids)
    perm = [5, 3, 1, 0, 2, 4]
    a = R.score_scene(scene, sim)
    b = R.score_scene(scene, sim[:, perm], agent_ids=[ids[i] for i in perm])
    assert a.likelihoods == b.likelihoods
    with pytest.raises(R.RolloutMismatchError, match="6 sim agents"):
        R.score_scene(scene, sim[:, :5])
    with pytest.raises(R.RolloutMismatchError, match="missing"):
        R.score_scene(scene, sim, agent_ids=ids[:5] + ["999"])
    with pytest.raises(R.RolloutMismatchError, match=r"expected \[M, 6, 80, 4\]"):
        R.score_scene(scene, sim[:, :, :70])
    bad = sim.copy()
    bad[1, 2, 3, 0] = np.nan
    with pytest.raises(R.RolloutMismatchError, match="rollout 1, agent '102', step 3"):
        R.score_scene(scene, bad)
    assert issubclass(R.RolloutMismatchError, ProsimError)


def test_2025_traffic_light_violation() -> None:
    sc = synthetic_scene(with_signal=True)
    cfg = R.RealismConfig.for_challenge(R.Challenge.WOSAC_2025)
    log = R.score_scene(sc, R.log_replay_rollouts(sc, M), cfg)
    # agents in the y = -2 lane cross the stop line at x = 60 under a red light in the log
    tracks = R.prepare_tracks(sc)
    viol = R.traffic_light_violation(
        tracks, tracks.position[None, tracks.eval_slots], tracks.valid[None, tracks.eval_slots]
    )
    crossed = viol[0].any(-1)
    assert crossed.tolist() == [True, False, True, False]  # agents 0 and 2 drive in the signalised lane
    assert viol[0].sum(-1).tolist() == [1, 0, 1, 0]  # one crossing step each
    assert log.log_rates["traffic_light_violation"] == 0.5
    assert log.likelihoods["traffic_light_violation"] == pytest.approx((M + 0.001) / (M + 0.002))
    # a simulation that stops every agent at its current pose never runs the light
    stopped = R.log_replay_rollouts(sc, M)
    stopped[:] = np.concatenate([tracks.position[:, CI], tracks.heading[:, CI, None]], -1)[None, :, None]
    res = R.score_scene(sc, stopped, cfg)
    assert res.rates["traffic_light_violation"] == 0.0
    two_mismatches = (2 * math.log(0.001 / (M + 0.002)) + 2 * math.log((M + 0.001) / (M + 0.002))) / 4
    assert res.likelihoods["traffic_light_violation"] == pytest.approx(math.exp(two_mismatches))
    assert "traffic_light_violation" not in R.score_scene(sc, stopped).likelihoods  # not in 2024


def test_aggregate_results(scene) -> None:
    a = R.score_scene(scene, R.log_replay_rollouts(scene, M))
    b = R.score_scene(scene, constant_velocity(scene, M))
    agg = R.aggregate_results([a, b])
    assert agg["num_scenes"] == 2
    assert agg["metametric"] == pytest.approx((a.metametric + b.metametric) / 2)
    assert agg["likelihoods"]["linear_speed"] == pytest.approx(
        (a.likelihoods["linear_speed"] + b.likelihoods["linear_speed"]) / 2
    )
    with pytest.raises(ProsimError):
        R.aggregate_results([])


def test_submission_roundtrip(tmp_path: Path, scene) -> None:
    sim = noisy_log(scene, 3)
    out = wosac_io.write_submission(tmp_path / "sub.binproto", [scene], [sim], method_name="test")
    subs = wosac_io.read_submission(out)
    assert list(subs) == ["synthetic"] and subs["synthetic"].num_rollouts == 3
    np.testing.assert_allclose(
        subs["synthetic"].trajectories[..., :3], sim[..., :3] + np.asarray(scene.frame.origin), atol=1e-3
    )
    back = wosac_io.align_to_scene(subs["synthetic"], scene)
    np.testing.assert_allclose(back, sim, atol=2e-3)
    (tmp_path / "bad.binproto").write_bytes(b"\x0a\xff\xff\xff")
    with pytest.raises(FormatError, match="bad.binproto"):
        wosac_io.read_submission(tmp_path / "bad.binproto")
    with pytest.raises(FormatError, match="no rollouts for scenario"):
        wosac_io.score_submission(out, [scene.replace(scenario_id="other")])


# -- real WOMD: the Waymo sample submission and the oracle ordering ------------------------------------

#: Our scores for Waymo's sample submission (scenario 637f20cafde22ff8, 2024 config). The submission is a
#: noisy constant-heading extrapolation (per-step position jitter of ~0.3 m): low kinematic scores,
#: collisions in 69 % of the (rollout, object) pairs (the SDC collides in every rollout, never in the log)
#: and off-road rollouts (27 %).
SAMPLE_SUBMISSION_2024 = {
    "linear_speed": 0.64715,
    "linear_acceleration": 0.12931,
    "angular_speed": 0.06160,
    "angular_acceleration": 0.30928,
    "distance_to_nearest_object": 0.23721,
    "collision_indication": 0.05287,
    "time_to_collision": 0.78368,
    "distance_to_road_edge": 0.40215,
    "offroad_indication": 0.07357,
}


@pytest.fixture(scope="module")
def womd_scene(womd_dir: Path):
    from prosim.io import open_source

    return open_source(womd_dir / "motion_data_one_scenario.tfrecord").load(0)


@pytest.mark.data
def test_sample_submission_scores(womd_dir: Path, womd_scene) -> None:
    start = time.perf_counter()
    (res,) = wosac_io.score_submission(womd_dir / "sim_agents_test_submission.binproto", [womd_scene])
    elapsed = time.perf_counter() - start
    assert res.scenario_id == "637f20cafde22ff8"
    assert res.num_rollouts == 32 and res.num_sim_agents == 50 and res.num_evaluated == 4
    for name, v in res.likelihoods.items():
        assert np.isfinite(v) and 0.0 <= v <= 1.0
        assert v == pytest.approx(SAMPLE_SUBMISSION_2024[name], abs=2e-3), name
    assert res.metametric == pytest.approx(0.2313, abs=1e-3)
    assert res.ade == pytest.approx(2.505, abs=0.01) and res.min_ade == pytest.approx(2.085, abs=0.01)
    assert res.rates == pytest.approx({"collision": 0.6875, "offroad": 0.265625})
    assert elapsed < 120.0  # a few seconds on an idle 2-core machine; generous for loaded CI


@pytest.mark.data
def test_log_replay_tops_constant_velocity_on_womd(womd_scene) -> None:
    # 8 rollouts keep this fast; with 32 the oracle scores 0.8070 (kinematic 0.625), see the README
    log = R.score_scene(womd_scene, R.log_replay_rollouts(womd_scene, M))
    cv = R.score_scene(womd_scene, constant_velocity(womd_scene, M))
    # Waymo's metrics_test: "The log scenario contains one colliding object over a total 4 objects."
    assert log.rates["collision"] == 0.25 and log.rates["offroad"] == 0.0
    assert log.ade == 0.0
    for name, v in log.likelihoods.items():
        assert v >= cv.likelihoods[name] - 1e-9, name
    assert log.metametric > cv.metametric + 0.3
    assert log.buckets["kinematic"] > cv.buckets["kinematic"] + 0.3
    assert 0.55 < log.buckets["kinematic"] < 0.75  # the oracle is not 1 (spec section 6)
    # holding the last pose at log gaps creates ghost obstacles and collisions (spec section 6)
    hold = R.score_scene(womd_scene, R.log_replay_rollouts(womd_scene, M, invalid="hold"))
    assert hold.rates["collision"] > log.rates["collision"]
    assert hold.likelihoods["collision_indication"] < 0.5 < log.likelihoods["collision_indication"]


def test_simulated_from_simulator_arrays(scene) -> None:
    lr = R.log_replay_rollouts(scene, 2)
    ids = R.prepare_tracks(scene).agent_ids
    # slots in another order, plus a padding slot
    order = [3, 1, 0, 2, 5, 4]
    xy = np.concatenate([lr[:, order, :, :2], np.zeros((2, 1, 80, 2))], 1)
    h = np.concatenate([lr[..., 3][:, order], np.zeros((2, 1, 80))], 1)
    z = np.concatenate([lr[..., 2][:, order], np.zeros((2, 1, 80))], 1)
    slots = [ids[i] for i in order] + [""]
    np.testing.assert_allclose(R.simulated_from_arrays(scene, slots, xy, h, z), lr)
    valid = np.ones(h.shape, bool)
    valid[:, 0, 50:] = False  # slot 0 = agent ids[3] vanishes after step 50
    far = R.simulated_from_arrays(scene, slots, xy, h, z, valid)
    np.testing.assert_allclose(
        far[:, 3, 50:, :3], np.broadcast_to(-np.asarray(scene.frame.origin), (2, 30, 3))
    )
    held = R.simulated_from_arrays(scene, slots, xy, h, z, valid, invalid="hold")
    np.testing.assert_allclose(held[:, 3, 50:], np.broadcast_to(lr[:, 3, 49:50], (2, 30, 4)))
    with pytest.raises(R.RolloutMismatchError, match=r"not in the rollout: \['104'\]"):
        R.simulated_from_arrays(scene, slots[:5] + ["", ""], xy, h, z)
    filled = R.simulated_from_arrays(scene, slots[:5] + ["", ""], xy, h, z, missing="log")
    np.testing.assert_allclose(filled, lr)


def test_nearest_lane_plus_quirk_pruning_matches_brute_force() -> None:
    rng = np.random.default_rng(3)
    a = rng.uniform(-100, 100, (400, 2))
    b = a + rng.normal(0, 3, (400, 2))
    xy = rng.uniform(-110, 110, (700, 2))
    ap = xy[:, None] - a[None]
    ab = b - a
    t = np.clip((ap * ab).sum(-1) / (ab**2).sum(-1), 0, 1)
    brute = np.argmin(np.linalg.norm(ap + t[..., None] * ab, axis=-1), axis=1)
    np.testing.assert_array_equal(R._nearest_segment_plus_quirk(xy, a, b), brute)
