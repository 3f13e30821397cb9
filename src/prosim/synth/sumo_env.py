"""Locating and running Eclipse SUMO (an optional extra: ``pip install prosim[sumo]``).

The PyPI wheels (``eclipse-sumo``, ``libsumo``, ``sumolib``) ship the binaries under
``sumo.SUMO_HOME/bin`` and the tools (``randomTrips.py``) under ``sumo.SUMO_HOME/tools``; nothing
needs ``SUMO_HOME`` to be set. Every subprocess gets its own working directory so parallel workers
never share a file name.
"""

from __future__ import annotations

import contextlib
import functools
import io
import logging
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from prosim.errors import ProsimError

log = logging.getLogger(__name__)


class SumoError(ProsimError):
    """SUMO is missing, or one of its programs failed."""


@functools.lru_cache(maxsize=1)
def sumo_home() -> Path:
    """The SUMO installation of the ``eclipse-sumo`` wheel (or ``$SUMO_HOME``)."""
    try:
        import sumo  # type: ignore[import-not-found]

        home = Path(sumo.SUMO_HOME)
    except ImportError:
        env = os.environ.get("SUMO_HOME")
        if not env:
            raise SumoError(
                "SUMO is not installed; expected `pip install prosim[sumo]` (eclipse-sumo, sumolib, libsumo)"
            ) from None
        home = Path(env)
    if not (home / "bin").is_dir():
        raise SumoError("no bin/ folder in the SUMO installation", path=home)
    return home


def sumo_available() -> bool:
    """True when the SUMO binaries, sumolib and libsumo can all be used."""
    try:
        sumo_home()
        import sumolib  # noqa: F401  # type: ignore[import-not-found]

        libsumo()
    except (SumoError, ImportError):
        return False
    return binary("netconvert").exists()


def binary(name: str) -> Path:
    """Path of the SUMO program ``name`` (``sumo``, ``netconvert``, ``netgenerate``, ``duarouter``)."""
    exe = sumo_home() / "bin" / (name + (".exe" if os.name == "nt" else ""))
    if not exe.exists():
        raise SumoError(f"SUMO program {name!r} not found", path=exe)
    return exe


def tool(name: str) -> Path:
    """Path of a SUMO python tool such as ``randomTrips.py``."""
    path = sumo_home() / "tools" / name
    if not path.exists():
        raise SumoError(f"SUMO tool {name!r} not found", path=path)
    return path


@functools.lru_cache(maxsize=1)
def libsumo() -> Any:
    """The ``libsumo`` module (imported once; its pyarrow version notice is swallowed)."""
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        try:
            import libsumo as module  # type: ignore[import-not-found]
        except ImportError as err:
            raise SumoError(
                f"libsumo is not importable ({err}); expected `pip install prosim[sumo]`"
            ) from None
    return module


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["SUMO_HOME"] = str(sumo_home())
    env.setdefault("PYTHONHASHSEED", "0")
    return env


def run_program(args: Sequence[str | os.PathLike[str]], cwd: Path, what: str) -> None:
    """Run a SUMO program or tool in ``cwd``; :class:`SumoError` with its last output line on failure."""
    cmd = [os.fspath(a) for a in args]
    if cmd[0].endswith(".py"):
        cmd = [sys.executable, *cmd]
    proc = subprocess.run(
        cmd, cwd=cwd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, check=False
    )
    if proc.returncode != 0:
        lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
        tail = lines[-1] if lines else "no output"
        raise SumoError(f"{what} failed (exit {proc.returncode}): {tail}", path=cwd)
    log.debug("%s: %s", what, proc.stdout[-2000:])
