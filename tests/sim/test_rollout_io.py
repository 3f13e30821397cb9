"""Rollout .npz round trip and clear errors for bad files."""

from __future__ import annotations

import numpy as np
import pytest

from prosim.errors import FormatError
from prosim.sim import FORMAT_VERSION, LogReplay, Rollout, Simulator


@pytest.fixture
def rollout(make_straight):
    scene = make_straight([(0, 0, 10), (30, 0, 8)], gaps={1: [60]})
    return scene, Simulator(LogReplay()).rollout([scene, scene], num_rollouts=2, seed=11)


def _rewrite(src, dst, **changes):
    with np.load(src) as data:
        arrays = {k: data[k] for k in data.files}
    arrays.update(changes)
    for k in [k for k, v in changes.items() if v is None]:
        del arrays[k]
    np.savez(dst, **arrays)


def test_round_trip(tmp_path, rollout):
    scene, ro = rollout
    path = ro.save(tmp_path / "sub" / "r.npz")
    back = Rollout.load(path)
    for name in (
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
        "simulated",
        "controller",
        "sdc_slot",
        "scenario_ids",
        "origin",
        "current_index",
    ):
        np.testing.assert_array_equal(getattr(back, name), getattr(ro, name), err_msg=name)
    assert back.dt == ro.dt and back.seed == 11
    assert back.position.dtype == np.float32 and back.valid.dtype == np.bool_
    back.check_scenes([scene, scene])
    assert not list((tmp_path / "sub").glob(".*tmp")), "no temporary file left behind"
    with np.load(path) as data:
        assert int(data["format_version"]) == FORMAT_VERSION and str(data["format"]) == "prosim.rollout"


def test_corrupt_and_truncated_files(tmp_path, rollout):
    _, ro = rollout
    path = ro.save(tmp_path / "r.npz")
    data = path.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(data[: len(data) // 2])
    (tmp_path / "junk.npz").write_bytes(b"this is not a zip file at all")
    for name in ("trunc.npz", "junk.npz"):
        with pytest.raises(FormatError, match="not a readable rollout") as err:
            Rollout.load(tmp_path / name)
        assert name in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(FormatError, match="not found"):
        Rollout.load(tmp_path / "missing.npz")


def test_wrong_content(tmp_path, rollout):
    _, ro = rollout
    src = ro.save(tmp_path / "r.npz")
    cases = {
        "version": ({"format_version": np.array(99)}, "format version 99"),
        "format": ({"format": np.array("something.else")}, "not a prosim rollout"),
        "missing": ({"heading": None}, "field heading: missing"),
        "agents": (
            {"agent_ids": np.array([["10", "11", "12"]] * 2)},
            "agent_ids has 3 agent slots but position has 2",
        ),
        "shape": ({"heading": np.zeros((2, 2, 2, 79), np.float32)}, "field heading: expected shape"),
        "nan": ({"position": np.full(ro.position.shape, np.nan, np.float32)}, "non-finite"),
        "dtype": ({"valid": ro.valid.astype(np.float32)}, "expected bool"),
        "pickle": ({"agent_ids": np.array([[1, 2]] * 2)}, "expected strings"),
    }
    for name, (changes, message) in cases.items():
        dst = tmp_path / f"{name}.npz"
        _rewrite(src, dst, **changes)
        with pytest.raises(FormatError, match=message) as err:
            Rollout.load(dst)
        assert str(dst) in str(err.value), name


def test_check_scenes_mismatch(rollout, make_straight):
    scene, ro = rollout
    other = make_straight([(0, 0, 10), (30, 0, 8), (60, 0, 8)])
    with pytest.raises(FormatError, match="3 agents valid at the current step but the rollout simulates 2"):
        ro.check_scenes([other, other])
    with pytest.raises(FormatError, match="rollout has 2 scenes"):
        ro.check_scenes([scene])
    renamed = make_straight([(0, 0, 10), (30, 0, 8)], scenario_id="elsewhere")
    with pytest.raises(FormatError, match="'elsewhere' but the rollout is for 'straight'"):
        ro.check_scenes([renamed, renamed])
