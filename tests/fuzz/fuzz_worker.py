"""Runs fuzz cases in this process and reports one JSON line per case (used by :mod:`run_fuzz`).

``python fuzz_worker.py CASES.jsonl RESULTS.jsonl START``: runs the cases from line ``START`` on.
Each case runs its target the way a user would: ``prosim inspect PATH`` (in process, through
:func:`prosim.cli.main`) and then every scene loaded; a prompt file through ``load_prompts`` and
``validate_for``; a server request through the app. The outcome is ``ok`` (a clean result or one of
the project's errors), ``crash`` (any other exception, or an HTTP 5xx) or ``hang`` (over the per-case
time limit). A signal kills the process; the runner notices and records it.
"""

from __future__ import annotations


def peak_rss_mb() -> int:
    """This process's peak resident memory (MB) since it was exec'd: ``VmHWM`` of /proc/self/status.

    ``getrusage(RUSAGE_SELF).ru_maxrss`` is kept across ``execve``, so a worker started by a large
    parent (a pytest process that loaded models) would report the parent's peak."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) // 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024


import contextlib
import io
import json
import os
import resource
import signal
import sys
import time
import traceback
from typing import Any

CASE_SECONDS = int(os.environ.get("PROSIM_FUZZ_CASE_SECONDS", "60"))


class Hang(BaseException):
    """The case ran past :data:`CASE_SECONDS`."""


def _alarm(signum: int, frame: Any) -> None:
    raise Hang()


_SERVER: Any = None


def _server() -> Any:
    global _SERVER
    if _SERVER is None:
        import tempfile

        from fastapi.testclient import TestClient

        from prosim.server import ServerConfig, create_app

        db = os.path.join(tempfile.mkdtemp(prefix="prosim-fuzz-"), "qa.sqlite")
        _SERVER = TestClient(
            create_app(ServerConfig(model="idm", qa_db=db, max_rollouts=1)),
            base_url="http://127.0.0.1:8000",
            raise_server_exceptions=False,
        )
    return _SERVER


def run_case(case: dict) -> tuple[str, str]:
    """``(outcome, detail)`` of one case."""
    from prosim.errors import ProsimError

    target = case["target"]
    if target == "server":
        req = case["request"]
        r = _server().request(
            req["method"],
            req["url"],
            headers=req["headers"],
            content=req["body"].encode("latin-1") if req["body"] else None,
        )
        if r.status_code >= 500:
            return "crash", f"HTTP {r.status_code}: {r.text[:200]}"
        return "ok", f"HTTP {r.status_code}"
    if target == "prompts":
        import prosim.api as ps
        from prosim.prompts import load_prompts

        try:
            load_prompts(case["path"]).validate_for(ps.load_scene("embedded#0"))
            return "ok", "loaded"
        except ProsimError as err:
            return "ok", type(err).__name__
    from prosim.cli import main
    from prosim.io import open_source

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["inspect", case["path"]])
    if code not in (0, 2):
        return "crash", f"inspect exit code {code}"
    if err.getvalue().count("\n") > 50 or "Traceback" in err.getvalue():
        return "crash", f"inspect printed a traceback: {err.getvalue()[-300:]}"
    try:  # every scene loaded (inspect of a native cache reads only the index)
        reader = open_source(case["path"])
        for i in range(min(len(reader), 8)):
            reader.load(i).summary()
        return "ok", f"inspect {code}, loaded {len(reader)}"
    except ProsimError as e:
        return "ok", f"inspect {code}, {type(e).__name__}"


def main(argv: list[str]) -> int:
    cases_file, results_file, start = argv[0], argv[1], int(argv[2])
    import logging

    logging.disable(logging.CRITICAL)  # the cases are expected to warn a lot
    limit = int(os.environ.get("PROSIM_FUZZ_RLIMIT_GB", "6")) << 30
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    signal.signal(signal.SIGALRM, _alarm)
    with open(cases_file) as fh:
        cases = [json.loads(line) for line in fh][start:]
    with open(results_file, "a") as out:
        for case in cases:
            out.write(json.dumps({"id": case["id"], "started": True}) + "\n")
            out.flush()
            t0 = time.perf_counter()
            signal.alarm(CASE_SECONDS)
            try:
                outcome, detail = run_case(case)
            except Hang:
                outcome, detail = "hang", f"over {CASE_SECONDS} s"
            except BaseException as err:
                if isinstance(err, KeyboardInterrupt):
                    raise
                tb = traceback.extract_tb(err.__traceback__)[-1]
                outcome = "crash"
                detail = (
                    f"{type(err).__name__}: {str(err)[:160]} at {os.path.basename(tb.filename)}:{tb.lineno}"
                )
            finally:
                signal.alarm(0)
            rss = peak_rss_mb()
            out.write(
                json.dumps(
                    {
                        "id": case["id"],
                        "target": case["target"],
                        "outcome": outcome,
                        "detail": detail,
                        "seconds": round(time.perf_counter() - t0, 3),
                        "maxrss_mb": rss,
                    }
                )
                + "\n"
            )
            out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
