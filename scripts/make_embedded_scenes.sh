#!/usr/bin/env bash
# Regenerate the embedded default scenes shipped in src/prosim/assets/scenes (needs prosim[sumo]).
# 18 scenes, one per simulation, cycling through all six network templates; about 3 MB.
set -euo pipefail
cd "$(dirname "$0")/.."
DEST=src/prosim/assets/scenes
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
prosim synth --n 18 --out "$TMP/scenes" --seed 2024 --windows 1 --shard-size 64 --workers "${WORKERS:-2}" --no-progress
rm -rf "$DEST"
mkdir -p "$(dirname "$DEST")"
cp -r "$TMP/scenes" "$DEST"
du -sh "$DEST"
