"""An output location that cannot take the file (here: a file where a folder belongs; the same
path as a read-only folder or a full disk) is one line naming the file, exit code 2 (issue 13)."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest

from prosim.cli import main
from prosim.errors import OutputError
from prosim.utils.atomic import atomic_write_bytes


@pytest.fixture
def blocked(tmp_path: Path) -> Path:
    f = tmp_path / "a_file"
    f.write_text("not a folder")
    return f


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "--scene", "embedded#3", "--model", "idm", "--steps", "5", "--out", "{b}/r.npz"],
        [
            "simulate",
            "--scene",
            "embedded#3",
            "--model",
            "idm",
            "--steps",
            "5",
            "--out",
            "{t}/r.npz",
            "--video",
            "{b}/r.gif",
        ],
        [
            "label",
            "{d}/gpudrive_json/tests_pytest_data_test.json",
            "--limit",
            "1",
            "--no-progress",
            "--out",
            "{b}/labels",
        ],
    ],
)
def test_unwritable_outputs_are_one_line(
    tmp_path: Path, blocked: Path, capsys, argv: list[str], data_root: Path
) -> None:
    argv = [a.format(b=blocked, t=tmp_path, d=data_root) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(blocked) in err[0] and "Traceback" not in err[0], err


def test_atomic_write_reports_full_disk_as_output_error(tmp_path: Path, monkeypatch) -> None:
    import os

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    target = tmp_path / "out.bin"
    with pytest.raises(OutputError) as info:
        atomic_write_bytes(target, b"x" * 100)
    assert str(target) in str(info.value) and "No space left" in str(info.value)
    assert not target.exists() and not list(tmp_path.iterdir())  # nothing half-written left behind
