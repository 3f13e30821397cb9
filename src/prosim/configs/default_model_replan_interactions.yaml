# The shipped recipe's last stage (docs/MODEL_CARD.md; scripts/train_default.sh, after the single-type rounds):
# the interaction prompts are also re-encoded at every re-plan, from both agents' then-current poses and the
# time left of each interval (model.replan_interactions: a follower, an overtaker or a yielder needs where the
# other agent is now, not only where it was at the current step; the term starts at zero). Only it and the
# interaction-prompt encoder train (optim.train_only), self-forced, on scenes prompted with their interaction
# tags alone (each kept with probability 0.5, as the evaluation's interaction condition keeps half of them).
# Everything else is frozen, so a rollout without interaction prompts (from the prompts or read from the
# text) is bit-identical to the model it starts from. 5,000 steps: on the validation SUMO set 1,200 gave +1.7
# points of interaction pass, 3,000 +4.4, 5,000 +5.7; trained on all prompt types mixed
# (data.single_type_prob 0.5), the same modules followed interactions less often than before (MODEL_CARD.md).
base: default_model_self_forced.yaml
model: {replan_interactions: true}
data: {prompt_types: [interaction]}
optim: {lr: 1.0e-3, warmup_steps: 50, train_only: [generator.interactions., policy.replan_interactions.]}
trainer: {max_steps: 5000}
