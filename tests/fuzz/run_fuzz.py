"""CLI-level fuzz run over every reader, the native cache, prompt files and the local server.

``python tests/fuzz/run_fuzz.py --cases N [--seed S] [--out DIR] [--jobs J]`` (or
``scripts/fuzz.sh N``) generates ``N`` cases (:mod:`fuzz_corpus`), runs each target's cases in its
own worker process (:mod:`fuzz_worker`) and prints the table of the issue-13 audit: per target the
cases, clean outcomes, crashes (an exception outside the project's errors, an HTTP 5xx, or a
signal), hangs and the worker's peak memory. Crashes are listed below the table with their case
folders (kept under ``--out``). Exit code 1 when there is a crash, a hang, or a peak over
``--max-mb``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _run_target(target: str, cases: list[dict], out: Path, timeout_s: float) -> dict:
    cases_file = out / f"{target}.cases.jsonl"
    results_file = out / f"{target}.results.jsonl"
    cases_file.write_text("".join(json.dumps(c) + "\n" for c in cases))
    results_file.write_text("")
    results: dict[str, dict] = {}
    signals: list[dict] = []
    start = 0
    t0 = time.perf_counter()
    peak = 0
    while start < len(cases):
        proc = subprocess.run(
            [sys.executable, str(HERE / "fuzz_worker.py"), str(cases_file), str(results_file), str(start)],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )
        lines = [json.loads(x) for x in results_file.read_text().splitlines() if x.strip()]
        done = {x["id"]: x for x in lines if "outcome" in x}
        results.update(done)
        peak = max([peak] + [x["maxrss_mb"] for x in done.values()])
        if proc.returncode == 0:
            break
        started = [x["id"] for x in lines if x.get("started")]
        last = started[-1] if started else cases[start]["id"]
        if last in results:  # died between cases (should not happen): stop here
            signals.append({"id": last, "detail": f"worker exit {proc.returncode}: {proc.stderr[-300:]}"})
            break
        why = (
            f"signal {-proc.returncode}"
            if proc.returncode < 0
            else f"exit {proc.returncode}: {proc.stderr[-300:]}"
        )
        results[last] = {"id": last, "target": target, "outcome": "crash", "detail": why, "signal": True}
        signals.append(results[last])
        start = next(i for i, c in enumerate(cases) if c["id"] == last) + 1
    outcomes = [r["outcome"] for r in results.values()]
    return {
        "target": target,
        "cases": len(cases),
        "ran": len(results),
        "ok": outcomes.count("ok"),
        "crashes": outcomes.count("crash"),
        "hangs": outcomes.count("hang"),
        "signals": len(signals),
        "peak_mb": peak,
        "seconds": round(time.perf_counter() - t0, 1),
        "slowest_s": max([r.get("seconds", 0) for r in results.values()] or [0]),
        "failures": [r for r in results.values() if r["outcome"] != "ok"],
    }


def run(
    n: int, seed: int, out: Path, data_root: Path | None, jobs: int = 1, timeout_s: float = 7200
) -> list[dict]:
    """Generate and run the corpus; return one summary per target."""
    from fuzz_corpus import generate

    cases = generate(n, out, seed=seed, data_root=data_root)
    by_target: dict[str, list[dict]] = {}
    for c in cases:
        by_target.setdefault(c["target"], []).append(c)
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        rows = list(pool.map(lambda kv: _run_target(kv[0], kv[1], out, timeout_s), by_target.items()))
    return rows


def table(rows: list[dict]) -> str:
    """The Markdown table of a run."""
    lines = [
        "| target | cases | clean | crashes | hangs | signals | peak MB | slowest case s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['target']} | {r['cases']} | {r['ok']} | {r['crashes']} | {r['hangs']} | {r['signals']} "
            f"| {r['peak_mb']} | {r['slowest_s']:.1f} |"
        )
    tot = {k: sum(r[k] for r in rows) for k in ("cases", "ok", "crashes", "hangs", "signals")}
    lines.append(
        f"| **all** | {tot['cases']} | {tot['ok']} | {tot['crashes']} | {tot['hangs']} | {tot['signals']} "
        f"| {max(r['peak_mb'] for r in rows)} | {max(r['slowest_s'] for r in rows):.1f} |"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=1000, help="number of cases N")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="corpus folder (default: a temporary one)")
    parser.add_argument("--data", type=Path, default=None, help="real seed files (default $PROSIM_TEST_DATA)")
    parser.add_argument("--jobs", type=int, default=1, help="targets run in parallel")
    parser.add_argument("--max-mb", type=int, default=1024, help="peak memory allowed per worker")
    args = parser.parse_args(argv)
    data = args.data or (Path(os.environ["PROSIM_TEST_DATA"]) if os.environ.get("PROSIM_TEST_DATA") else None)
    out = args.out or Path(tempfile.mkdtemp(prefix="prosim-fuzz-"))
    t0 = time.perf_counter()
    rows = run(args.cases, args.seed, out, data, args.jobs)
    (out / "report.json").write_text(json.dumps(rows, indent=1))
    print(table(rows))
    print(
        f"\n{args.cases} cases, seed {args.seed}, {time.perf_counter() - t0:.0f} s; corpus and report in {out}"
    )
    for r in rows:
        for f in r["failures"][:20]:
            print(f"  {f['outcome']}: {f['id']}: {f['detail']}")
    bad = any(r["crashes"] or r["hangs"] or r["signals"] or r["peak_mb"] > args.max_mb for r in rows)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
