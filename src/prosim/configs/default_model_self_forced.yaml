# Closed-loop fine-tuning of the default model after its teacher-forced stage: every re-plan window
# after the first starts from the model's own (detached) closed-loop rollout and is supervised towards
# the log (trainer.rollout: self_forced), at a lower learning rate.
base: default_model.yaml
data: {batch_size: 4}
optim: {lr: 3.0e-4, warmup_steps: 10}
trainer:
  rollout: self_forced
  max_steps: 1200
