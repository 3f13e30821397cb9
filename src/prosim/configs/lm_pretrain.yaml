# LM pretraining: text prompts only; a goal head on the policy tokens (MSE); only LoRA (r = 16), the
# text adaptors and the goal head train. Start from stage-1 weights (trainer.init_from).
base: base.yaml
stage: lm_pretrain
model:
  text: {lora_r: 16, max_agents: 64}
optim:
  lr: 1.0e-3
  warmup_steps: 250
trainer:
  max_steps: 5000
