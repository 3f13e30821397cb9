"""WOSAC submissions (prosim.eval.submit, ``prosim submit``): the challenge's rules, shards, resume, workers,
the packed archive, reading back (``prosim eval --submission``) and the scores of the round trip."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np
import pytest
import torch

from prosim.errors import ConfigError, FormatError
from prosim.eval import wosac_io
from prosim.eval.realism import RealismConfig, aggregate_results, score_scene, simulated_from_rollout
from prosim.eval.runner import EvalConfig, evaluate, load_scenes, resolve_policy
from prosim.eval.submit import (
    ARCHIVE_NAME,
    MANIFEST_NAME,
    SubmissionMetadata,
    SubmissionRuleError,
    SubmitConfig,
    format_num_parameters,
    policy_facts,
    rollout_to_submission,
    submit,
)
from prosim.io.cache import CacheWriter
from prosim.io.womd_proto import read_submission as read_proto
from prosim.scene import AgentType, LaneType, MapBuilder, MapFeatureKind, SceneSource, make_scene
from prosim.sim import ConstantVelocity, SimConfig, Simulator

T, CI, DT = 91, 10, 0.1
ORIGIN = np.array([1500.0, -700.0, 12.5])
META = SubmissionMetadata(
    account_name="me@lab.org",
    method_name="test-method",
    authors=("A", "B"),
    affiliation="Lab",
    description="d",
    method_link="https://x.org",
    num_model_parameters="0",
)


@pytest.fixture(autouse=True)
def _one_thread(single_torch_thread):
    yield


def road_scene(seed: int, n: int = 5, late: int | None = None):
    """A straight road with ``n`` vehicles (ids ``100 + i``); agent ``late`` appears only after the current step."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * DT
    pos = np.zeros((n, T, 3))
    for i in range(n):
        v = 5.0 + i + rng.uniform(0.5, 1.5) * np.sin(0.3 * 2 * np.pi * t)
        pos[i, :, 0] = -30.0 + 11.0 * i + np.concatenate([[0.0], np.cumsum(v[:-1] * DT)])
        pos[i, :, 1] = -1.75 if i % 2 == 0 else 1.75
        pos[i, :, 2] = 0.8 + 0.01 * i + 0.002 * t  # a slowly rising road: z from the log
    pos += ORIGIN
    valid = np.ones((n, T), bool)
    if late is not None:
        valid[late, : CI + 5] = False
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
    sid = f"road{seed:03d}"
    return make_scene(
        scenario_id=sid,
        agent_ids=[str(100 + i) for i in range(n)],
        agent_types=np.full(n, int(AgentType.VEHICLE)),
        position=pos,
        heading=np.zeros((n, T)),
        velocity=np.gradient(pos[..., :2], DT, axis=1),
        size=np.broadcast_to(np.array([4.5, 2.0, 1.6]), (n, 3)),
        valid=valid,
        current_index=CI,
        sdc_index=0,
        source=SceneSource("test", sid),
        frame_name="test",
        map_builder=mb,
        tracks_to_predict=[1, 2],
    )


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cache") / "c"
    with CacheWriter(out, shard_size=4) as w:
        for k in range(5):
            w.add(road_scene(k, late=4 if k == 1 else None))
    return out


def _small_model(tmp_path: Path) -> Path:
    from prosim.model import ProSimModel
    from prosim.model.synthetic import tiny_model_config

    torch.manual_seed(0)
    cfg = tiny_model_config()
    path = tmp_path / "tiny.safetensors"
    ProSimModel(cfg).save(path)
    return path


CFG = SubmitConfig(rollouts=2, batch_size=2, scenes_per_shard=2, progress=False)


def test_shards_follow_the_challenge_rules(cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "sub"
    res = submit("const-velocity", [cache], out, META, CFG)
    names = [p.name for p in res.shards]
    assert names == [f"submission.binproto-0000{i}-of-00003" for i in range(3)] and res.written == res.shards
    scenes = load_scenes([cache])
    seen = []
    for k, p in enumerate(res.shards):
        msg = read_proto(p)
        assert (
            msg.submission_type == 1
            and msg.account_name == "me@lab.org"
            and msg.unique_method_name == "test-method"
        )
        assert (
            list(msg.authors) == ["A", "B"]
            and msg.affiliation == "Lab"
            and msg.method_link == "https://x.org"
        )
        for f in (
            "uses_lidar_data",
            "uses_camera_data",
            "uses_public_model_pretraining",
            "num_model_parameters",
            "acknowledge_complies_with_closed_loop_requirement",
        ):
            assert msg.HasField(f), f  # the flags the current challenge requires are set explicitly
        assert msg.acknowledge_complies_with_closed_loop_requirement and not msg.uses_lidar_data
        assert [sr.scenario_id for sr in msg.scenario_rollouts] == [
            s.scenario_id for s in scenes[2 * k : 2 * k + 2]
        ]
        seen += [sr.scenario_id for sr in msg.scenario_rollouts]
    assert seen == [s.scenario_id for s in scenes]
    subs = wosac_io.read_submission(out)  # the shard directory reads back
    for scene in scenes:
        sub = subs[scene.scenario_id]
        live = [scene.agents.ids[i] for i in np.flatnonzero(scene.agents.valid[:, CI])]
        assert list(sub.object_ids) == live  # every object valid at the current step, nothing else
        assert sub.trajectories.shape == (2, len(live), 80, 4)
        # global (source) frame, z from the log: constant velocity from the logged current state
        src = scene.agents.position[:, CI] + np.asarray(scene.frame.origin)
        vel = scene.agents.velocity[:, CI]
        for a, oid in enumerate(live):
            i = scene.agents.ids.index(oid)
            np.testing.assert_allclose(
                sub.trajectories[:, a, 0, :2], np.broadcast_to(src[i, :2] + vel[i] * DT, (2, 2)), atol=2e-3
            )
            np.testing.assert_allclose(sub.trajectories[:, a, :, 2], src[i, 2], atol=1e-4)
    assert abs(subs["road000"].trajectories[0, 0, 0, 0] - 1500.0) < 50  # far from the scene-frame origin
    # the archive holds exactly the shards, byte for byte
    with tarfile.open(out / ARCHIVE_NAME) as tar:
        assert tar.getnames() == names
        for p in res.shards:
            assert tar.extractfile(p.name).read() == p.read_bytes()
    assert wosac_io.read_submission(out / ARCHIVE_NAME).keys() == subs.keys()


def test_resume_workers_and_settings(cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "sub"
    first = submit("const-velocity", [cache], out, META, CFG)
    ref = {p.name: p.read_bytes() for p in first.shards}
    arch = (out / ARCHIVE_NAME).read_bytes()
    # an interrupted run: shard 1 and the archive never written; a stray temp file from the kill
    (out / "submission.binproto-00001-of-00003").unlink()
    (out / ARCHIVE_NAME).unlink()
    again = submit("const-velocity", [cache], out, META, CFG)
    assert [p.name for p in again.written] == ["submission.binproto-00001-of-00003"] and len(again.kept) == 2
    assert {p.name: p.read_bytes() for p in again.shards} == ref and (out / ARCHIVE_NAME).read_bytes() == arch
    # another setting is refused, naming it
    with pytest.raises(ConfigError, match=r"config\.seed"):
        submit(
            "const-velocity",
            [cache],
            out,
            META,
            SubmitConfig(rollouts=2, batch_size=2, scenes_per_shard=2, seed=5, progress=False),
        )
    with pytest.raises(ConfigError, match="model"):
        submit("idm", [cache], out, META, CFG)
    # a shard that does not hold its scenes is named
    bad = out / "submission.binproto-00002-of-00003"
    bad.write_bytes((out / "submission.binproto-00000-of-00003").read_bytes())
    with pytest.raises(FormatError, match="00002-of-00003.*delete the shard"):
        submit("const-velocity", [cache], out, META, CFG)
    # rank shares write disjoint shards; together they give the same bytes
    split = tmp_path / "ranks"
    r1 = submit("const-velocity", [cache], split, META, CFG, rank=1, world_size=2)
    assert [p.name for p in r1.written] == ["submission.binproto-00001-of-00003"] and r1.archive is None
    r0 = submit("const-velocity", [cache], split, META, CFG, rank=0, world_size=2)
    assert len(r0.written) == 2 and {p.name: p.read_bytes() for p in r0.shards} == ref
    assert (split / ARCHIVE_NAME).read_bytes() == arch


def test_bad_metadata_and_config_are_named() -> None:
    with pytest.raises(ConfigError, match="--account-name"):
        SubmissionMetadata(account_name="me", method_name="m", num_model_parameters="1M").check()
    with pytest.raises(ConfigError, match="--num-model-parameters"):
        SubmissionMetadata(
            account_name="me@x.org", method_name="m", num_model_parameters="1.5 million"
        ).check()
    with pytest.raises(ConfigError, match="--method-name"):
        SubmissionMetadata(account_name="me@x.org", method_name=" ", num_model_parameters="1M").check()
    with pytest.raises(ConfigError, match="multiple of --batch-size"):
        SubmitConfig(batch_size=4, scenes_per_shard=6)
    assert [format_num_parameters(n) for n in (0, 999, 1500, 2_345_678, 7_000_000_000)] == [
        "0",
        "999",
        "2K",
        "2M",
        "7B",
    ]
    assert policy_facts(ConstantVelocity())["num_model_parameters"] == "0"


def _rollout(scene, m: int = 2):
    return Simulator(ConstantVelocity(), SimConfig()).rollout([scene], num_rollouts=m)


def test_rule_breaking_rollouts_name_the_scenario_and_object() -> None:
    scene = road_scene(7)
    ro = _rollout(scene)
    ids, traj = rollout_to_submission(ro, 0, scene, num_rollouts=2)
    assert ids == [100, 101, 102, 103, 104] and traj.shape == (2, 5, 80, 4)
    ro.position[0, 1, 3, 17, 0] = np.nan
    with pytest.raises(
        SubmissionRuleError, match="scenario road007 rollout 1 object 103 step 17: non-finite x"
    ):
        rollout_to_submission(ro, 0, scene, num_rollouts=2)
    with pytest.raises(SubmissionRuleError, match="road007: the rollout has 2 rollouts; expected 32"):
        rollout_to_submission(_rollout(scene), 0, scene)
    short = Simulator(ConstantVelocity(), SimConfig(future_steps=40)).rollout([scene], num_rollouts=2)
    with pytest.raises(
        SubmissionRuleError, match="road007: the rollout has 40 steps; the challenge needs exactly 80"
    ):
        rollout_to_submission(short, 0, scene, num_rollouts=2)
    other = road_scene(8, n=6)  # a rollout of another scene lacks object 105
    with pytest.raises(
        SubmissionRuleError, match="road008: object 105 is valid at the current step but the rollout"
    ):
        rollout_to_submission(_rollout(scene), 0, other, num_rollouts=2)


def test_round_trip_scores_equal_the_in_memory_rollouts(cache: Path, tmp_path: Path) -> None:
    """`prosim eval --submission` of what `prosim submit` wrote scores exactly the rollouts `prosim eval --model`
    makes in memory (same seeds: submit's chunk g uses seed + g like eval's realism chunks), for a stochastic
    model; the only change on the way is the proto's float32 in the global frame."""
    ckpt = _small_model(tmp_path)
    cfg = SubmitConfig(rollouts=3, batch_size=2, scenes_per_shard=4, seed=11, progress=False)
    out = tmp_path / "sub"
    submit(str(ckpt), [cache], out, META, cfg)
    scenes = load_scenes([cache])
    rconf = RealismConfig()
    from_file = wosac_io.score_submission(out, scenes, rconf)
    # in memory: the eval's own realism rollouts of the same policy, seed and batching
    spec = resolve_policy(str(ckpt))
    ev = evaluate(
        spec, scenes, EvalConfig(rollouts=3, batch_size=2, seed=11, controllability=False, progress=False)
    )
    mem = [r["metametric"] for r in ev.realism_scenes]
    assert [r.metametric for r in from_file] == pytest.approx(mem, abs=1e-6)
    assert aggregate_results(from_file, rconf)["metametric"] == pytest.approx(
        ev.realism["metametric"], abs=1e-6
    )
    # and exactly: the file's trajectories are the in-memory ones rounded to float32 in the global frame
    from prosim.eval.rollouts import make_simulator
    from prosim.eval.sampling import listed_prompts

    sim = make_simulator(spec.policy, scenes[:2], EvalConfig(rollouts=3, batch_size=2))
    ro = sim.rollout(scenes[:2], [listed_prompts(s) for s in scenes[:2]], num_rollouts=3, seed=11)
    subs = wosac_io.read_submission(out / ARCHIVE_NAME)
    for b, scene in enumerate(scenes[:2]):
        arr = simulated_from_rollout(scene, ro, b)
        glob = arr.copy()
        glob[..., :3] += np.asarray(scene.frame.origin)
        quant = glob.astype(np.float32).astype(np.float64)
        quant[..., :3] -= np.asarray(scene.frame.origin)
        got = wosac_io.align_to_scene(subs[scene.scenario_id], scene)
        np.testing.assert_array_equal(got, quant)
        assert score_scene(scene, got, rconf).metametric == score_scene(scene, quant, rconf).metametric
    assert not np.allclose(
        wosac_io.align_to_scene(subs["road000"], scenes[0])[0],
        wosac_io.align_to_scene(subs["road000"], scenes[0])[1],
    )  # stochastic rollouts differ


def test_partial_or_foreign_submission_is_named(cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "sub"
    submit("const-velocity", [cache], out, META, CFG)
    (out / "submission.binproto-00001-of-00003").unlink()
    with pytest.raises(
        FormatError,
        match=r"sub, field shards: partial submission: 1 of 3 shards missing \(first "
        r"submission.binproto-00001-of-00003\)",
    ):
        wosac_io.read_submission(out)
    one = out / "submission.binproto-00000-of-00003"
    other = load_scenes([cache])[3]  # road003 is not in shard 0
    with pytest.raises(FormatError, match=f"{one.name}.*no rollouts for scenario road003"):
        wosac_io.score_submission(one, [other])
    trunc = tmp_path / "trunc.binproto"
    trunc.write_bytes(one.read_bytes()[:1000])
    with pytest.raises(FormatError, match="trunc.binproto"):
        wosac_io.read_submission(trunc)
    manifest = json.loads((out / MANIFEST_NAME).read_text())
    assert manifest["config"]["rollouts"] == 2 and manifest["metadata"]["account_name"] == "me@lab.org"


def _files(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.name.startswith("submission.")}


@pytest.mark.distributed
def test_cli_two_gloo_ranks_and_workers_give_the_bytes_of_one_process(cache: Path, tmp_path: Path) -> None:
    from prosim.cli import main

    args = [
        "submit",
        "--model",
        "const-velocity",
        "--data",
        str(cache),
        "--account-name",
        "me@lab.org",
        "--method-name",
        "m",
        "-M",
        "2",
        "-b",
        "2",
        "--scenes-per-shard",
        "2",
        "--no-progress",
    ]
    assert main(args + ["--out", str(tmp_path / "one")]) == 0
    one = _files(tmp_path / "one")
    assert len(one) == 4  # 3 shards + the archive
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "prosim",
            *args,
            "--out",
            str(tmp_path / "ddp"),
            "--devices",
            "2",
            "--accelerator",
            "cpu",
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert "by rank 0 of 2" in res.stdout
    assert _files(tmp_path / "ddp") == one  # Lightning DDP on gloo: each rank its shards, merged archive
    assert main(args + ["--out", str(tmp_path / "workers"), "--workers", "2"]) == 0
    assert _files(tmp_path / "workers") == one


class _NanAfter(ConstantVelocity):
    """Constant velocity that breaks down (NaN) from the 30th planned step on."""

    def plan(self, ctx, state):
        out = super().plan(ctx, state)
        if state.step >= 30:
            out = out.clone()
            out[..., 0] = float("nan")
        return out


def test_a_rule_break_writes_nothing_for_its_shard(cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "sub"
    with pytest.raises(
        SubmissionRuleError, match=r"scenario road000 rollout 0 object 100 step \d+: non-finite"
    ):
        submit("const-velocity", [cache], out, META, CFG, policy=_NanAfter())
    assert not list(out.glob("submission.binproto-*")) and not list(out.glob(".*.tmp"))
    assert not (out / ARCHIVE_NAME).exists()


def test_write_submission_with_metadata_sets_the_required_flags(tmp_path: Path) -> None:
    scene = road_scene(3)
    arr = simulated_from_rollout(scene, _rollout(scene), 0)
    path = wosac_io.write_submission(tmp_path / "s.binproto", [scene], [arr], metadata=META)
    msg = read_proto(path)
    assert (
        msg.HasField("acknowledge_complies_with_closed_loop_requirement") and msg.num_model_parameters == "0"
    )
    assert wosac_io.read_submission(path)["road003"].trajectories.shape == (2, 5, 80, 4)
