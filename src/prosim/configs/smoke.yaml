# A few CPU steps on the embedded scenes: checks the whole path (tests, CI).
base: base.yaml
model: {hidden_dim: 32, encoder_layers: 1, generator_layers: 1, policy_layers: 1, heads: 4, knn: 8,
        pe_dim: 16, pe_frequencies: 4}
data:
  cache: ""             # set to prosim.synth.embedded_scenes_dir() by the tests
  prompts: on_the_fly
  batch_size: 2
  num_workers: 0
  batch: {max_agents: 12, max_segments: 128}
optim: {lr: 1.0e-3, warmup_steps: 2}
trainer:
  max_steps: 4
  accelerator: cpu
  num_threads: 1
  log_every_n_steps: 1
  checkpoint_every_n_steps: 2
  progress_bar: false
  out_dir: runs/smoke
