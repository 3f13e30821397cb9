"""The restricted unpickler: refuses code-running globals, loads the real trajdata / ScenarioNet pickles."""

from __future__ import annotations

import os
import pickle
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pytest

from prosim.errors import FormatError, ProsimError, UnsafePickleError
from prosim.io.safe_pickle import (
    DefaultDictStandIn,
    GlobalRef,
    PartialStandIn,
    RecordStandIn,
    TrajdataAgentType,
    restricted_load,
)


class _RunsCode:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (os.system, (f"touch {self.marker}",))


def test_planted_os_system_pickle_is_refused_without_side_effects(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps({"tracks": [_RunsCode(marker)]}))
    with pytest.raises(UnsafePickleError) as info:
        restricted_load(evil)
    msg = str(info.value)
    assert str(evil) in msg and "system" in msg and "\n" not in msg
    assert not marker.exists()


@pytest.mark.parametrize(
    "payload",
    [
        b"cbuiltins\neval\n(V1+1\ntR.",
        b"cbuiltins\ngetattr\n(cbuiltins\nobject\nV__subclasses__\ntR.",
        b"csubprocess\ncall\n(Vls\ntR.",
        b"cdill._dill\n_load_type\n(VCodeType\ntR.",
        b"ctrajdata.dataset_specific.waymo.waymo_dataset\nconst_lambda\n(K\x01tR.",
    ],
)
def test_dangerous_globals_are_refused(payload: bytes) -> None:
    with pytest.raises(UnsafePickleError) as info:
        restricted_load(payload, path="x.pkl")
    assert str(info.value).startswith("x.pkl:")


def test_persistent_ids_are_refused() -> None:
    with pytest.raises(UnsafePickleError):
        restricted_load(b"\x80\x02P1\n.", path="p.pkl")


def test_plain_values_round_trip() -> None:
    value = {
        "a": np.arange(6, dtype=np.float32).reshape(2, 3),
        "b": np.float64(2.5),
        "c": {1, 2},
        "d": frozenset({"x"}),
        "e": OrderedDict(k=1),
        "f": complex(1, 2),
        "g": slice(1, 5),
        "h": np.array(["s", "t"]),
        "i": bytearray(b"zz"),
    }
    for protocol in (2, 4, 5):
        out = restricted_load(pickle.dumps(value, protocol=protocol))
        np.testing.assert_array_equal(out["a"], value["a"])
        assert out["b"] == 2.5 and out["c"] == {1, 2} and out["e"] == OrderedDict(k=1)
        assert out["g"] == slice(1, 5) and list(out["h"]) == ["s", "t"] and out["f"] == complex(1, 2)


def test_truncated_and_garbage_pickles_give_one_line_format_errors(tmp_path: Path) -> None:
    good = pickle.dumps({"x": np.zeros(100)})
    bad = tmp_path / "cut.pkl"
    bad.write_bytes(good[: len(good) // 2])
    with pytest.raises(FormatError) as info:
        restricted_load(bad)
    assert str(bad) in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(FormatError):
        restricted_load(b"not a pickle at all", path="g.pkl")
    with pytest.raises(ProsimError):
        restricted_load(tmp_path / "missing.pkl")


def test_stand_ins_never_call_factories() -> None:
    d = DefaultDictStandIn(GlobalRef("m", "f"))
    with pytest.raises(KeyError):
        d["absent"]
    with pytest.raises(UnsafePickleError):
        GlobalRef("m", "f")()


def test_real_trajdata_metadata_loads(demo_cache_dir: Path) -> None:
    env = demo_cache_dir / "waymo_train"
    records = restricted_load(env / "scenes_list.dill")
    assert len(records) == 16 and records[3][0] == "scene_3" and records[3][2] == 3
    metas = sorted(env.glob("scene_*/scene_metadata_dt0.10.dill"))
    assert len(metas) == 16
    for path in metas:
        meta = restricted_load(path)
        assert isinstance(meta, RecordStandIn)
        assert meta.name == path.parent.name and meta.dt == pytest.approx(0.1) and meta.length_timesteps == 91
        assert meta.env_metadata.name == "waymo_train"
        split = meta.env_metadata.scene_split_map
        assert isinstance(split, DefaultDictStandIn) and isinstance(split.default_factory, PartialStandIn)
        assert split.default_factory.keywords == {"const_val": "train"}
        assert all(isinstance(a.type, TrajdataAgentType) for a in meta.agents)
        assert "ego" in [a.name for a in meta.agents]
        index = restricted_load(path.parent / "scene_index_dt0.10.pkl")
        assert isinstance(index, dict) and len(index) > 0


def test_real_scenarionet_pickles_load(data_root: Path) -> None:
    files = sorted((data_root / "scenarionet").glob("*/*.pkl"))
    assert len(files) >= 11
    for path in files:
        obj = restricted_load(path)
        assert isinstance(obj, dict)
        if path.name.startswith("dataset_"):
            continue
        assert {"tracks", "map_features", "metadata"} <= set(obj)
