#!/usr/bin/env bash
# Check prosim's WOSAC submissions and realism metric against Waymo's own waymo-open-dataset package.
#
# 1. builds (once) a virtual environment OUTSIDE the repo with waymo-open-dataset-tf-2-12-0 from PyPI
#    (it pins TensorFlow 2.13; ~2.8 GB; its pins need Python 3.8-3.11);
# 2. `prosim submit`s constant velocity and log replay (32 rollouts) for scenario 637f20cafde22ff8 and runs
#    Waymo's submission validation (submission_specs.validate_scenario_rollouts + the required header
#    fields) on the shard directory and the packed .tar.gz;
# 3. scores log replay, constant velocity and Waymo's own sample submission (test_submission.binproto) with
#    the official metric (2025 config; 2024 re-weighted from the same likelihoods) and with
#    `prosim eval`, and prints them side by side;
# 4. reads a `prosim export --format womd` of a rollout back with Waymo's reader (scenario_pb2 + tf.data).
# The official metric is slow on CPU (minutes per submission): its results are kept in $OUT/official.jsonl
# and reused when the script is run again with the same OUT (delete the file to recompute).
#
# Heavy, not part of .ci/run. Settings (environment):
#   WAYMO_VENV     the venv to build/use              (default /work/venv_waymo)
#   WAYMO_PYTHON   interpreter for it (3.8-3.11)      (default: python3.11 from pyenv or PATH)
#   PROSIM_PYTHON  python with prosim importable      (default python)
#   PROSIM_TEST_DATA  shared data root               (default ../shared/data)
#   OUT            where the submissions are written  (default: a fresh temp dir)
set -euo pipefail
cd "$(dirname "$0")/.."
WAYMO_VENV=${WAYMO_VENV:-/work/venv_waymo}
PROSIM_PYTHON=${PROSIM_PYTHON:-python}
DATA=${PROSIM_TEST_DATA:-../shared/data}/womd
OUT=${OUT:-$(mktemp -d -t prosim_wosac.XXXXXX)}
SCEN="$DATA/motion_data_one_scenario.tfrecord"
SAMPLE="$DATA/sim_agents_test_submission.binproto"
WOD_PKG="waymo-open-dataset-tf-2-12-0==1.6.7"

case "$(realpath -m "$WAYMO_VENV")/" in
  "$(realpath .)"/*) echo "WAYMO_VENV must be outside the repository" >&2; exit 2 ;;
esac
for f in "$SCEN" "$SAMPLE"; do [ -f "$f" ] || { echo "missing $f (set PROSIM_TEST_DATA)" >&2; exit 2; }; done

if ! "$WAYMO_VENV/bin/python" -c "import waymo_open_dataset.wdl_limited.sim_agents_metrics.metrics" 2>/dev/null; then
  if [ -z "${WAYMO_PYTHON:-}" ]; then
    for cand in "${PYENV_ROOT:-$HOME/.pyenv}"/versions/3.11*/bin/python3.11 "$(command -v python3.11 || true)"; do
      [ -x "$cand" ] && { WAYMO_PYTHON=$cand; break; }
    done
  fi
  [ -n "${WAYMO_PYTHON:-}" ] || { echo "no Python 3.11 found; set WAYMO_PYTHON (3.8-3.11)" >&2; exit 2; }
  echo "== building $WAYMO_VENV with $WAYMO_PYTHON and $WOD_PKG"
  "$WAYMO_PYTHON" -m venv "$WAYMO_VENV"
  "$WAYMO_VENV/bin/pip" install -q --upgrade pip
  "$WAYMO_VENV/bin/pip" install -q "$WOD_PKG"
fi
WPY="$WAYMO_VENV/bin/python"
echo "== waymo-open-dataset: $("$WPY" -m pip show waymo-open-dataset-tf-2-12-0 2>/dev/null | sed -n 's/^Version: //p')," \
     "tensorflow $("$WPY" -c 'import os; os.environ["TF_CPP_MIN_LOG_LEVEL"]="3"; import tensorflow as t; print(t.__version__)' 2>/dev/null)," \
     "python $("$WPY" -c 'import platform; print(platform.python_version())')"

prosim() { "$PROSIM_PYTHON" -m prosim "$@"; }
HEADER=(--account-name prosim-check@example.org --authors "prosim developers" --affiliation prosim
        --description "consistency check against the official tools" --method-link https://example.org/prosim)
echo "== prosim submit (32 rollouts) -> $OUT"
prosim submit --model const-velocity --data "$SCEN" --out "$OUT/cv" --method-name prosim-cv "${HEADER[@]}" --no-progress
prosim submit --model log-replay --data "$SCEN" --out "$OUT/log" --method-name prosim-log "${HEADER[@]}" --no-progress

echo "== official validation (submission_specs.validate_scenario_rollouts + required header fields)"
"$WPY" scripts/official_wosac.py --scenarios "$SCEN" --validate \
  "cv-dir=$OUT/cv" "cv-tar=$OUT/cv/submission.tar.gz" "log-dir=$OUT/log" 2>/dev/null | tee "$OUT/validation.jsonl"

echo "== prosim export --format womd, read back with Waymo's reader"
prosim simulate --scene "$SCEN" --model const-velocity --rollouts 2 --out "$OUT/export_r.npz" >/dev/null
prosim export "$OUT/export_r.npz" --scene "$SCEN" --format womd --rollout-index 1 --out "$OUT/export.tfrecord"
"$WPY" scripts/official_womd_export.py --exported "$OUT/export.tfrecord" --original "$SCEN" 2>/dev/null \
  | tee "$OUT/export_check.json"

if [ -s "$OUT/official.jsonl" ] && [ "$(wc -l < "$OUT/official.jsonl")" -eq 3 ]; then
  echo "== official metric: reusing $OUT/official.jsonl (delete it to recompute)"
  cat "$OUT/official.jsonl"
else
  echo "== official metric (waymo-open-dataset; slow on CPU: minutes per submission)"
  "$WPY" scripts/official_wosac.py --scenarios "$SCEN" \
    "log-replay=$OUT/log" "const-velocity=$OUT/cv" "waymo-sample=$SAMPLE" 2>/dev/null > "$OUT/official.jsonl.tmp"
  mv "$OUT/official.jsonl.tmp" "$OUT/official.jsonl"
  cat "$OUT/official.jsonl"
fi
echo "== prosim eval"
for ch in 2024 2025; do
  prosim eval --data "$SCEN" --out "$OUT/eval_$ch" --challenge "$ch" --no-controllability --no-progress --json \
    --submission "$OUT/log" --submission "$OUT/cv" --submission "$SAMPLE" > "$OUT/ours_$ch.json"
  prosim eval --data "$SCEN" --out "$OUT/eval_mem_$ch" --challenge "$ch" --no-controllability --no-progress --json \
    --model log-replay --model const-velocity > "$OUT/ours_mem_$ch.json"
done

"$PROSIM_PYTHON" - "$OUT" <<'EOF'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
val = [json.loads(l) for l in (out / "validation.jsonl").read_text().splitlines() if l.strip()]
bad = [v for v in val if v.get("validation") != "accepted"]
keys = ("composite", "kinematic", "interactive", "map_based")
sub_names = {"log-replay": "submission-log", "const-velocity": "submission-cv", "waymo-sample": "submission-sim_agents_test_submission"}
worst = 0.0
for ch in ("2024", "2025"):
    theirs = {d["name"]: d[ch] for d in map(json.loads, (out / "official.jsonl").read_text().splitlines())}
    ours = json.loads((out / f"ours_{ch}.json").read_text())["models"]
    mem = json.loads((out / f"ours_mem_{ch}.json").read_text())["models"]
    print(f"\nWOSAC {ch} config, scenario 637f20cafde22ff8, 32 rollouts")
    print("| submission | metric | prosim eval --submission | prosim eval --model (in memory) | official (waymo-open-dataset) | |ours - official| |")
    print("|---|---|---:|---:|---:|---:|")
    for name, t in theirs.items():
        r = ours[sub_names[name]]["realism"]
        m = mem.get(name, {}).get("realism")
        for k in keys:
            o = r["metametric"] if k == "composite" else r["buckets"][k]
            mm = "" if m is None else f"{(m['metametric'] if k == 'composite' else m['buckets'][k]):.4f}"
            d = abs(o - t[k])
            if k == "composite":
                worst = max(worst, d)
            print(f"| {name} | {k} | {o:.4f} | {mm} | {t[k]:.4f} | {d:.4f} |")
print(f"\nvalidation: {len(val) - len(bad)} of {len(val)} accepted" + (f"; rejected: {bad}" if bad else ""))
exp = json.loads((out / "export_check.json").read_text())
print(f"WOMD export read by Waymo's reader: {exp['check']} ({exp['tracks']} tracks, {exp['steps']} steps, "
      f"{exp['sim_agents']} sim agents)")
print(f"largest composite difference ours vs official: {worst:.4f} (acceptance: <= 0.005)")
sys.exit(1 if bad or worst > 0.005 or exp["check"] != "passed" else 0)
EOF
