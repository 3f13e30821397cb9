# An action round on top of the shipped recipe's sketch rounds (tried, not shipped; docs/MODEL_CARD.md,
# "Rare action tags"): only the two action-tag encoders train (the Generator's, read once at the current
# step, and the Policy's re-plan one), self-forced, on scenes prompted with their action tags alone (each kept
# with probability 0.5), with the window fit of the agents prompted with a rare tag weighted up
# (loss.action_tag_weights: lane changes are 1 % of the labelled tags, Stopping 3 %). Everything else is
# frozen, so a rollout without action tags is bit-identical to the model it starts from. Measured on
# validation SUMO: neither this round nor the same one unweighted moves the lane-change or Stopping pass rates
# beyond noise; the frozen Policy is what limits them (training it too on action-only scenes lifts them and
# forgets goals and sketches).
base: default_model_sketch_encoders.yaml
data: {prompt_types: [action]}
loss: {action_tag_weights: {LeftLaneChange: 8.0, RightLaneChange: 8.0, Stopping: 4.0}}
optim: {lr: 1.0e-3, warmup_steps: 50, train_only: [generator.prompts.action., policy.replan_prompts.action.]}
trainer: {max_steps: 5000}
