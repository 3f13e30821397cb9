# The shipped default model (docs/MODEL_CARD.md): small enough for a laptop CPU, trained on a SUMO
# corpus on 2 CPU cores. scripts/train_default.sh runs its three stages with stage overrides.
base: base.yaml
model: {hidden_dim: 64, encoder_layers: 2, generator_layers: 1, policy_layers: 1, heads: 4, knn: 16, temperature: 0.0,
        pe_dim: 32, pe_frequencies: 6, text: {lora_r: 16, lora_alpha: 16.0, max_agents: 128, max_text_tokens: 48, lm_layers: 4}}
loss: {offroad_stride: 5}
data:
  holdout: 48
  batch_size: 4
  num_workers: 0
  text_sentences: 2
  batch: {max_agents: 16, max_segments: 256, max_actions: 16}
optim: {lr: 1.0e-3, warmup_steps: 50}
trainer:
  accelerator: cpu
  num_threads: 1
  max_steps: 1000
  log_every_n_steps: 5
  checkpoint_every_n_steps: 25
  progress_bar: false
