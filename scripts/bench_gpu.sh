#!/usr/bin/env bash
# Full ProSim rollout-latency table (paper Tables A2-A4 layout) on one CUDA GPU.
# Usage: scripts/bench_gpu.sh [OUT.json] [extra `prosim bench` flags, e.g. --data DIR#3 --lm PATH]
# Paper-sized model, batch 1/4/8/16 x agents 16/32/64/128 x {unconditional, prompts, prompts+text}
# x prompt quantity 25-100 %, 1 warm-up + median of 5 runs per cell. Under 5 minutes on an H100.
set -euo pipefail
out="${1:-bench_gpu.json}"
shift || true
python -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else "no CUDA device visible")'
start=$(date +%s)
python -m prosim bench --device cuda --json --out "$out" "$@" > /dev/null
echo "wrote $out in $(( $(date +%s) - start )) s"
