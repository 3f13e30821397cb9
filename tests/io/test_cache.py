"""Native cache: round trip of every shared file, resumability, reader API and errors."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from prosim.errors import FormatError, ProsimError
from prosim.io import adapters, detect_format, load_scene, open_source
from prosim.io import cache as cache_mod
from prosim.io.cache import CacheWriter, NativeDataset, convert, decode_scene, encode_scene
from prosim.scene import AgentType, MapBuilder, MapFeatureKind, Scene, SceneSource, make_scene
from prosim.utils.data import test_data_root as _data_root

# --------------------------------------------------------------------------- helpers
_MODULE_OF = {
    "womd": "womd",
    "womd_example": "womd_example",
    "trajdata": "trajdata",
    "scenarionet": "scenarionet",
    "gpudrive": "gpudrive",
    "av2": "av2",
}


def _shared_sources() -> list[tuple[str, str]]:
    """(path relative to the data root, expected reader) of every shared scene file."""
    root = _data_root()
    out: list[tuple[str, str]] = []
    if not root.exists():
        return out
    for p in sorted((root / "womd").glob("*.tfrecord")):
        out.append((f"womd/{p.name}", "womd_example" if "example" in p.name else "womd"))
    if (root / "prosim_demo" / "trajdata_cache").exists():
        out.append(("prosim_demo/trajdata_cache", "trajdata"))
    for p in sorted((root / "scenarionet").rglob("*.pkl")):
        if p.name not in ("dataset_mapping.pkl", "dataset_summary.pkl"):
            out.append((str(p.relative_to(root)), "scenarionet"))
    for p in sorted((root / "gpudrive_json").glob("*.json")):
        out.append((f"gpudrive_json/{p.name}", "gpudrive"))
    for p in sorted((root / "av2").iterdir()) if (root / "av2").exists() else []:
        if p.is_dir():
            out.append((f"av2/{p.name}", "av2"))
    return out


_SHARED = _shared_sources()


def assert_same_scene(a: Scene, b: Scene) -> None:
    """Every field of ``a`` and ``b`` equal (arrays to float32 tolerance)."""
    assert a.scenario_id == b.scenario_id
    assert a.agents.ids == b.agents.ids
    for name in ("types", "valid"):
        np.testing.assert_array_equal(getattr(a.agents, name), getattr(b.agents, name), err_msg=name)
    for name in ("position", "heading", "velocity", "size"):
        np.testing.assert_allclose(
            getattr(a.agents, name), getattr(b.agents, name), rtol=1e-6, atol=1e-6, err_msg=name
        )
    for name in ("feature_ids", "kinds", "subtypes", "point_offsets", "edges", "edge_relations"):
        np.testing.assert_array_equal(getattr(a.map, name), getattr(b.map, name), err_msg=f"map.{name}")
    np.testing.assert_allclose(a.map.points, b.map.points, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(a.map.speed_limit, b.map.speed_limit, rtol=1e-6, equal_nan=True)
    for name in ("lane_ids", "lane_index", "states"):
        np.testing.assert_array_equal(
            getattr(a.signals, name), getattr(b.signals, name), err_msg=f"signals.{name}"
        )
    np.testing.assert_allclose(a.signals.stop_points, b.signals.stop_points, rtol=1e-6, atol=1e-6)
    assert (a.current_index, a.dt, a.sdc_index) == (b.current_index, b.dt, b.sdc_index)
    np.testing.assert_array_equal(a.tracks_to_predict, b.tracks_to_predict)
    np.testing.assert_array_equal(a.objects_of_interest, b.objects_of_interest)
    assert a.source == b.source
    assert a.frame == b.frame
    assert a.incomplete == b.incomplete
    assert a.summary() == b.summary()


def synthetic(i: int, num_agents: int = 6, num_steps: int = 30) -> Scene:
    rng = np.random.default_rng(i)
    a, t = num_agents, num_steps
    pos = rng.normal(0, 20, (a, t, 3)) + [500.0 + i, 100.0, 3.0]
    valid = rng.random((a, t)) > 0.2
    valid[0, 10] = True
    mb = MapBuilder()
    mb.add(1, MapFeatureKind.LANE, rng.normal(0, 30, (8, 3)) + [500, 100, 0], subtype=2, speed_limit=11.0)
    mb.add(2, MapFeatureKind.CROSSWALK, rng.normal(0, 5, (4, 2)) + [500, 100])
    mb.add(3, MapFeatureKind.STOP_SIGN, np.array([[510.0, 100.0, 0.0]]))
    mb.connect(3, 1, 4)
    states = rng.integers(0, 9, (1, t)).astype(np.int8)
    return make_scene(
        scenario_id=None if i == 2 else f"syn{i:04d}",
        agent_ids=[f"{i}-{k}" for k in range(a)],
        agent_types=rng.integers(1, 5, a),
        position=pos,
        heading=rng.uniform(-3, 3, (a, t)),
        velocity=rng.normal(0, 5, (a, t, 2)),
        size=rng.uniform(0.5, 5, (a, 3)),
        valid=valid,
        current_index=10,
        sdc_index=0,
        source=SceneSource("synthetic", f"/mem/{i}", i),
        frame_name="syn",
        map_builder=mb,
        signal_lane_ids=np.array([1]),
        signal_states=states,
        signal_stop_points=np.array([[505.0, 100.0, 0.0]]),
        tracks_to_predict=[1, 2],
        objects_of_interest=[3],
        incomplete=["test: synthetic"] if i == 3 else (),
    )


def tree_digest(path: Path) -> dict[str, str]:
    """sha256 of every file under ``path`` (relative names), temp files excluded."""
    return {
        str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(path.rglob("*"))
        if p.is_file() and not p.name.startswith(".")
    }


@pytest.fixture
def source_cache(tmp_path: Path) -> Path:
    """A native cache of 10 synthetic scenes, to use as a convert source."""
    out = tmp_path / "src_cache"
    with CacheWriter(out, shard_size=4) as w:
        for i in range(10):
            w.add(synthetic(i))
    return out


# --------------------------------------------------------------------------- round trip
@pytest.mark.data
@pytest.mark.parametrize("rel,fmt", _SHARED or [("<none>", "none")], ids=[r for r, _ in _SHARED] or ["none"])
def test_round_trip_every_shared_file(data_root: Path, tmp_path: Path, rel: str, fmt: str) -> None:
    if rel == "<none>":
        pytest.fail(f"no shared scene files found under {data_root}")
    module = _MODULE_OF[fmt]
    if importlib.util.find_spec(f"prosim.io.{module}") is None:
        pytest.xfail("adapter not written")
    assert fmt in adapters(), f"prosim/io/{module}.py exists but registers no reader named {fmt!r}"
    path = data_root / rel
    assert detect_format(path) == fmt
    reader = open_source(path)
    originals = list(reader)
    assert originals, f"{rel}: no scenes"
    out = convert([path], tmp_path / "cache", workers=1, progress=False)
    ds = NativeDataset(out)
    assert len(ds) == len(originals)
    assert ds.scenario_ids == [s.scenario_id for s in originals]
    assert ds.summaries() == [s.summary() for s in originals]
    for i, original in enumerate(originals):
        assert_same_scene(original, ds.load(i))
        if original.scenario_id is not None:
            assert ds.find(original.scenario_id).agents.ids == original.agents.ids


def test_record_round_trip_synthetic() -> None:
    for i in range(5):
        s = synthetic(i)
        data = encode_scene(s)
        assert len(data) % 64 == 0  # the header and every array are padded to 64-byte boundaries
        back = decode_scene(data)
        assert_same_scene(s, back)
        np.testing.assert_array_equal(back.agents.position, s.agents.position)  # bit exact
        assert back.agents.position.flags.writeable is False


def test_record_errors() -> None:
    data = encode_scene(synthetic(0))
    with pytest.raises(FormatError, match="magic"):
        decode_scene(b"XXXX" + data[4:])
    with pytest.raises(FormatError, match="truncated"):
        decode_scene(data[: len(data) // 2])


# --------------------------------------------------------------------------- writer / reader
def test_writer_reader_api(tmp_path: Path) -> None:
    scenes = [synthetic(i) for i in range(7)]
    out = tmp_path / "ds"
    with CacheWriter(out, shard_size=3) as w:
        for s in scenes:
            w.add(s)
        assert len(w) == 7
    assert sorted(p.name for p in (out / "shards").iterdir()) == [
        f"shard-0000{k}.{e}" for k in range(3) for e in ("bin", "json")
    ]
    assert detect_format(out) == "prosim"
    ds = open_source(out)
    assert isinstance(ds, NativeDataset) and len(ds) == 7
    assert ds.scenario_ids == [s.scenario_id for s in scenes]
    assert ds.summaries() == [s.summary() for s in scenes]
    for i, s in enumerate(scenes):
        assert_same_scene(s, ds[i])
    assert ds.find("syn0005").scenario_id == "syn0005"
    assert load_scene(f"{out}#syn0004").agents.ids == scenes[4].agents.ids
    with pytest.raises(ProsimError, match="no scene with scenario_id"):
        ds.find("nope")
    with pytest.raises(IndexError):
        ds.load(7)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["version"] == cache_mod.FORMAT_VERSION and manifest["num_scenes"] == 7
    assert (out / "manifest.json").stat().st_mode & 0o044  # readable by others (umask permitting)


def test_writer_resume_is_identical(tmp_path: Path) -> None:
    scenes = [synthetic(i) for i in range(10)]
    ref = tmp_path / "ref"
    with CacheWriter(ref, shard_size=3) as w:
        for s in scenes:
            w.add(s)
    # a producer killed after 8 scenes: shards 0, 1 complete, the third shard lost, no manifest
    crashed = tmp_path / "crashed"
    w = CacheWriter(crashed, shard_size=3)
    for s in scenes[:8]:
        w.add(s)
    del w
    assert not (crashed / "manifest.json").exists()
    with pytest.raises(FormatError):
        NativeDataset(crashed)
    # resume by adding everything again ...
    again = CacheWriter(crashed, shard_size=3)
    assert again.num_stored == 6
    assert again.stored_scenario_ids == [s.scenario_id for s in scenes[:6]]
    for s in scenes:
        again.add(s)
    again.close()
    assert tree_digest(crashed) == tree_digest(ref)
    # ... or by skipping what is stored
    crashed2 = tmp_path / "crashed2"
    w = CacheWriter(crashed2, shard_size=3)
    for s in scenes[:4]:
        w.add(s)
    w2 = CacheWriter(crashed2, shard_size=3)
    for s in scenes[w2.skip_stored() :]:
        w2.add(s)
    w2.close()
    assert tree_digest(crashed2) == tree_digest(ref)
    # a different producer is refused
    w3 = CacheWriter(crashed2, shard_size=3)
    with pytest.raises(ProsimError, match="not deterministic"):
        w3.add(synthetic(99))


def test_convert_resume_after_interruption_is_identical(
    tmp_path: Path, source_cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ref = convert([source_cache], tmp_path / "ref", shard_size=3, progress=False)
    real = cache_mod._write_shard
    calls = {"n": 0}

    def dying(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt  # killed while writing the third shard
        return real(*args, **kwargs)

    monkeypatch.setattr(cache_mod, "_write_shard", dying)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        convert([source_cache], out, shard_size=3, progress=False)
    assert not (out / "manifest.json").exists()
    assert sorted(p.name for p in (out / "shards").glob("*.json")) == ["shard-00000.json", "shard-00001.json"]
    monkeypatch.setattr(cache_mod, "_write_shard", real)
    written = []
    monkeypatch.setattr(
        cache_mod, "_write_shard", lambda o, k, *a, **kw: written.append(k) or real(o, k, *a, **kw)
    )
    convert([source_cache], out, shard_size=3, progress=False)
    assert written == [2, 3]  # only the missing shards
    assert tree_digest(out) == tree_digest(ref)
    ds = NativeDataset(out)
    src = NativeDataset(source_cache)
    for i in range(len(src)):
        assert_same_scene(src[i], ds[i])


@pytest.mark.slow
def test_convert_killed_midway_and_restarted(tmp_path: Path, source_cache: Path) -> None:
    """A real SIGKILL of ``prosim convert`` (workers=2) midway; the rerun matches a fresh run."""
    # a source big enough that the run is still going when we kill it
    big = tmp_path / "big"
    with CacheWriter(big, shard_size=50) as w:
        for i in range(120):
            w.add(synthetic(i % 10, num_agents=40, num_steps=91))
    ref = convert([big], tmp_path / "ref", shard_size=4, progress=False)
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "prosim",
        "convert",
        str(big),
        "--out",
        str(out),
        "--shard-size",
        "4",
        "--workers",
        "2",
        "--no-progress",
    ]
    proc = subprocess.Popen(cmd, start_new_session=True)
    deadline = time.time() + 60
    while time.time() < deadline and not (out / "shards" / "shard-00003.json").exists():
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    if (out / "manifest.json").exists():
        pytest.skip("convert finished before it could be killed")
    done = len(list((out / "shards").glob("*.json")))
    assert 0 < done < 30
    rc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert rc.returncode == 0, rc.stderr
    assert tree_digest(out) == tree_digest(ref)


def test_convert_parallel_equals_serial(tmp_path: Path, source_cache: Path) -> None:
    a = convert([source_cache], tmp_path / "a", shard_size=4, workers=1, progress=False)
    b = convert([source_cache], tmp_path / "b", shard_size=4, workers=2, progress=False)
    assert tree_digest(a) == tree_digest(b)


def test_convert_refuses_other_outputs(tmp_path: Path, source_cache: Path) -> None:
    out = convert([source_cache], tmp_path / "o", shard_size=4, progress=False)
    with pytest.raises(ProsimError, match="other sources or settings"):
        convert([source_cache], out, shard_size=5, progress=False)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("x")
    with pytest.raises(ProsimError, match="other files"):
        convert([source_cache], foreign, progress=False)
    with pytest.raises(ProsimError, match="not written by convert"):
        convert([tmp_path / "o"], source_cache, progress=False)
    # the same command again is a no-op resume
    before = tree_digest(out)
    convert([source_cache], out, shard_size=4, progress=False)
    assert tree_digest(out) == before


def test_damaged_cache_errors(tmp_path: Path, source_cache: Path) -> None:
    out = tmp_path / "dmg"
    convert([source_cache], out, shard_size=10, progress=False)
    shard = out / "shards" / "shard-00000.bin"
    data = bytearray(shard.read_bytes())
    ds = NativeDataset(out)
    off = int(ds._offset[3]) + int(ds._length[3]) - 10
    data[off] ^= 0xFF
    shard.write_bytes(bytes(data))
    ds = NativeDataset(out)
    ds.load(2)
    with pytest.raises(FormatError, match="CRC32C mismatch.*") as err:
        ds.load(3)
    assert "record 3" in str(err.value) and "shard-00000.bin" in str(err.value)
    # the broken scene is skipped on request and reported in the manifest
    out2 = convert([out], tmp_path / "skip", on_error="skip", progress=False)
    assert len(NativeDataset(out2)) == 9
    skipped = json.loads((out2 / "manifest.json").read_text())["skipped"]
    assert [s["record"] for s in skipped] == [3] and "CRC32C" in skipped[0]["error"]
    with pytest.raises(ProsimError, match="CRC32C"):
        convert([out], tmp_path / "raise", progress=False)
    shard.write_bytes(bytes(data[:-100]))
    with pytest.raises(FormatError, match="bytes"):
        NativeDataset(out)
    m = json.loads((source_cache / "manifest.json").read_text())
    m["version"] = 99
    (source_cache / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(FormatError, match="version 99"):
        NativeDataset(source_cache)


def test_incomplete_convert_is_detected_with_a_clear_error(
    tmp_path: Path, source_cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(cache_mod, "_finalize", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt))
    with pytest.raises(KeyboardInterrupt):
        convert([source_cache], tmp_path / "half", progress=False)
    assert detect_format(tmp_path / "half") == "prosim"
    with pytest.raises(FormatError, match="resume"):
        open_source(tmp_path / "half")


def test_expand_sources_scans_directories(tmp_path: Path, source_cache: Path) -> None:
    (tmp_path / "README.txt").write_text("not a scene")
    found = cache_mod.expand_sources([tmp_path])
    assert found == [(source_cache, "prosim")]
    with pytest.raises(ProsimError):
        cache_mod.expand_sources([tmp_path / "README.txt"])


def test_convert_and_eval_see_the_same_scenes_of_a_nested_directory(tmp_path: Path) -> None:
    """Sources two levels down are found by both ``prosim convert DIR`` and ``prosim eval --data DIR``."""
    from prosim.eval.scenes import load_scenes

    outer = tmp_path / "outer"
    for name, seeds in (("a", range(3)), ("b", range(3, 5))):
        with CacheWriter(outer / "level1" / name, shard_size=2) as w:
            for i in seeds:
                w.add(synthetic(i))
    (outer / "notes.txt").write_text("not a scene")
    found = cache_mod.expand_sources([outer])
    assert found == [(outer / "level1" / "a", "prosim"), (outer / "level1" / "b", "prosim")]
    converted = NativeDataset(convert([outer], tmp_path / "converted", progress=False))
    evaluated = load_scenes([outer])
    assert [s.scenario_id for s in evaluated] == [
        converted.load(i).scenario_id for i in range(len(converted))
    ]
    assert len(evaluated) == 5


def test_agent_type_enum_survives(tmp_path: Path) -> None:
    s = synthetic(1)
    back = decode_scene(encode_scene(s))
    assert back.agents.counts_by_type() == s.agents.counts_by_type()
    assert set(np.unique(back.agents.types)) <= {t.value for t in AgentType}


def test_writer_appends_to_a_finished_dataset(tmp_path: Path) -> None:
    scenes = [synthetic(i) for i in range(8)]
    ref = tmp_path / "ref"
    with CacheWriter(ref, shard_size=3) as w:
        for s in scenes:
            w.add(s)
    out = tmp_path / "out"
    with CacheWriter(out, shard_size=3) as w:
        for s in scenes[:4]:
            w.add(s)
    assert len(NativeDataset(out)) == 4
    w = CacheWriter(out, shard_size=3)
    assert w.num_stored == 3  # the final partial shard is rewritten
    for s in scenes[w.skip_stored() :]:
        w.add(s)
    assert not (out / "manifest.json").exists()  # incomplete while appending
    w.close()
    assert tree_digest(out) == tree_digest(ref)
    with pytest.raises(ProsimError, match="shard_size"):
        CacheWriter(out, shard_size=4)
