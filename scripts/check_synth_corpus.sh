#!/usr/bin/env bash
# Acceptance check of SUMO synthesis: generate 50 scenes and require every behaviour of
# `prosim synth --stats` (turns, lane changes, stops at red, starts from a stop, parked cars,
# pedestrians on crosswalks), < 1% vehicle box overlap and no vehicle heading step > 0.35 rad.
# About 1 CPU-second per scene. Needs prosim[sumo].
set -euo pipefail
OUT="${OUT:-$(mktemp -d)/synth50}"
prosim synth --n "${N:-50}" --seed "${SEED:-100}" --workers "${WORKERS:-$(nproc)}" --out "$OUT" --no-progress
prosim synth --stats "$OUT" --check
