"""The evaluation pipeline (prosim.eval.runner): prompt sampling, rollout -> WOSAC arrays, consistency checks,
controllability with baselines and a small model, determinism, runtime fields, precomputed rollout files."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from prosim.errors import ConfigError, FormatError
from prosim.eval import realism as R
from prosim.eval.realism import RolloutMismatchError
from prosim.eval.report import controllability_markdown
from prosim.eval.runner import (
    ConditionSet,
    EvalConfig,
    PolicySpec,
    build_prompt_pools,
    check_rollout_for_scenes,
    evaluate,
    evaluate_rollout_file,
    parse_ratios,
    resolve_policy,
)
from prosim.scene import AgentType, LaneType, MapBuilder, MapFeatureKind, SceneSource, make_scene
from prosim.sim import ConstantVelocity, LogReplay, Rollout, Simulator

T, CI, DT = 91, 10, 0.1
ORIGIN = np.array([500.0, -300.0, 4.0])


def road_scene(seed: int = 0, n: int = 6, gap_agent: int | None = None, scenario_id: str = "road"):
    """A straight 2-lane road along +x (lanes at y = -1.75 / +1.75, edges at +-3.5 m) with ``n`` vehicles.

    Speeds vary smoothly per agent; agent 0 is the SDC, agents 1..2 are tracks_to_predict; agent
    ``gap_agent`` (if given) has a log gap at future steps 30..39. Source frame offset by ORIGIN.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(T) * DT
    pos = np.zeros((n, T, 3))
    head = np.zeros((n, T))
    for i in range(n):
        v = 6.0 + 1.2 * i + rng.uniform(0.5, 1.5) * np.sin(rng.uniform(0.2, 0.5) * 2 * np.pi * t)
        x = -40.0 + 12.0 * i + np.concatenate([[0.0], np.cumsum(v[:-1] * DT)])
        pos[i, :, 0] = x
        pos[i, :, 1] = -1.75 if i % 2 == 0 else 1.75
    pos += ORIGIN
    vel = np.gradient(pos[..., :2], DT, axis=1)
    valid = np.ones((n, T), bool)
    if gap_agent is not None:
        valid[gap_agent, CI + 30 : CI + 40] = False
    size = np.broadcast_to(np.array([4.5, 2.0, 1.6]), (n, 3))
    mb = MapBuilder()
    xs = np.arange(-100.0, 400.0, 2.0)
    z = np.zeros_like(xs)
    for fid, y in ((1, -1.75), (2, 1.75)):
        mb.add(
            fid,
            MapFeatureKind.LANE,
            np.stack([xs, np.full_like(xs, y), z], 1) + ORIGIN,
            subtype=int(LaneType.SURFACE_STREET),
            speed_limit=15.0,
        )
    mb.add(3, MapFeatureKind.ROAD_EDGE, np.stack([xs, np.full_like(xs, -3.5), z], 1) + ORIGIN, subtype=1)
    mb.add(
        4, MapFeatureKind.ROAD_EDGE, (np.stack([xs, np.full_like(xs, 3.5), z], 1) + ORIGIN)[::-1], subtype=1
    )
    return make_scene(
        scenario_id=scenario_id,
        agent_ids=[str(10 + i) for i in range(n)],
        agent_types=np.full(n, int(AgentType.VEHICLE)),
        position=pos,
        heading=head,
        velocity=vel,
        size=size,
        valid=valid,
        current_index=CI,
        sdc_index=0,
        source=SceneSource("test", scenario_id),
        frame_name="test",
        map_builder=mb,
        tracks_to_predict=[1, 2],
    )


@pytest.mark.data
def test_a_directory_of_mixed_files_expands_to_its_scene_sources(womd_dir: Path) -> None:
    from prosim.eval.runner import expand_sources, load_scenes

    found = expand_sources([womd_dir])
    assert sorted(p.name for p, _ in found) == [
        "motion_data_one_example.tfrecord",
        "motion_data_one_scenario.tfrecord",
        "womd_scenario_input.tfrecord",
    ]  # not the .binproto / licence
    assert len(load_scenes([womd_dir], max_scenes=2)) == 2
    every = [s.scenario_id for s in load_scenes([womd_dir])]
    assert [s.scenario_id for s in load_scenes([womd_dir], held_out=2)] == every[1:]  # the last two
    assert [s.scenario_id for s in load_scenes([womd_dir], held_out=2, max_scenes=1)] == every[1:2]
    with pytest.raises(ConfigError, match="--held-out"):
        load_scenes([womd_dir], held_out=4)
    # scenes load lazily and only a few stay in memory
    lazy = load_scenes([womd_dir], cache_size=1)
    assert len(lazy) == 3 and lazy[-1].scenario_id == every[-1] and len(lazy._cache) == 1
    assert [s.scenario_id for s in lazy[1:]] == every[1:] and len(lazy._cache) == 1
    with pytest.raises(IndexError):
        lazy[3]


@pytest.fixture(scope="module")
def scenes():
    return [road_scene(0, scenario_id="road-a"), road_scene(1, n=5, gap_agent=3, scenario_id="road-b")]


@pytest.fixture(scope="module")
def pools(scenes):
    return build_prompt_pools(scenes, seed=0)


# -- prompt sampling ----------------------------------------------------------------------------------


def test_prompt_sampling_is_nested_seeded_and_keeps_every_agent(scenes, pools) -> None:
    pool = pools[0]
    full = pool.full
    assert len(pool.order["goal"]) > 0 and len(pool.order["action"]) > 0 and len(pool.sentences) > 0

    def kept(p, kind):
        if kind == "goal":
            return {a.agent for a in p.agents if a.goal is not None}
        if kind == "sketch":
            return {a.agent for a in p.agents if a.sketch is not None}
        if kind == "action":
            return {(a.agent, x.tag, x.t_start) for a in p.agents for x in a.actions}
        return set(p.sentences()) if p.text else set()

    prev: dict[str, set] = {}
    for ratio in (0.25, 0.5, 0.75, 1.0):
        p = pool.sample("goal+sketch+action+text", ratio)
        assert [a.agent for a in p.agents] == [a.agent for a in full.agents]  # every labelled agent listed
        assert p.interactions == ()
        for kind in ("goal", "sketch", "action", "text"):
            got = kept(p, kind)
            assert len(got) == math.ceil(ratio * len(pool.order[kind]) - 1e-9), (kind, ratio)
            assert prev.get(kind, set()) <= got  # 25 % ⊂ 50 % ⊂ 75 % ⊂ 100 %
            prev[kind] = got
    # at 100 % everything labelled is given
    assert kept(pool.sample("goal", 1.0), "goal") == kept(full, "goal")
    # a condition only carries its own types; the empty condition carries nothing
    g = pool.sample("goal", 0.5)
    assert not kept(g, "sketch") and not kept(g, "action") and g.text is None
    none = pool.sample((), 0.5)
    assert (
        all(a.goal is None and a.sketch is None and not a.actions for a in none.agents) and none.text is None
    )
    # deterministic per seed, and the seed matters
    again = build_prompt_pools(scenes, seed=0)[0]
    other = build_prompt_pools(scenes, seed=7)[0]
    assert again.sample("goal+action", 0.5) == pool.sample("goal+action", 0.5)
    assert any(not np.array_equal(other.order[k], pool.order[k]) for k in pool.order)


def test_parse_ratios_and_config_errors() -> None:
    assert parse_ratios("25,50,75,100") == (0.25, 0.5, 0.75, 1.0)
    assert parse_ratios(["50%"]) == (0.5,)
    assert parse_ratios("0.5") == (0.5,)
    for bad in ("abc", "0", "150", ""):
        with pytest.raises(ConfigError, match="--prompts"):
            parse_ratios(bad)
    assert EvalConfig(prompt_ratios=(1.0, 0.25)).main_ratio == 0.25
    assert EvalConfig(prompt_ratios=(1.0, 0.5, 0.25)).main_ratio == 0.5
    with pytest.raises(ConfigError, match="rollouts"):
        EvalConfig(rollouts=0)
    with pytest.raises(ConfigError, match="outside"):
        EvalConfig(prompt_ratios=(1.5,))
    assert len(ConditionSet.ALL.conditions()) == 15
    assert len(ConditionSet.PAPER.conditions()) == 12 and len(ConditionSet.TABLE1.conditions()) == 6
    with pytest.raises(ConfigError, match="neither a baseline"):
        resolve_policy("no-such-model")


# -- rollouts -> realism arrays, consistency checks ---------------------------------------------------


def test_log_replay_rollout_scores_exactly_like_the_oracle(scenes) -> None:
    scene = scenes[1]  # has a log gap
    ro = Simulator(LogReplay()).rollout([scene], num_rollouts=2)
    sim = R.simulated_from_rollout(scene, ro, 0)
    oracle = R.log_replay_rollouts(scene, 2)
    assert sim.shape == oracle.shape == (2, 5, T - CI - 1, 4)
    np.testing.assert_allclose(sim, oracle, atol=1e-4)  # gaps carry the source-frame origin, heading 0
    a, b = R.score_scene(scene, sim), R.score_scene(scene, oracle)
    for k in a.likelihoods:
        assert a.likelihoods[k] == pytest.approx(b.likelihoods[k], abs=1e-6)


def test_agent_mismatch_and_corrupt_files_are_clear_one_line_errors(scenes, tmp_path: Path) -> None:
    scene = scenes[0]
    ro = Simulator(ConstantVelocity()).rollout([scene], num_rollouts=1)
    check_rollout_for_scenes(ro, [scene])
    # a rollout of the 5-agent scene does not fit the 6-agent scene
    other = Simulator(ConstantVelocity()).rollout([scenes[1]], num_rollouts=1)
    with pytest.raises(FormatError) as err:
        check_rollout_for_scenes(other, [scene.replace(scenario_id=scenes[1].scenario_id)], where="x.npz")
    assert "x.npz" in str(err.value) and "\n" not in str(err.value)
    # a rollout that lacks one agent valid at the current step (its slot masked out)
    arrays = {
        k: np.array(getattr(ro, k))
        for k in (
            "position",
            "heading",
            "velocity",
            "z",
            "valid",
            "agent_ids",
            "agent_index",
            "agent_type",
            "agent_size",
            "agent_mask",
            "controller",
            "sdc_slot",
            "scenario_ids",
            "origin",
            "current_index",
        )
    }
    slot = int(np.flatnonzero(arrays["agent_index"][0] == 4)[0])
    arrays["agent_mask"][0, slot] = False
    arrays["valid"][0, :, slot] = False
    arrays["agent_ids"][0, slot] = ""
    short = Rollout(**arrays, dt=ro.dt, seed=ro.seed)
    with pytest.raises(RolloutMismatchError, match="lacks 1 of them") as err2:
        R.simulated_from_rollout(scene, short, 0, where="short.npz")
    assert "short.npz" in str(err2.value) and "'14'" in str(err2.value)
    with pytest.raises(FormatError, match="missing '14'"):
        check_rollout_for_scenes(short, [scene])
    # corrupt files
    bad = tmp_path / "corrupt.npz"
    bad.write_bytes(b"PK\x03\x04 definitely not a zip")
    with pytest.raises(FormatError, match="corrupt.npz") as err3:
        Rollout.load(bad)
    assert "\n" not in str(err3.value)
    path = short.save(tmp_path / "short.npz")
    with pytest.raises(FormatError, match="short.npz"):
        evaluate_rollout_file(path, [scene], EvalConfig(progress=False))


def test_rollout_file_realism_matches_the_direct_evaluation(scenes, tmp_path: Path) -> None:
    cfg = EvalConfig(rollouts=2, controllability=False, progress=False, batch_size=2)
    spec = resolve_policy("const-velocity")
    direct = evaluate(spec, scenes, cfg, "synthetic")
    from prosim.eval.rollouts import make_simulator

    ro = make_simulator(ConstantVelocity(), scenes, cfg).rollout(scenes, num_rollouts=2)
    path = ro.save(tmp_path / "cv.npz")
    # scenes are matched by scenario id, in any dataset order
    ev = evaluate_rollout_file(path, scenes[::-1], cfg, "synthetic")
    assert ev.realism["metametric"] == pytest.approx(direct.realism["metametric"], abs=1e-9)
    assert ev.realism["num_rollouts"] == 2 and ev.controllability is None
    with pytest.raises(FormatError, match="not in the dataset"):
        evaluate_rollout_file(path, [scenes[0]], cfg)
    # scoring in worker processes gives the same numbers
    par = evaluate(spec, scenes, dataclasses.replace(cfg, workers=1), "synthetic")
    assert par.realism == direct.realism and par.realism_scenes == direct.realism_scenes


# -- controllability ----------------------------------------------------------------------------------


def test_baseline_controllability_is_zero_gain_and_runtime_is_reported(scenes, pools) -> None:
    cfg = EvalConfig(rollouts=2, prompt_ratios=(0.5, 1.0), conditions="table1", progress=False, batch_size=2)
    ev = evaluate(resolve_policy("const-velocity"), scenes, cfg, "synthetic", pools)
    c = ev.controllability
    assert c is not None and c["data_ratio"] == 0.5
    base = c["ade"]["none"]
    assert base > 0.1  # constant velocity drifts from the varying-speed log
    for row in c["table1"]:
        assert row["ade"] == pytest.approx(base, abs=1e-12) and row["gain_percent"] == pytest.approx(
            0.0, abs=1e-9
        )
    assert row["paper_gain_percent"] == pytest.approx(69.71)
    assert [r["gain_percent"] for r in c["table_a1"] if r["condition"] == "goal+sketch"] == [None]  # not run
    assert set(c["prompt_quantity"]) == {
        "goal",
        "sketch",
        "action",
        "text",
        "goal+sketch+action",
        "goal+sketch+action+text",
    }
    assert set(c["prompt_quantity"]["goal"]) == {"50%", "100%"}
    follow = c["prompt_following"]
    assert {"none", "goal", "sketch", "action", "text", "goal+sketch+action+text"} <= set(follow)
    assert follow["goal"]["goal"]["n"] == sum(p.count("goal", 0.5) for p in pools)
    assert 0.0 <= follow["none"]["all"]["pass_rate"] <= 1.0
    # the per-tag tallies split each condition's action prompts exactly
    by_tag = c["prompt_following_by_tag"]
    for cond in ("none", "action", "goal+sketch+action+text"):
        tags = {k: v for k, v in by_tag[cond].items() if k.startswith("action:")}
        assert tags and sum(v["n"] for v in tags.values()) == follow[cond]["action"]["n"]
        passed = sum(v["pass_rate"] * v["n"] for v in tags.values())
        assert passed == pytest.approx(follow[cond]["action"]["pass_rate"] * follow[cond]["action"]["n"])
    assert "goal" not in by_tag["goal"] and not by_tag["goal"]  # goals have no tag
    assert "Prompt following by tag" in controllability_markdown("cv", c, "synthetic")
    assert any("ignores prompts" in n for n in ev.notes)
    # the split of each condition's ADE pools back to it; the baseline's prompted agents drive as unprompted
    split = c["prompted_split"]
    assert set(split) == {"goal", "sketch", "action", "goal+sketch+action"}  # text is not attributed
    for cond, v in split.items():
        w = v["prompted_share"]
        assert 0.0 < w <= 1.0
        unprompted = v["ade_unprompted"] if w < 1.0 else 0.0  # NaN where every agent is prompted
        assert w * v["ade_prompted"] + (1 - w) * unprompted == pytest.approx(c["ade"][cond])
        assert v["ade_prompted"] == pytest.approx(v["uncond_ade_prompted"])
        assert 0.0 < v["gain_ceiling_percent"] <= 100.0
    assert split["goal"]["prompted_share"] < 1.0  # half of the goals
    rt = ev.runtime
    for part in ("realism", "controllability", "total"):
        assert rt[part]["seconds"] > 0 and rt[part]["agent_steps_per_s"] > 0 and rt[part]["scenes_per_s"] > 0
    assert rt["realism"]["scene_rollouts"] == 2 * len(scenes)
    assert rt["realism"]["calls"] == 1  # both scenes in one Simulator call
    # log replay: ADE 0, % Gain undefined (reported as null, with a note)
    lr = evaluate(resolve_policy("log-replay"), scenes, cfg, "synthetic", pools)
    assert lr.controllability["ade"]["none"] == 0.0
    assert all(r["gain_percent"] is None for r in lr.controllability["table1"])
    assert any("undefined" in n for n in lr.notes) and not any("ignores prompts" in n for n in lr.notes)
    assert (
        lr.controllability["prompt_following"]["none"]["all"]["pass_rate"] > 0.9
    )  # the log follows its labels
    assert lr.realism["metametric"] > ev.realism["metametric"]


def _small_model(tmp_path: Path) -> Path:
    from prosim.model import ProSimModel
    from prosim.model.synthetic import tiny_model_config

    torch.manual_seed(0)
    cfg = tiny_model_config()
    path = tmp_path / "tiny.safetensors"
    ProSimModel(cfg).save(path)
    return path


def test_model_checkpoint_controllability_runs_prompted_and_is_deterministic(
    scenes, pools, tmp_path: Path
) -> None:
    ckpt = _small_model(tmp_path)
    spec = resolve_policy(str(ckpt))
    assert (
        isinstance(spec, PolicySpec) and spec.uses_prompts and not spec.supports_text and spec.name == "tiny"
    )
    cfg = EvalConfig(
        rollouts=2,
        prompt_ratios=(0.5,),
        conditions="table1",
        progress=False,
        realism=False,
        batch_size=2,
        seed=3,
    )
    ev = evaluate(spec, scenes[:1], cfg, "synthetic", pools[:1])
    c = ev.controllability
    assert ev.realism is None
    # text conditions are not evaluated for a model without a text module
    assert set(c["ade"]) == {"none", "goal", "sketch", "action", "goal+sketch+action"}
    assert any("no text module" in n for n in ev.notes)
    goal = next(r for r in c["table1"] if r["condition"] == "goal")
    assert goal["ade"] is not None and math.isfinite(goal["gain_percent"])
    assert next(r for r in c["table1"] if r["condition"] == "text")["ade"] is None
    # the prompts reach the model: the goal-prompted rollout differs from the unconditional one
    assert c["ade"]["goal"] != c["ade"]["none"]
    again = evaluate(resolve_policy(str(ckpt)), scenes[:1], cfg, "synthetic", pools[:1])
    assert again.controllability["ade"] == c["ade"]


def test_prosim_resolves_the_shipped_checkpoint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    ckpt = _small_model(tmp_path)
    monkeypatch.setenv("PROSIM_MODEL", str(ckpt))  # the override prosim.api.default_checkpoint honours
    spec = resolve_policy("prosim")
    assert spec.source == str(ckpt) and spec.uses_prompts
    monkeypatch.setenv("PROSIM_MODEL", str(tmp_path / "gone.safetensors"))
    with pytest.raises(ConfigError, match="PROSIM_MODEL"):
        resolve_policy("default")


def test_a_stochastic_baseline_is_reproducible_for_a_fixed_seed(scenes) -> None:
    cfg = EvalConfig(rollouts=2, controllability=False, progress=False, batch_size=2, seed=5)
    a = evaluate(resolve_policy("idm"), scenes, cfg, "synthetic")
    b = evaluate(resolve_policy("idm"), scenes, cfg, "synthetic")
    assert a.realism == b.realism and a.realism_scenes == b.realism_scenes
    assert a.config["seed"] == 5 and a.runtime["realism"]["scene_rollouts"] == 4


def test_the_interaction_condition_is_evaluated_against_the_unconditional_rollout(
    scenes, pools, tmp_path: Path
) -> None:
    from prosim.model import ProSimModel
    from prosim.model.synthetic import tiny_model_config

    assert sum(len(p.full.interactions) for p in pools) > 0  # the road scenes have labelled interactions
    # a sample of the interaction condition holds interactions and nothing else; others hold none
    s = pools[0].sample("interaction", 1.0)
    assert len(s.interactions) == len(pools[0].full.interactions) and not s.text
    assert all(a.goal is None and a.sketch is None and not a.actions for a in s.agents)
    assert pools[0].sample("goal+sketch+action+text", 1.0).interactions == ()
    torch.manual_seed(0)
    cfg_m = tiny_model_config(interaction_prompts=True)
    ProSimModel(cfg_m).save(tmp_path / "inter.safetensors")
    cfg = EvalConfig(
        rollouts=1,
        prompt_ratios=(0.5,),
        conditions="table1",
        progress=False,
        realism=False,
        batch_size=2,
        interactions=True,
    )
    ev = evaluate(resolve_policy(str(tmp_path / "inter.safetensors")), scenes, cfg, "synthetic", pools)
    c = ev.controllability
    assert "interaction" in c["ade"] and c["interaction"]["ade"] == c["ade"]["interaction"]
    assert math.isfinite(c["interaction"]["percent_gain"])
    assert c["ade"]["interaction"] != c["ade"]["none"]  # the interactions reach the model
    follow = c["prompt_following"]
    n = sum(p.count("interaction", 0.5) for p in pools)
    assert follow["interaction"]["interaction"]["n"] == n
    assert follow["none"]["interaction"]["n"] == n  # the unconditional rollout is scored on the same prompts
    inter_tags = {
        k: v for k, v in c["prompt_following_by_tag"]["interaction"].items() if k.startswith("interaction:")
    }
    assert sum(v["n"] for v in inter_tags.values()) == n
    # a model built without the pair encoder reads none of them, which the notes say
    ckpt = _small_model(tmp_path)
    ev0 = evaluate(resolve_policy(str(ckpt)), scenes, cfg, "synthetic", pools)
    assert ev0.controllability["ade"]["interaction"] == ev0.controllability["ade"]["none"]
    assert any("no interaction prompts" in note for note in ev0.notes)


def test_an_agent_with_more_tags_than_the_batch_default_is_evaluated_at_100_percent(scenes, pools) -> None:
    """The labeler can give one agent more action tags than ``BatchConfig.max_actions`` (8): the evaluation
    sizes its batches to the prompts instead of failing at the 100 % ratio."""
    from prosim.batch import BatchConfig
    from prosim.eval.sampling import PromptPool
    from prosim.prompts import ActionTag

    n = BatchConfig().max_actions + 2
    full = pools[0].full
    first = full.agents[0]
    many = tuple(ActionTag(tag="KeepLane", t_start=0.5 * j, t_end=0.5 * j + 0.4) for j in range(n))
    crowded = full.model_copy(
        update={"agents": (first.model_copy(update={"actions": many}), *full.agents[1:])}
    )
    pool = PromptPool.build(crowded, np.random.default_rng(0), pools[0].listed)
    cfg = EvalConfig(prompt_ratios=(1.0,), conditions="table1", progress=False, realism=False, batch_size=1)
    c = evaluate(resolve_policy("const-velocity"), scenes[:1], cfg, "synthetic", [pool]).controllability
    assert c["prompts_per_scene"]["action"] >= n and np.isfinite(c["ade"]["action"])
    assert c["prompt_following"]["action"]["action"]["n"] >= n


def test_controllability_numbers_do_not_depend_on_whether_realism_ran() -> None:
    """The controllability chunks' seeds come after the realism chunks' also with realism off, so a
    stochastic policy (IDM picks lane successors at random) gives the same controllability numbers."""
    from prosim.synth.embedded import embedded_scenes

    data = embedded_scenes()
    scenes = [data.load(i) for i in range(4)]
    pools = build_prompt_pools(scenes, 0)

    def ctrl(realism: bool, seed: int = 0) -> dict:
        cfg = EvalConfig(
            rollouts=2,
            conditions="table1",
            progress=False,
            batch_size=2,
            realism=realism,
            seed=seed,
            control_temperature=None,
        )
        return evaluate(resolve_policy("idm"), scenes, cfg, "embedded", pools).controllability["ade"]

    with_realism = ctrl(True)
    assert ctrl(False) == with_realism
    assert ctrl(False, seed=1) != with_realism  # the seeds matter: this policy is stochastic here
