#!/usr/bin/env bash
# Reproduce the shipped default model (docs/MODEL_CARD.md) on a 2-core CPU machine:
#   SUMO corpus + real WOMD training split -> labels -> teacher-forced stage -> self-forced stage
#   -> unprompted rounds (3 x 1,200 self-forced steps with 15 % of the scenes unprompted) -> a final round
#   (1,200 steps, every scene prompted, a quarter with one prompt type) -> ST_ROUNDS single-type rounds
#   (1,200 steps each, half of the scenes with one prompt type) -> the re-plan interaction stage (5,000
#   steps: only the interaction-prompt modules train, on interaction prompts alone) -> SK_ROUNDS sketch rounds (5,000
#   steps each: only the two route-sketch encoders train, on sketches alone) -> evaluation on held-out SUMO
#   (another seed) and held-out real WOMD -> (SHIP=1) copy into the package.
# Usage: scripts/train_default.sh [WORK_DIR]   (default: runs/default_model). Every step resumes if rerun:
# synth, convert and label skip finished shards, and each train stage continues from its last.ckpt.
# About 250 minutes of wall time on 2 idle cores (synthesis 12-25, training 60 + 25 + 6 x 10 + 20 + 2 x 20, labelling)
# plus evaluation; each stage resumes from its own last.ckpt, so a 3-hour session finishes or resumes it.
# Every stage ends at its step count, never at a wall-clock limit: on a busy or slower machine it takes longer
# but trains the same model (a time limit would silently hand the next stage a model trained for fewer steps).
set -euo pipefail
W="${1:-runs/default_model}"
DATA="${PROSIM_TEST_DATA:-../shared/data}"
mkdir -p "$W"
prosim synth --n "${N_SCENES:-1500}" --out "$W/sumo_train" --seed 7 --workers 2 --no-progress
prosim synth --n 48 --out "$W/sumo_heldout" --seed 1001 --workers 2 --no-progress
"$DATA/womd_json_corpus/unpack.sh" "$W"
python scripts/womd_split.py "$W/womd_json_corpus" train > "$W/womd_train_files.txt"
python scripts/womd_split.py "$W/womd_json_corpus" heldout > "$W/womd_heldout_files.txt"
[ -f "$W/train_mix/manifest.json" ] || prosim convert "$W/sumo_train" $(cat "$W/womd_train_files.txt") \
    --out "$W/train_mix" --workers 2 --no-progress
[ -f "$W/womd_heldout/manifest.json" ] || prosim convert $(cat "$W/womd_heldout_files.txt") \
    --out "$W/womd_heldout" --workers 2 --no-progress
prosim label "$W/train_mix" --out "$W/labels" --workers 2 --seed 0 --no-progress
common=(data.cache="$W/train_mix" data.labels="$W/labels")
# rounds CONFIG COUNT NAME FIRST_SEED: COUNT rounds of CONFIG, each from the one before ($prev) with a fresh
# cosine schedule and its own prompt draws (seeds FIRST_SEED, FIRST_SEED + 1, ...), into $W/NAME1, NAME2, ...
rounds() {
    local config=$1 count=$2 name=$3 seed=$4 round
    for round in $(seq 1 "$count"); do
        prosim train --config "$config" "${common[@]}" trainer.init_from="$prev" \
            trainer.out_dir="$W/$name$round" trainer.seed="$((seed + round - 1))"
        prev="$W/$name$round/model.safetensors"
    done
}
prosim train --config default_model "${common[@]}" trainer.out_dir="$W/tf" \
    trainer.max_steps="${TF_STEPS:-3500}"
prosim train --config default_model_self_forced "${common[@]}" trainer.init_from="$W/tf/model.safetensors" \
    trainer.out_dir="$W/sf" trainer.max_steps="${SF_STEPS:-2400}"
prev="$W/sf/model.safetensors"
rounds default_model_unprompted "${UP_ROUNDS:-3}" up 0
prosim train --config default_model_final_round "${common[@]}" trainer.init_from="$prev" \
    trainer.out_dir="$W/final" trainer.seed="${UP_ROUNDS:-3}"
prev="$W/final/model.safetensors"
rounds default_model_single_types "${ST_ROUNDS:-2}" single "$((${UP_ROUNDS:-3} + 1))"  # half single-type scenes
prosim train --config default_model_replan_interactions "${common[@]}" trainer.init_from="$prev" \
    trainer.out_dir="$W/replan_interactions" trainer.seed=10
prev="$W/replan_interactions/model.safetensors"
rounds default_model_sketch_encoders "${SK_ROUNDS:-2}" sketch 11
M="$prev"
prosim eval --model "$M",const-velocity,idm --data "$W/sumo_heldout" --conditions table1 --interactions --rollouts 32 \
    --label "held-out SUMO (seed 1001, 48 scenes)" --out "$W/eval_sumo"
prosim eval --model "$M",const-velocity,idm --data "$W/womd_heldout" "$DATA/womd" "$DATA/womd_json" "$DATA/gpudrive_json" \
    --conditions table1 --interactions --rollouts 32 --label "held-out real WOMD" --out "$W/eval_womd"
if [ "${SHIP:-0}" = 1 ]; then   # ship it: the checkpoint prosim demo / simulate use by default
    mkdir -p src/prosim/assets/models/default
    cp "$M" "$(dirname "$M")/model_config.json" src/prosim/assets/models/default/
fi
