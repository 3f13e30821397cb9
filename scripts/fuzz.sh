#!/usr/bin/env bash
# CLI-level fuzz run over every reader, the native cache, prompt files and the server (issue 13).
#   scripts/fuzz.sh N [--seed S] [--out DIR] [--jobs J]
# Real seed files come from $PROSIM_TEST_DATA when set (copied into the corpus folder only).
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
n=${1:-1000}
shift || true
exec nice -n 15 python "$here/tests/fuzz/run_fuzz.py" --cases "$n" "$@"
