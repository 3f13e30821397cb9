#!/usr/bin/env bash
# Generate the SUMO training corpus (default 6000 scenes) in the background with all cores.
#
#   scripts/make_corpus.sh                       # -> corpus/synth, seed 0, all cores
#   N=10000 OUT=/data/synth SEED=1 WORKERS=8 scripts/make_corpus.sh
#   tail -f corpus/synth.log                     # progress
#
# Resumable: rerun the same command after a crash or kill; complete shards are kept and generation
# continues from the first missing scene (the result is identical to an uninterrupted run).
# Needs the SUMO extra: pip install 'prosim[sumo]'.
set -euo pipefail
N="${N:-6000}"
OUT="${OUT:-corpus/synth}"
SEED="${SEED:-0}"
WORKERS="${WORKERS:-$(nproc)}"
LOG="${LOG:-${OUT%/}.log}"
mkdir -p "$(dirname "$OUT")"
if [[ "${FOREGROUND:-0}" == "1" ]]; then
  exec prosim synth --n "$N" --out "$OUT" --seed "$SEED" --workers "$WORKERS" --no-progress
fi
nohup nice -n 10 prosim synth --n "$N" --out "$OUT" --seed "$SEED" --workers "$WORKERS" --no-progress \
  >"$LOG" 2>&1 &
echo "prosim synth running in the background (pid $!); log: $LOG; rerun this command to resume"
