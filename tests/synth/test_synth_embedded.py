"""The embedded default scenes: readable without SUMO, realistic, small."""

from __future__ import annotations

import numpy as np
import pytest

from prosim.scene import AgentType, MapFeatureKind, wrap_angle
from prosim.synth import embedded_scenes, embedded_scenes_dir
from prosim.synth.stats import corpus_stats


@pytest.fixture(scope="module")
def scenes():  # type: ignore[no-untyped-def]
    ds = embedded_scenes()
    return [ds.load(i) for i in range(len(ds))]


def test_embedded_set_is_small_and_mixed(scenes) -> None:  # type: ignore[no-untyped-def]
    total = sum(p.stat().st_size for p in embedded_scenes_dir().rglob("*") if p.is_file())
    assert total <= 10 * 1024 * 1024
    assert 12 <= len(scenes) <= 40
    kinds = {s.scenario_id.split("-")[3] for s in scenes}
    assert kinds >= {"intersection", "tjunction", "merge", "grid", "spider", "random"}
    assert len({s.scenario_id for s in scenes}) == len(scenes)


def test_embedded_scenes_follow_womd_layout(scenes) -> None:  # type: ignore[no-untyped-def]
    for s in scenes:
        assert s.num_steps == 91 and s.current_index == 10 and s.dt == pytest.approx(0.1)
        assert s.frame.name == "sumo_network"
        assert s.agents.types[s.sdc_index] == AgentType.VEHICLE
        assert s.agents.valid[s.sdc_index].all()
        # the scene frame is centred on the SDC at the current step
        np.testing.assert_allclose(s.agents.position[s.sdc_index, s.current_index, :2], 0.0, atol=1e-3)
        assert s.sdc_index in set(s.tracks_to_predict.tolist())
        counts = s.map.counts_by_kind()
        assert counts["lane"] > 0 and counts["road_edge"] > 0 and counts["road_line"] > 0
        # sizes from the vType, never zero (libsumo reports none for pedestrians on crossings)
        v = s.agents.valid
        assert (s.agents.size[v] > 0).all()
        assert np.isfinite(s.map.speed_limit[s.map.kinds == MapFeatureKind.LANE]).all()


def test_embedded_scenes_are_physically_plausible(scenes) -> None:  # type: ignore[no-untyped-def]
    stats = corpus_stats(scenes)
    assert stats.overlap_rate < 0.01
    assert stats.max_vehicle_heading_step <= 0.35
    for s in scenes:
        ag = s.agents
        veh = ag.types == AgentType.VEHICLE
        both = ag.valid[:, 1:] & ag.valid[:, :-1]
        step = np.linalg.norm(np.diff(ag.position[..., :2], axis=1), axis=-1)
        assert (step[both & veh[:, None]] < 4.5).all()  # < 45 m/s: no teleport jumps
        dh = np.abs(wrap_angle(np.diff(ag.heading, axis=1)))
        assert (dh[both & veh[:, None]] <= 0.35).all()
    assert stats.agents["pedestrian"] > 0 and stats.agents["cyclist"] > 0
    assert stats.parked_cars > 0 and stats.left_turns + stats.right_turns > 0


def test_signals_and_stop_signs_are_present(scenes) -> None:  # type: ignore[no-untyped-def]
    assert any(s.signals.num_lanes_with_states > 0 for s in scenes)
    assert any(s.map.counts_by_kind()["crosswalk"] > 0 for s in scenes)
    lanes_typed = {int(t) for s in scenes for t in s.map.subtypes[s.map.kinds == MapFeatureKind.LANE]}
    assert 2 in lanes_typed  # surface street


def test_parked_cars_stand_on_the_kerbside_lane(scenes) -> None:  # type: ignore[no-untyped-def]
    from prosim.scene import LaneType

    checked = 0
    for s in scenes:
        ids = np.array([i.startswith("parked_") for i in s.agents.ids])
        if not ids.any():
            continue
        m = s.map
        lanes = m.indices_of(MapFeatureKind.LANE)
        drive = np.concatenate(
            [m.polyline(int(f))[:, :2] for f in lanes if m.subtypes[f] != LaneType.BIKE_LANE]
        )
        bikes = [m.polyline(int(f))[:, :2] for f in lanes if m.subtypes[f] == LaneType.BIKE_LANE]
        pos = s.agents.position[ids, s.current_index, :2]
        assert (np.linalg.norm(s.agents.velocity[ids], axis=-1) < 0.05).all()
        d_drive = np.linalg.norm(pos[:, None] - drive[None], axis=-1).min(axis=1)
        assert ((d_drive > 2.0) & (d_drive < 4.0)).all()  # beside the rightmost travel lane
        if bikes:
            d_bike = np.linalg.norm(pos[:, None] - np.concatenate(bikes)[None], axis=-1).min(axis=1)
            assert (d_bike > 1.2).all()  # not on the bike lane
        checked += int(ids.sum())
    assert checked > 0
