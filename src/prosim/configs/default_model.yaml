# The shipped default model (docs/MODEL_CARD.md): small enough for a laptop CPU, trained on SUMO + real
# WOMD scenes on 2 CPU cores. scripts/train_default.sh runs its stages with the stage overrides below.
base: base.yaml
stage: stage2
model: {hidden_dim: 64, encoder_layers: 2, generator_layers: 1, policy_layers: 2, heads: 4, knn: 16,
        pe_dim: 32, pe_frequencies: 6, head: gaussian, plan_noise: smooth, temperature: 0.5,
        motion_prior: const_velocity, prior_velocity_steps: 2, replan_prompts: true, plan_horizon: 80,
        text: {lora_r: 16, lora_alpha: 16.0, max_agents: 128, max_text_tokens: 96, lm_layers: 4}}
loss: {offroad_stride: 5}
data:
  holdout: 0
  batch_size: 8
  num_workers: 1
  text_sentences: 2
  batch: {max_agents: 16, max_segments: 256, max_actions: 16}
optim: {lr: 1.0e-3, warmup_steps: 150}
trainer:
  accelerator: cpu
  num_threads: 1
  rollout: teacher_forced
  max_steps: 3500
  log_every_n_steps: 10
  checkpoint_every_n_steps: 50
  progress_bar: false
