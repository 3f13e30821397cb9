# Stage 2: every prompt type, 50 % of each agent's prompts masked at random; lr 1e-4.
base: base.yaml
stage: stage2
model:
  text: {lora_r: 16, max_agents: 64}
data:
  prompt_mask_ratio: 0.5
optim:
  lr: 1.0e-4
  warmup_steps: 500
