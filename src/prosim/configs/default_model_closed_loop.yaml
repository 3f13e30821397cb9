# Closed-loop fine-tuning of the default model (after its teacher-forced stage): BPTT through the whole
# 8 x 10-step rollout at the most likely mode, imitation + collision + offroad, lower learning rate.
base: default_model.yaml
optim: {lr: 2.0e-4, warmup_steps: 10}
trainer:
  rollout: closed_loop
  max_steps: 400
