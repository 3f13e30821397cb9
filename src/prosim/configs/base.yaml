# Base training config (paper Section 6.1 / Appendix A.3). Every experiment overrides a few keys.
stage: stage1
model:
  hidden_dim: 128
  encoder_layers: 6
  generator_layers: 2
  policy_layers: 2
  heads: 8
  knn: 32
  replan_every: 10      # 8 re-plans of 10 steps
  future_steps: 80
data:
  cache: ""             # native cache directory (prosim convert / prosim synth)
  labels: null          # prosim label output directory
  prompts: labels
  holdout: 0
  batch_size: 4
  num_workers: 2
  prompt_mask_ratio: 0.5
  text_prob: 1.0
  text_sentences: 0
  batch:
    max_agents: 64
    max_segments: 1024
    max_actions: 16
loss:
  collision: 50.0
  offroad: 5.0
  huber_delta: 1.0
  collision_cutoff: 1.0
optim:
  lr: 1.0e-3
  warmup_steps: 2500
  weight_decay: 0.01
  grad_clip: 1.0
trainer:
  max_steps: 100000
  accelerator: auto
  devices: 1
  precision: 32-true
  log_every_n_steps: 50
  checkpoint_every_n_steps: 1000
  seed: 0
  out_dir: runs/prosim
