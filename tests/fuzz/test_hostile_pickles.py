"""Hostile pickles (issue 13): every case gives a clean project error, no signal, bounded memory,
and leaves no process-wide change behind. The loads run in a child process so that a crash shows
up as a failed test rather than a dead test run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hostile_pickles import HARMLESS, MALFORMED, hostile_pickles

_CHILD = r"""
import json, os, pathlib, resource, sys
resource.setrlimit(resource.RLIMIT_AS, (8 << 30, 8 << 30))  # keep a regression from swamping the machine
import numpy as np
from prosim.errors import ProsimError
from prosim.io.safe_pickle import DEFAULT_ALLOWED, restricted_load
from prosim.io.scenarionet import ScenarioNetReader

def touch(value):  # read everything a consumer would (repr, array data)
    repr(value)
    if isinstance(value, dict):
        for v in value.values():
            touch(v)
    elif isinstance(value, np.ndarray):
        value.tolist()

def peak_mb():  # VmHWM: ru_maxrss is kept across execve and would report the parent pytest's peak
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) // 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024

names = {k: getattr(v, "global_name", None) for k, v in DEFAULT_ALLOWED.items()}
out = {}
for path in sorted(pathlib.Path(sys.argv[1]).glob("*.pkl")):
    for how in ("load", "reader"):
        key = f"{path.stem}:{how}"
        try:
            if how == "load":
                touch(restricted_load(path))
            else:
                ScenarioNetReader(path).load(0)
            out[key] = "loaded"
        except ProsimError as err:
            out[key] = type(err).__name__ + ("" if "\n" not in str(err) and str(path) in str(err) else ":badmsg")
        except Exception as err:
            out[key] = "CRASH " + type(err).__name__
after = {
    "fspath": os.fspath(pathlib.Path("a") / "b"),
    "joinpath": str(pathlib.PurePosixPath("a").joinpath("b")),
    "names": names == {k: getattr(v, "global_name", None) for k, v in DEFAULT_ALLOWED.items()},
    "float64": repr(np.dtype("f8")),
    "valid_load": restricted_load(sys.argv[2])["a"].tolist(),
}
print(json.dumps({"cases": out, "after": after,
                  "maxrss_mb": peak_mb()}))
"""


def test_hostile_pickles_give_clean_errors_in_bounded_memory(tmp_path: Path) -> None:
    import pickle

    import numpy as np

    cases = hostile_pickles()
    assert len(cases) >= 50
    for name, data in cases.items():
        (tmp_path / f"{name}.pkl").write_bytes(data)
    valid = tmp_path / "valid.bin"
    valid.write_bytes(pickle.dumps({"a": np.arange(3.0)}))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, str(tmp_path), str(valid)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        check=False,
    )
    assert proc.returncode == 0, (
        f"child died (signal {-proc.returncode})" if proc.returncode < 0 else proc.stderr[-2000:]
    )
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    results = report["cases"]
    for name in cases:
        got = results[f"{name}:load"]
        if name in HARMLESS:
            assert got in ("loaded", "UnsafePickleError", "FormatError"), (name, got)
        elif name in MALFORMED:
            assert got in ("UnsafePickleError", "FormatError"), (name, got)
        else:
            assert got == "UnsafePickleError", (name, got)
        assert results[f"{name}:reader"] in ("UnsafePickleError", "FormatError"), (
            name,
            results[f"{name}:reader"],
        )
    after = report["after"]
    assert after == {
        "fspath": "a/b",
        "joinpath": "a/b",
        "names": True,
        "float64": "dtype('float64')",
        "valid_load": [0.0, 1.0, 2.0],
    }
    assert report["maxrss_mb"] < 600, report["maxrss_mb"]


def test_inspect_reports_the_audit_pickle_in_one_line(tmp_path: Path) -> None:
    evil = tmp_path / "sd_evil.pkl"
    evil.write_bytes(hostile_pickles()["ndarray_object_dtype_from_bytes"])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    proc = subprocess.run(
        [sys.executable, "-m", "prosim", "inspect", str(evil)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        check=False,
    )
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-500:])
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(evil) in lines[0] and "object dtype" in lines[0]


@pytest.mark.parametrize(
    "name", ["build_on_purepath_class", "build_on_record_class", "build_on_const_lambda"]
)
def test_state_never_reaches_a_class(name: str) -> None:
    import pathlib

    from prosim.errors import UnsafePickleError
    from prosim.io.safe_pickle import restricted_load

    with pytest.raises(UnsafePickleError):
        restricted_load(hostile_pickles()[name], path="c.pkl")
    assert os.fspath(pathlib.Path("x")) == "x"
