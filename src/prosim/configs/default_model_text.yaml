# An experimental text stage for the default model (docs/TEXT.md, "Tried"; not part of the shipped recipe:
# measured, it made the all-types condition worse), after its self-forced stage: the driving model is frozen
# (optim.train_only) and only the text module trains, on scenes prompted with text alone, so that the
# text has to carry what the other prompt types would. The fusion is the mention pool: every sentence is
# read once per agent it names by the frozen LM (cached), so a training step costs little more than a
# teacher-forced step of the frozen model.
base: default_model_self_forced.yaml
model: {text: {fusion: mention_pool}}
data: {batch_size: 8, prompt_types: [text], prompt_mask_ratio: 0.0, single_type_prob: 0.0, text_sentences: 10}
optim: {lr: 1.0e-3, warmup_steps: 50, train_only: [generator.text.]}
trainer:
  rollout: teacher_forced
  max_steps: 1500
