"""The CI part of the CLI-level fuzz run (issue 13): a couple of hundred seeded cases over every
reader, the native cache, prompt files and the server: no crash, hang or signal, bounded memory.
The full run is ``scripts/fuzz.sh N`` (see the README's table)."""

from __future__ import annotations

import os
from pathlib import Path

from fuzz_corpus import TARGETS, generate
from run_fuzz import run, table

from prosim.utils.data import test_data_root as shared_data_root  # not collected as a test


def test_fuzz_smoke(tmp_path: Path) -> None:
    root = shared_data_root()
    data = root if root.is_dir() else None  # real seeds where the data is (synthetic seeds always)
    rows = run(200, seed=int(os.environ.get("PROSIM_FUZZ_SEED", "13")), out=tmp_path, data_root=data, jobs=2)
    assert {r["target"] for r in rows} == set(TARGETS)
    assert sum(r["ran"] for r in rows) == 200, table(rows)
    failures = [f for r in rows for f in r["failures"]]
    assert not failures, table(rows) + "\n" + "\n".join(f"{f['id']}: {f['detail']}" for f in failures[:10])
    assert max(r["peak_mb"] for r in rows) < 1024, table(rows)


def test_corpus_is_deterministic(tmp_path: Path) -> None:
    a = generate(40, tmp_path / "a", seed=5)
    b = generate(40, tmp_path / "b", seed=5)
    assert [c["id"] for c in a] == [c["id"] for c in b]
    for ca, cb in zip(a, b):
        if "path" in ca:
            pa, pb = Path(ca["path"]), Path(cb["path"])
            if pa.is_file():
                assert pa.read_bytes() == pb.read_bytes(), ca["id"]
        else:
            assert ca["request"] == cb["request"]
