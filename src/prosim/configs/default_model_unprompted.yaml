# The third stage of the default model (docs/MODEL_CARD.md; scripts/train_default.sh runs three rounds, then
# default_model_final_round, without which real WOMD's unconditional ADE and text alone get worse): the
# self-forced model fine-tuned with a share of the training scenes given no prompt at all
# (data.unprompted_prob: the unconditional condition, in which every agent drives from the scene alone,
# trained as such; otherwise an agent is left without any prompt only when all of its prompts are dropped,
# about 1 in 8). Same self-forced windows, losses and learning rate as the stage before. Measured in rounds
# of 1,200 steps, each from the last with a fresh cosine schedule and its own prompt draws:
# trainer.init_from=<previous round> trainer.seed=<round - 1>.
base: default_model_self_forced.yaml
data: {unprompted_prob: 0.15}
trainer: {max_steps: 1200}
