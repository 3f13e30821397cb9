#!/usr/bin/env bash
# Reproduce the shipped default model (docs/MODEL_CARD.md) on a CPU machine:
#   SUMO corpus -> labels -> stage 1 -> LM pretraining -> stage 2 -> evaluation -> copy into the package.
# Usage: scripts/train_default.sh [WORK_DIR]   (default: runs/default_model). Every step resumes if rerun.
set -euo pipefail
W="${1:-runs/default_model}"
N_SCENES="${N_SCENES:-448}"
mkdir -p "$W"
prosim synth --n "$N_SCENES" --out "$W/sumo_cache" --seed 6 --workers 2 --no-progress
prosim label "$W/sumo_cache" --out "$W/labels" --workers 1 --seed 0 --no-progress
common=(data.cache="$W/sumo_cache" data.labels="$W/labels")
prosim train --config default_model stage=stage1 model.text=null "${common[@]}" \
    trainer.out_dir="$W/s1" trainer.max_steps=400 trainer.max_time=00:00:26:00
prosim train --config default_model stage=lm_pretrain "${common[@]}" \
    trainer.init_from="$W/s1/model.safetensors" trainer.out_dir="$W/lm" \
    trainer.max_steps="${LM_STEPS:-150}" trainer.max_time=00:00:08:00 optim.warmup_steps=10
prosim train --config default_model stage=stage2 "${common[@]}" \
    trainer.init_from="$W/lm/model.safetensors" trainer.out_dir="$W/s2" \
    trainer.max_steps="${S2_STEPS:-1200}" trainer.max_time=00:00:31:00 optim.lr=5e-4 optim.warmup_steps=20
prosim eval --model "$W/s2/model.safetensors" --data "$W/sumo_cache" --held-out 48 --conditions table1 \
    --no-realism --label "held-out SUMO (48 scenes)" --out "$W/eval_sumo"
WOMD="${WOMD_DIR:-../shared/data/womd}"
prosim eval --model "$W/s2/model.safetensors" --conditions table1 --no-realism \
    --data "$WOMD/motion_data_one_scenario.tfrecord" "$WOMD/womd_scenario_input.tfrecord" \
    "$WOMD/motion_data_one_example.tfrecord" --label "WOMD (zero-shot, 3 scenes)" --out "$W/eval_womd" || true
if [ "${SHIP:-0}" = 1 ]; then   # ship it: the checkpoint prosim demo / simulate use by default
    mkdir -p src/prosim/assets/models/default
    cp "$W/s2/model.safetensors" "$W/s2/model_config.json" src/prosim/assets/models/default/
fi
