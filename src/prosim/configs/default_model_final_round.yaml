# The last stage of the default model (docs/MODEL_CARD.md), after the rounds of default_model_unprompted: one
# more self-forced round of 1,200 steps in which every scene keeps its prompts again and a quarter of them keep
# only one prompt type (data.single_type_prob: the conditions each prompt type is evaluated in, text alone
# included). Without it the unprompted rounds leave text alone following 2-3 points fewer sentences.
base: default_model_self_forced.yaml
data: {single_type_prob: 0.25}
trainer: {max_steps: 1200}
