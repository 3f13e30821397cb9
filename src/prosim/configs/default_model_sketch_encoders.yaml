# The shipped recipe's sketch rounds (docs/MODEL_CARD.md; scripts/train_default.sh runs two after the re-plan
# interaction stage, each from the one before with a fresh schedule): only the two route-sketch encoders
# train (the Generator's, read once at the current step, and the Policy's re-plan one, read at every re-plan
# in the agent's then-current frame), self-forced, on scenes prompted with their route sketches alone (each
# kept with probability 0.5, as the evaluation's sketch condition keeps half of them). Everything else is
# frozen, so a rollout without a sketch is bit-identical to the model it starts from. 5,000 steps at 1e-3 per
# round (the same stage at 1,200 steps and 5e-4 moved held-out SUMO's sketch % Gain by 0.1 point; one round
# of 5,000 steps took validation SUMO's from 34.8 to 37.5 %, two to 38.4 %).
base: default_model_replan_interactions.yaml
data: {prompt_types: [sketch]}
optim: {lr: 1.0e-3, warmup_steps: 50, train_only: [generator.prompts.sketch., policy.replan_prompts.sketch.]}
trainer: {max_steps: 5000}
