"""Tests of prosim.batch.collate: shapes, masks, agent selection, time window, map, prompts."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest
import torch

import prosim.batch as pb
from prosim.batch import BatchConfig, MapTokenType, SceneBatch, collate
from prosim.errors import ConfigError, PromptValidationError, SceneValidationError
from prosim.scene import AgentType, MapBuilder, MapFeatureKind, SceneSource, SignalState, frames, make_scene


def test_shapes_dtypes_and_validate(scene, synth) -> None:
    other = synth(num_agents=5, sdc_index=0, tracks_to_predict=(), seed=1, scenario_id=None)
    batch = collate([scene, other])
    batch.validate()
    assert isinstance(batch, SceneBatch)
    b, a, t = batch.agent_pos.shape[:3]
    assert (b, a, t) == (2, 20, 91)
    assert batch.map_points.shape[0] == 2 and batch.map_points.shape[2:] == (20, 2)
    assert batch.map_signal.shape == batch.map_type.shape + (91,)
    assert batch.agent_mask[1].sum() == 5 and not batch.agent_mask[1, 5:].any()
    assert (batch.agent_index[1, 5:] == -1).all()
    assert not batch.agent_valid[1, 5:].any()
    assert batch.scenario_ids == ["synthetic-0", None]
    assert batch.text == [None, None] and batch.text_agent_slots == [[], []]
    assert torch.allclose(
        batch.origin[0], torch.tensor([1000.0, -2000.0, 0.0], dtype=torch.float64), atol=0.5
    )
    assert batch.dt.tolist() == pytest.approx([0.1, 0.1])
    assert batch.to("cpu").agent_pos.data_ptr() == batch.agent_pos.data_ptr()
    assert len(batch) == 2 and batch.num_steps == 91


def test_fixed_size_pads_to_caps(scene) -> None:
    cfg = BatchConfig(max_agents=32, max_segments=100, fixed_size=True)
    batch = collate([scene], config=cfg)
    batch.validate()
    assert batch.agent_pos.shape[1] == 32 and batch.map_points.shape[1] == 100
    assert batch.agent_mask.sum() == 20


def test_sdc_is_slot_zero_and_values_copied(scene) -> None:
    batch = collate([scene])
    assert batch.sdc_slot.tolist() == [0]
    assert int(batch.agent_index[0, 0]) == scene.sdc_index == 3
    # window step 10 is current_index; the SDC is the scene-frame origin there
    assert torch.allclose(batch.agent_pos[0, 0, 10], torch.zeros(2), atol=1e-5)
    for slot in range(batch.num_agents):
        i = int(batch.agent_index[0, slot])
        np.testing.assert_allclose(batch.agent_pos[0, slot].numpy(), scene.agents.position[i, :, :2])
        np.testing.assert_array_equal(batch.agent_valid[0, slot].numpy(), scene.agents.valid[i])
        assert int(batch.agent_type[0, slot]) == int(scene.agents.types[i])
    assert int(batch.agent_type[0, list(batch.agent_index[0]).index(1)]) == AgentType.PEDESTRIAN
    np.testing.assert_allclose(batch.agent_size[0, 0].numpy(), [4.5, 2.0, 1.6], rtol=1e-6)


def test_selection_order_by_distance_and_tracks_to_predict_kept_at_cap(synth) -> None:
    scene = synth(num_agents=30, sdc_index=10, tracks_to_predict=(0, 29))
    batch = collate([scene], config=BatchConfig(max_agents=5, agent_cap="all"))
    idx = batch.agent_index[0].tolist()
    assert idx[0] == 10  # SDC
    assert set(idx[1:3]) == {0, 29}  # tracks_to_predict, 50 m and 95 m away, still kept
    assert set(idx[3:]) == {9, 11}  # then the two nearest (5 m)
    assert batch.agent_predict[0].tolist() == [False, True, True, False, False]
    with pytest.raises(ConfigError, match="max_agents"):
        collate([scene], config=BatchConfig(max_agents=2, agent_cap="all"))


def test_training_collator_keeps_the_nearest_tracks_to_predict_when_they_exceed_the_cap(synth) -> None:
    """GPUDrive files without metadata mark every valid vehicle for prediction: training keeps the SDC
    and the nearest of them instead of rejecting the scene (simulation keeps them all)."""
    from prosim.train.data import Collator, fit_tracks_to_predict

    scene = synth(num_agents=30, sdc_index=10, tracks_to_predict=tuple(range(0, 30, 2)))  # 14 besides the SDC
    with pytest.raises(ConfigError, match="max_agents"):
        collate([scene], config=BatchConfig(max_agents=5, agent_cap="all"))
    batch = Collator(BatchConfig(max_agents=5))([(scene, None)]).batch
    idx = batch.agent_index[0].tolist()
    assert idx[0] == 10 and sorted(idx[1:]) == [6, 8, 12, 14]  # the SDC, then tracks 10 m and 20 m away
    assert batch.agent_predict[0].tolist() == [False, True, True, True, True]
    assert fit_tracks_to_predict(scene, 15) is scene  # 14 fit beside the SDC: unchanged
    assert len(collate([scene]).agent_index[0]) == 30


def test_trimmed_tracks_to_predict_are_logged_once_per_run(synth, caplog, monkeypatch) -> None:
    """A Nocturne-layout corpus marks every vehicle of most scenes: one INFO line, not one per scene."""
    import logging

    import prosim.train.data as train_data

    monkeypatch.setattr(train_data, "_TRIMMED", set())
    scenes = [
        synth(num_agents=30, sdc_index=10, tracks_to_predict=tuple(range(0, 30, 2)), scenario_id=f"s{i}")
        for i in range(3)
    ]
    with caplog.at_level(logging.DEBUG, logger="prosim.train.data"):
        for scene in scenes + scenes:
            assert len(train_data.fit_tracks_to_predict(scene, 5).tracks_to_predict) == 4
    lines = [r for r in caplog.records if "marks 14 agents for prediction" in r.getMessage()]
    assert [r.levelno for r in lines] == [logging.INFO, logging.DEBUG, logging.DEBUG]  # each scene once
    assert "'s0'" in lines[0].getMessage() and "further scenes" in lines[0].getMessage()


def test_agents_without_valid_window_steps_are_dropped(synth) -> None:
    scene = synth(num_agents=6, sdc_index=0, tracks_to_predict=())
    valid = np.array(scene.agents.valid)
    valid[5] = False
    agents = scene.agents.__class__(
        scene.agents.ids,
        scene.agents.types,
        scene.agents.position,
        scene.agents.heading,
        scene.agents.velocity,
        scene.agents.size,
        valid,
    )
    batch = collate([scene.replace(agents=agents)])
    assert 5 not in batch.agent_index[0].tolist()
    assert int(batch.agent_mask.sum()) == 5


def test_time_window_outside_source_is_invalid(synth) -> None:
    scene = synth(num_steps=40, current_index=4)
    batch = collate([scene])
    steps = batch.source_step[0].numpy()
    assert steps[10] == 4 and steps[6] == 0
    assert (steps[:6] == -1).all() and (steps[46:] == -1).all()
    assert not batch.agent_valid[0, :, :6].any() and not batch.agent_valid[0, :, 46:].any()
    assert batch.agent_valid[0, 0, 6:46].all()
    assert (batch.agent_pos[0, :, :6] == 0).all()
    short = collate([scene], config=BatchConfig(history_steps=3, future_steps=5))
    assert short.agent_pos.shape[2] == 8 and short.source_step[0].tolist() == list(range(2, 10))


def test_resampling_spacing_and_segment_layout(scene) -> None:
    segs = pb.segment_map(scene.map, 20, 1.0)
    lane = segs.feature_index == 0
    pts, mask = segs.points[lane], segs.point_mask[lane]
    assert lane.sum() == 11  # 200 m lane -> 201 points -> 11 segments of 20 sharing ends
    # consecutive points are 1 m apart along the (straight) lane
    for s in range(pts.shape[0]):
        p = pts[s][mask[s]]
        np.testing.assert_allclose(np.linalg.norm(np.diff(p, axis=0), axis=1), 1.0, atol=1e-4)
    # segments share end points; first and last points are the lane's
    np.testing.assert_allclose(pts[:-1, -1], pts[1:, 0], atol=1e-5)
    full = scene.map.polyline(0)[:, :2]
    np.testing.assert_allclose(pts[0, 0], full[0], atol=1e-5)
    np.testing.assert_allclose(pts[-1][mask[-1]][-1], full[-1], atol=1e-4)
    assert mask[-1].sum() == 201 - 10 * 19
    # crosswalk: closed ring of perimeter 14 m -> 15 points, first == last
    cw = np.flatnonzero(segs.feature_index == 4)
    assert len(cw) == 1 and segs.point_mask[cw[0]].sum() == 15
    ring = segs.points[cw[0]][segs.point_mask[cw[0]]]
    np.testing.assert_allclose(ring[0], ring[-1], atol=1e-5)
    # stop sign: one point
    stop = np.flatnonzero(segs.feature_index == 7)
    assert len(stop) == 1 and segs.point_mask[stop[0]].sum() == 1
    np.testing.assert_allclose(segs.points[stop[0], 0], scene.map.polyline(7)[0, :2], atol=1e-5)
    assert (segs.points[~segs.point_mask] == 0).all()


def test_resampling_irregular_polyline_tail_and_spacing() -> None:
    mb = MapBuilder()
    # an L-shaped lane, 3.5 m then 2.25 m, with a duplicate vertex
    mb.add(1, MapFeatureKind.LANE, np.array([[0, 0], [3.5, 0], [3.5, 0], [3.5, 2.25]], float))
    mb.add(2, MapFeatureKind.ROAD_EDGE, np.array([[5.0, 5.0]]))  # degenerate: one point
    m = mb.build(np.zeros(3))
    segs = pb.segment_map(m, 4, 0.5)
    sel = segs.feature_index == 0
    pts, mask = segs.points[sel], segs.point_mask[sel]
    first = np.concatenate([pts[0][mask[0]]] + [p[m][1:] for p, m in zip(pts[1:], mask[1:])])
    assert len(first) == 13
    np.testing.assert_allclose(np.linalg.norm(np.diff(first, axis=0), axis=1)[:-1], 0.5, atol=1e-5)
    # 5.75 m at 0.5 m -> 12 regular samples + the exact end point = 13 points in 4 segments of 4
    assert (segs.feature_index == 0).sum() == 4
    np.testing.assert_allclose(first[7], [3.5, 0.0], atol=1e-6)  # 3.5 m along
    np.testing.assert_allclose(first[-1], [3.5, 2.25], atol=1e-6)
    assert segs.point_mask[segs.feature_index == 1].sum() == 1


def test_map_types_signals_and_cap(scene) -> None:
    batch = collate([scene])
    types = batch.map_type[0][batch.map_mask[0]]
    fi = batch.map_feature_index[0][batch.map_mask[0]]
    expect = {
        0: MapTokenType.LANE_SURFACE_STREET,
        1: MapTokenType.LANE_FREEWAY,
        2: MapTokenType.ROAD_LINE_BROKEN_SINGLE_WHITE,
        3: MapTokenType.ROAD_EDGE_BOUNDARY,
        4: MapTokenType.CROSSWALK,
        5: MapTokenType.SPEED_BUMP,
        6: MapTokenType.DRIVEWAY,
        7: MapTokenType.STOP_SIGN,
    }
    for f, tok in expect.items():
        assert set(types[fi == f].tolist()) == {int(tok)}
    sig = batch.map_signal[0]
    lane0 = batch.map_feature_index[0] == 0
    assert (sig[lane0, :40] == SignalState.GO).all() and (sig[lane0, 40:] == SignalState.STOP).all()
    assert (sig[~lane0] == 0).all()
    capped = collate([scene], config=BatchConfig(max_segments=5))
    assert capped.map_points.shape[1] == 5
    # the 5 nearest segments to the SDC (origin): lane 0/1 and line/edge segments around x = 0
    d = capped.map_points[0].norm(dim=-1).masked_fill(~capped.map_point_mask[0], float("inf")).amin(-1)
    full = batch.map_points[0].norm(dim=-1).masked_fill(~batch.map_point_mask[0], float("inf")).amin(-1)
    assert d.max() <= torch.sort(full).values[4] + 1e-6


def test_map_token_table_covers_every_subtype() -> None:
    from prosim.scene import LaneType, RoadEdgeType, RoadLineType

    toks = pb.map_token_types(
        np.array([MapFeatureKind.ROAD_LINE] * len(RoadLineType)), np.array([t.value for t in RoadLineType])
    )
    assert len(set(toks.tolist())) == len(RoadLineType)
    assert (
        pb.map_token_types(np.array([MapFeatureKind.LANE]), np.array([LaneType.BIKE_LANE]))[0]
        == MapTokenType.LANE_BIKE
    )
    assert (
        pb.map_token_types(np.array([MapFeatureKind.ROAD_EDGE]), np.array([RoadEdgeType.MEDIAN]))[0]
        == MapTokenType.ROAD_EDGE_MEDIAN
    )
    assert (
        pb.map_token_types(np.array([MapFeatureKind.LANE]), np.array([99]))[0] == MapTokenType.LANE_UNDEFINED
    )


def test_deterministic(scene, synth) -> None:
    a = collate([scene, synth(seed=3)])
    b = collate([synth(), synth(seed=3)])
    for name, tensor in a.tensors().items():
        assert torch.equal(tensor, b.tensors()[name]), name


def test_validate_rejects_broken_batch(scene) -> None:
    batch = collate([scene])
    import dataclasses

    bad = dataclasses.replace(batch, agent_pos=batch.agent_pos[:, :, :5])
    with pytest.raises(SceneValidationError, match="agent_heading|agent_pos"):
        bad.validate()
    mask = batch.agent_mask.clone()
    mask[0, 0] = False
    with pytest.raises(SceneValidationError):
        dataclasses.replace(batch, agent_mask=mask).validate()


def test_bad_config_and_inputs() -> None:
    with pytest.raises(ConfigError, match="segment_points"):
        BatchConfig(segment_points=1)
    with pytest.raises(ConfigError, match="segment_spacing"):
        BatchConfig(segment_spacing=0.0)
    with pytest.raises(ConfigError):
        collate([])


def test_frame_utilities_are_reexported() -> None:
    for name in ("wrap", "rotate", "to_local", "to_global", "relative_pose", "polyline_pose"):
        assert getattr(pb, name) is getattr(frames, name)


def test_prompts_encoded_and_text_remapped(synth) -> None:
    scene = synth(num_agents=30, sdc_index=10, tracks_to_predict=())
    goal = SimpleNamespace(x=20.0, y=1.0, t=3.0)
    sketch = SimpleNamespace(points=[(float(x), 0.0) for x in range(40)])
    act = SimpleNamespace(tag="Accelerate", t_start=0.5, t_end=2.0)
    prompts = SimpleNamespace(
        agents=[SimpleNamespace(agent="agent25", goal=goal, sketch=sketch, actions=[act])],
        interactions=[],
        text="<ego> follows <A_25> then <A11>.",
    )
    cfg = BatchConfig(max_agents=4, agent_cap="all")
    batch = collate([scene, synth()], prompts=[prompts, None], config=cfg)
    batch.validate()
    idx = batch.agent_index[0].tolist()
    assert idx[0] == 10 and 25 in idx  # the prompted agent (75 m away) is kept despite the cap
    slot = idx.index(25)
    assert batch.goal_mask[0].tolist() == [k == slot for k in range(4)]
    assert batch.goal[0, slot].tolist() == pytest.approx([20.0, 1.0, 3.0])
    assert batch.sketch_mask[0, slot].sum() == cfg.max_sketch_points
    assert batch.sketch[0, slot, -1].tolist() == pytest.approx([39.0, 0.0])
    assert batch.action[0, slot, 0] == pb.ACTION_TAGS.index("Accelerate")
    assert batch.action_time[0, slot, 0].tolist() == pytest.approx([0.5, 2.0])
    assert batch.action_mask[0].sum() == 1
    assert batch.text[0] == f"<ego> follows <A_{slot}> then <A_{idx.index(11)}>."
    assert batch.text_agent_slots[0] == [0, slot, idx.index(11)]
    assert batch.text[1] is None
    bad = SimpleNamespace(
        agents=[SimpleNamespace(agent="nobody", goal=None, sketch=None, actions=[])],
        interactions=[],
        text=None,
    )
    with pytest.raises(PromptValidationError, match="nobody"):
        collate([scene], prompts=[bad])


def test_collate_large_map_is_fast() -> None:
    """A WOMD-sized map (~1200 polylines, ~70k points, ~3000 segments) collates in well under 50 ms."""
    rng = np.random.default_rng(0)
    mb = MapBuilder()
    for f in range(1200):
        n = int(rng.integers(2, 120))
        start, d = rng.uniform(-300, 300, 2), rng.normal(size=2)
        mb.add(
            f,
            MapFeatureKind(int(rng.integers(0, 4))),
            start + np.arange(n)[:, None] * 0.5 * d / np.linalg.norm(d),
            subtype=1,
        )
    a, t = 128, 91
    pos = rng.uniform(-100, 100, (a, 1, 3)) + np.zeros((a, t, 3))
    scenes = [
        make_scene(
            scenario_id=str(k),
            agent_ids=[str(i) for i in range(a)],
            agent_types=np.ones(a),
            position=pos,
            heading=np.zeros((a, t)),
            velocity=np.zeros((a, t, 2)),
            size=np.ones((a, 3)),
            valid=np.ones((a, t), bool),
            current_index=10,
            sdc_index=0,
            source=SceneSource("x", "x"),
            frame_name="x",
            map_builder=mb,
        )
        for k in range(4)
    ]
    times = []
    for _ in range(3):
        from prosim.batch import build

        build._SEGMENT_CACHE.clear()
        t0 = time.perf_counter()
        batch = collate(scenes)
        times.append((time.perf_counter() - t0) / len(scenes))
    batch.validate()
    assert batch.map_points.shape[1] == 1536
    # generous bound on a shared 2-core machine; measured ~13 ms per scene
    assert float(np.median(times)) < 0.05 * 3


def test_real_prompt_schema(synth) -> None:
    prompts_mod = pytest.importorskip("prosim.prompts")
    assert pb.ACTION_TAGS == tuple(a.value for a in prompts_mod.ActionType)
    scene = synth(num_agents=12, sdc_index=0, tracks_to_predict=())
    p = prompts_mod.ScenePrompts(
        scenario_id=scene.scenario_id,
        agents=[
            prompts_mod.AgentPrompts(
                agent="agent9",
                goal=prompts_mod.GoalPoint(x=60.0, y=0.0, t=4.0),
                actions=[prompts_mod.ActionTag(tag="KeepLane", t_start=0.0, t_end=8.0)],
            )
        ],
        text="<A9> yields to <ego>",
    )
    batch = collate([scene], prompts=[p], config=BatchConfig(max_agents=3, agent_cap="all"))
    slot = batch.agent_index[0].tolist().index(9)
    assert batch.goal_mask[0, slot] and batch.action[0, slot, 0] == pb.ACTION_TAGS.index("KeepLane")
    assert batch.text == [f"<A_{slot}> yields to <ego>"] and batch.text_agent_slots == [[slot, 0]]


def test_dataloader_over_native_cache(tmp_path, synth) -> None:
    """NativeDataset + collate in a torch DataLoader with worker processes (the training read path)."""
    import multiprocessing

    from torch.utils.data import DataLoader

    from prosim.io.cache import CacheWriter, NativeDataset

    with CacheWriter(tmp_path / "c", shard_size=3) as w:
        for i in range(6):
            w.add(synth(seed=i, scenario_id=f"s{i}"))
    ds = NativeDataset(tmp_path / "c")
    ctx = multiprocessing.get_context("fork") if "fork" in multiprocessing.get_all_start_methods() else None
    loader = DataLoader(ds, batch_size=4, collate_fn=collate, num_workers=2, multiprocessing_context=ctx)
    batches = list(loader)
    assert [b.batch_size for b in batches] == [4, 2]
    assert batches[0].scenario_ids == ["s0", "s1", "s2", "s3"]
    direct = collate([ds[i] for i in range(4)])
    for name, tensor in direct.tensors().items():
        assert torch.equal(tensor, batches[0].tensors()[name]), name


def test_agents_valid_at_the_current_step_fill_the_cap_first():
    import numpy as np

    from prosim.batch import BatchConfig, collate
    from prosim.scene import AgentType, SceneSource, make_scene

    t, a = 91, 6
    pos = np.zeros((a, t, 2))
    pos[:, :, 0] = np.arange(a)[:, None] * 5.0  # agent k is 5k m from the SDC
    valid = np.ones((a, t), bool)
    valid[1, 8:13] = False  # nearest agent, but absent at the current step (10)
    scene = make_scene(
        scenario_id="tiers",
        agent_ids=[f"a{k}" for k in range(a)],
        agent_types=np.full(a, AgentType.VEHICLE),
        position=pos,
        heading=np.zeros((a, t)),
        velocity=np.zeros((a, t, 2)),
        size=np.tile([4.0, 2.0, 1.5], (a, 1)),
        valid=valid,
        current_index=10,
        sdc_index=0,
        source=SceneSource("test", "memory"),
        frame_name="t",
    )
    batch = collate([scene], config=BatchConfig(max_agents=3, agent_cap="all"))
    assert batch.agent_index[0].tolist() == [0, 2, 3]
    batch = collate([scene], config=BatchConfig(max_agents=6))
    assert batch.agent_index[0].tolist() == [0, 2, 3, 4, 5, 1]
    # the default cap (CONTEXT) never drops an agent valid at the current step; it caps the log context
    batch = collate([scene], config=BatchConfig(max_agents=3))
    assert batch.agent_index[0].tolist() == [0, 2, 3, 4, 5]


def test_default_cap_keeps_every_agent_to_simulate(synth) -> None:
    """300 agents valid at the current step, max_agents 128: all 300 slots (none dropped), context capped."""
    from prosim.batch import AgentCap

    scene = synth(num_agents=300, sdc_index=150, tracks_to_predict=(0, 299))
    assert BatchConfig().agent_cap is AgentCap.CONTEXT
    batch = collate([scene, synth()], config=BatchConfig(max_agents=128))
    batch.validate()
    assert batch.agent_pos.shape[1] == 300
    assert sorted(batch.agent_index[0].tolist()) == list(range(300))
    assert int(batch.agent_mask[1].sum()) == 20  # the small scene is padded, not filled up
    ci = 10  # window step of current_index
    assert bool(batch.agent_valid[0, :, ci].all())
    # the memory guard names the scene and both numbers, and raises (never drops)
    with pytest.raises(ConfigError, match=r"'synthetic-0' has 300 agents to simulate.*max_sim_agents is 299"):
        collate([scene], config=BatchConfig(max_sim_agents=299))
    assert collate([scene], config=BatchConfig(max_sim_agents=300)).agent_pos.shape[1] == 300
    # static shapes cannot grow: fixed_size with too small a cap is an error, not a drop
    with pytest.raises(ConfigError, match=r"300 agents to simulate.*fixed_size pads to max_agents = 128"):
        collate([scene], config=BatchConfig(max_agents=128, fixed_size=True))
    with pytest.raises(ConfigError, match="agent_cap"):
        BatchConfig(agent_cap="some")
    with pytest.raises(ConfigError, match="max_sim_agents"):
        BatchConfig(max_sim_agents=0)
