# The shipped recipe's last rounds (docs/MODEL_CARD.md), after default_model_final_round: self-forced rounds of
# 1,200 steps in which every scene keeps its prompts and half of the scenes keep only one prompt type
# (data.single_type_prob: 0.5; the final round keeps a quarter), so each per-type evaluation condition, text
# alone and interaction alone included, is trained twice as often.
base: default_model_final_round.yaml
data: {single_type_prob: 0.5}
