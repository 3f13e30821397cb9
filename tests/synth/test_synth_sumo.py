"""Scene generation with SUMO (skipped when the SUMO extra is not installed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from prosim.scene import AgentType, MapFeatureKind, wrap_angle
from prosim.synth.sumo_env import sumo_available

pytestmark = [
    pytest.mark.sumo,
    pytest.mark.skipif(not sumo_available(), reason="SUMO extra not installed (pip install prosim[sumo])"),
]


def _files(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def _synth(out: Path, *args: str) -> None:
    from prosim.cli import main

    assert main(["synth", "--out", str(out), "--no-progress", *args]) == 0


@pytest.fixture(scope="module")
def mixed(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """Eight scenes, one per simulation, over all six templates."""
    from prosim.io.cache import NativeDataset

    out = tmp_path_factory.mktemp("mixed") / "c"
    _synth(out, "--n", "8", "--seed", "11", "--windows", "1", "--workers", "2")
    ds = NativeDataset(out)
    return [ds.load(i) for i in range(len(ds))]


def test_same_seed_is_bit_identical_and_other_seed_differs(tmp_path: Path) -> None:
    _synth(tmp_path / "a", "--n", "4", "--seed", "7")
    _synth(tmp_path / "b", "--n", "4", "--seed", "7", "--workers", "2")
    _synth(tmp_path / "c", "--n", "4", "--seed", "8")
    a, b, c = (_files(tmp_path / k) for k in "abc")
    assert a == b
    from prosim.io.cache import NativeDataset

    sa, sc = NativeDataset(tmp_path / "a"), NativeDataset(tmp_path / "c")
    assert len(sa) == len(sc) == 4
    assert sa.scenario_ids != sc.scenario_ids
    pa, pc = sa.load(0).agents.position, sc.load(0).agents.position
    assert pa.shape != pc.shape or not np.array_equal(pa, pc)


def test_resume_gives_the_same_corpus(tmp_path: Path) -> None:
    _synth(tmp_path / "full", "--n", "6", "--seed", "5", "--shard-size", "2", "--windows", "3")
    part = tmp_path / "part"
    _synth(part, "--n", "6", "--seed", "5", "--shard-size", "2", "--windows", "3")
    # simulate a kill after two complete shards: no manifest / index, last shard gone
    (part / "manifest.json").unlink()
    (part / "index.parquet").unlink()
    for suffix in (".bin", ".json"):
        (part / "shards" / f"shard-00002{suffix}").unlink()
    _synth(part, "--n", "6", "--seed", "5", "--shard-size", "2", "--windows", "3")
    assert _files(part) == _files(tmp_path / "full")


def test_a_finished_corpus_is_not_regenerated_and_another_seed_is_refused(tmp_path: Path) -> None:
    from prosim.errors import ProsimError
    from prosim.synth.generate import SynthConfig, synthesize_to_cache

    out = tmp_path / "c"
    config = SynthConfig(seed=5)
    first = synthesize_to_cache(3, out, config, shard_size=2)  # 3 scenes: the last shard is partial
    assert (first.scenes, first.resumed) == (3, 0) and first.jobs >= 1
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    again = synthesize_to_cache(3, out, config, shard_size=2)
    assert (again.scenes, again.jobs, again.resumed) == (3, 0, 3)
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} == before
    for other in (SynthConfig(seed=6), SynthConfig(seed=5, kinds=("merge",))):
        with pytest.raises(ProsimError, match="resume with the arguments that wrote it"):
            synthesize_to_cache(3, out, other, shard_size=2)
        with pytest.raises(ProsimError, match="resume with the arguments that wrote it"):
            synthesize_to_cache(5, out, other, shard_size=2)  # a longer corpus resumes from its shards


def test_scenes_cover_templates_and_features(mixed) -> None:  # type: ignore[no-untyped-def]
    kinds = {s.scenario_id.split("-")[3] for s in mixed}
    assert kinds == {"intersection", "tjunction", "merge", "grid", "spider", "random"}
    for s in mixed:
        assert s.num_steps == 91 and s.current_index == 10
        assert s.agents.valid[s.sdc_index].all()
        assert np.linalg.norm(s.agents.velocity[s.sdc_index, 10]) >= 2.0
        assert s.map.counts_by_kind()["lane"] > 0
        # every agent comes within ~120 m of the SDC
        d = np.linalg.norm(s.agents.position[..., :2], axis=-1)
        assert (np.where(s.agents.valid, d, np.inf).min(axis=1) <= 120.5).all()
    types = {int(t) for s in mixed for t in s.agents.types}
    assert {int(AgentType.VEHICLE), int(AgentType.PEDESTRIAN), int(AgentType.CYCLIST)} <= types
    assert any(s.signals.num_lanes_with_states for s in mixed)


def test_vehicle_headings_are_smooth_and_boxes_do_not_overlap(mixed) -> None:  # type: ignore[no-untyped-def]
    from prosim.synth.stats import corpus_stats

    for s in mixed:
        ag = s.agents
        veh = (ag.types == AgentType.VEHICLE)[:, None]
        both = ag.valid[:, 1:] & ag.valid[:, :-1] & veh
        dh = np.abs(wrap_angle(np.diff(ag.heading, axis=1)))
        assert dh[both].max(initial=0.0) <= 0.35, s.scenario_id
    stats = corpus_stats(mixed)
    assert stats.vehicle_steps > 1000
    assert stats.overlap_rate < 0.01


def test_map_conversion_of_a_signalised_intersection(tmp_path: Path) -> None:
    from prosim.scene import LaneType, MapRelation, RoadLineType
    from prosim.synth.mapconv import read_network
    from prosim.synth.networks import NetworkKind, build_network

    net = build_network(NetworkKind.INTERSECTION, np.random.default_rng(4), tmp_path, 4)
    smap = read_network(net.net_file)
    kinds = [f[1] for f in smap.features]
    assert kinds.count(MapFeatureKind.CROSSWALK) >= 4 and kinds.count(MapFeatureKind.ROAD_EDGE) >= 1
    internal = [sid for sid in smap.lane_fid if sid.startswith(":C_")]
    assert internal  # turn paths through the junction are lanes
    rel = {(r[2], r[0]) for r in smap.relations}
    assert any(r == MapRelation.EXIT for r, _ in rel) and any(r == MapRelation.LEFT_NEIGHBOR for r, _ in rel)
    lines = {f[3] for f in smap.features if f[1] == MapFeatureKind.ROAD_LINE}
    assert int(RoadLineType.SOLID_DOUBLE_YELLOW) in lines
    assert smap.tls_ids == ("C",) and len(smap.links) >= 8
    lane_types = {f[3] for f in smap.features if f[1] == MapFeatureKind.LANE}
    assert int(LaneType.SURFACE_STREET) in lane_types
    # road edges keep the road on their left: exterior rings are counter-clockwise
    edge = max((f[2] for f in smap.features if f[1] == MapFeatureKind.ROAD_EDGE), key=len)
    x, y = edge[:, 0], edge[:, 1]
    assert 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)) > 0


def _manoeuvres(scenes) -> tuple[int, int]:  # type: ignore[no-untyped-def]
    """Among the tracks to predict (the agents training supervises and prompts): (vehicles that lose
    > 4.5 m/s within 1 s of the future, pedestrians whose median future speed is > 2 m/s)."""
    hard, jog = 0, 0
    for s in scenes:
        a, cur = s.agents, s.current_index
        speed = np.linalg.norm(a.velocity, axis=-1)
        for k in s.tracks_to_predict:
            sp = speed[k, cur:][a.valid[k, cur:]]
            if sp.size < 30:
                continue
            if a.types[k] == AgentType.VEHICLE and (sp[:-10] - sp[10:]).max() > 4.5:
                hard += 1
            elif a.types[k] == AgentType.PEDESTRIAN and np.median(sp) > 2.0:
                jog += 1
    return hard, jog


def test_events_add_hard_stops_and_joggers_and_keep_the_plain_corpus(tmp_path: Path) -> None:
    from prosim.errors import ProsimError
    from prosim.io.cache import NativeDataset
    from prosim.synth.generate import SynthConfig, synthesize
    from prosim.synth.record import MAX_VEHICLE_DECEL, EventConfig
    from prosim.synth.stats import corpus_stats

    _synth(tmp_path / "ev", "--n", "12", "--seed", "21", "--events", "--workers", "2")
    _synth(tmp_path / "plain", "--n", "12", "--seed", "21", "--workers", "2")
    ev, plain = NativeDataset(tmp_path / "ev"), NativeDataset(tmp_path / "plain")
    assert all(str(i).endswith(f"-events-w{str(i)[-1]}") for i in ev.scenario_ids)
    ev_scenes = [ev.load(i) for i in range(len(ev))]
    plain_scenes = [plain.load(i) for i in range(len(plain))]
    (hard_ev, jog_ev), (hard_plain, jog_plain) = _manoeuvres(ev_scenes), _manoeuvres(plain_scenes)
    assert hard_ev >= 3 * max(hard_plain, 1) and jog_ev >= 3 and jog_plain == 0, (
        hard_ev,
        hard_plain,
        jog_ev,
        jog_plain,
    )
    # no vehicle is stopped dead (SUMO's emergency stop after a scripted hard stop ends the track instead)
    assert corpus_stats(ev_scenes).accel_range[0] >= -MAX_VEHICLE_DECEL
    # the plain corpus stays deterministic (events draw from a random stream of their own)
    again = synthesize(4, SynthConfig(seed=21))
    assert [s.scenario_id for s in again] == plain.scenario_ids[:4]
    assert np.array_equal(again[0].agents.position, plain_scenes[0].agents.position)
    with pytest.raises(ProsimError, match="events.brake_decel"):
        EventConfig(brake_decel=(8.0, 4.0))
    with pytest.raises(ProsimError, match="events.joggers"):
        EventConfig(joggers=-1)
