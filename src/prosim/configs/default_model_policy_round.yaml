# A Policy round on top of the shipped recipe's sketch rounds (tried, not shipped: docs/MODEL_CARD.md, "Rare
# action tags"): the Policy (its attention layers and head) and the two action-tag encoders train, self-forced,
# 5,000 steps on scenes with every prompt type but text (each prompt kept with probability 0.5; half of the
# scenes keep one type, 15 % none, so that goals, sketches and the unconditional rollout are trained alongside:
# the same round on action-only scenes forgot goals and sketches), with the window fit of agents prompted with
# a lane change or Stopping weighted up. The Encoder, the Generator's queries, the goal, sketch and interaction
# encoders, the stop gate and the text module stay frozen. At 3e-4 (this file) and at 1e-4 it improved the
# unconditional and all-types ADE on both held-out sets but not the rare tags, cost text % Gain on one set
# each, and let 2-4 of WOMD's 523 parked cars roll off unprompted (0.6-8.8 m).
base: default_model_sketch_encoders.yaml
data: {prompt_types: [goal, sketch, action, interaction], single_type_prob: 0.5, unprompted_prob: 0.15}
loss: {action_tag_weights: {LeftLaneChange: 8.0, RightLaneChange: 8.0, Stopping: 4.0}}
optim:
  lr: 3.0e-4
  warmup_steps: 50
  train_only: [generator.prompts.action., policy.replan_prompts.action., policy.layers., policy.head.]
trainer: {max_steps: 5000}
