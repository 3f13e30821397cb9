# The paper-sized model (D = 128, 6 encoder layers, K = 32) with this project's motion prior, re-plan
# prompt encoding, plan horizon and Gaussian plan head, on one GPU (scripts/train_gpu.sh).
base: base.yaml
stage: stage2
model: {hidden_dim: 128, encoder_layers: 6, generator_layers: 2, policy_layers: 2, heads: 8, knn: 32,
        head: gaussian, plan_noise: smooth, prior_velocity_steps: 2, temperature: 1.0,
        motion_prior: const_velocity, replan_prompts: true, plan_horizon: 80,
        text: {lora_r: 16, lora_alpha: 16.0, max_agents: 128, max_text_tokens: 128, lm_layers: 8}}
data:
  batch_size: 16
  num_workers: 8
  text_sentences: 4
  batch: {max_agents: 64, max_segments: 1024, max_actions: 16}
optim: {lr: 1.0e-3, warmup_steps: 200}
trainer:
  accelerator: gpu
  precision: bf16-mixed
  rollout: teacher_forced
  max_steps: 4000
  log_every_n_steps: 20
  checkpoint_every_n_steps: 250
