# Closed-loop fine-tuning of the default model after its teacher-forced stage: every re-plan window
# after the first starts from the model's own (detached) closed-loop rollout and is supervised towards
# the log (trainer.rollout: self_forced), at a lower learning rate. The text module switches to the
# cached, frozen sentence prefix here (docs/TEXT.md): every sentence of a scene can be read, so each
# training scene keeps up to 10 of its sentences (the LoRA and adaptors trained in the teacher-forced
# stage carry over; the slot projection starts fresh). Rollouts also read the text through the sentence
# grammar and, for sentences it does not cover, the free-wording reader (text.interpret: free; the training
# batches are unchanged, see docs/TEXT.md). Two modules start
# fresh here too: the stop gate (model.stop_gate, trained by loss.stop_gate: slow agents that the log keeps still hold their pose) and
# the interaction-prompt encoder (model.interaction_prompts, the fifth prompt type of issue 14). The plan
# fit weighs the 10 steps each window executes before the next re-plan 100 times more than the rest
# (loss.executed_weight): small errors there are what compounds into closed-loop drift (docs/MODEL_CARD.md).
# Rollouts re-time each unprompted agent's plan so that it does not run into the agent it yields to
# (model.collision_guard, prosim.model.guard: a rule on top of the learned plan, rollouts only; training is
# unchanged; no margin or headway beyond the boxes themselves, chosen on the validation sets: with them people
# walking abreast were held, docs/MODEL_CARD.md), and first steer each unprompted vehicle's plan back onto
# the road where it would leave it (model.road_guard, prosim.model.road_guard; the same kind of rule). In
# rollouts the stop gate also holds the unprompted agents it is unsure about (model.stop_threshold_unprompted:
# a logit above -1 instead of 0; nothing asks them to move, and a parked car released by mistake drives off
# for good). No vehicle that is not already reversing drives backwards in rollouts (model.forward_only: a
# backward step of its plan becomes standing still; the learned plans reversed 31 of 799 vehicles on a
# validation SUMO set, up to 15 m, where the logs reverse none).
base: default_model.yaml
model:
  collision_guard: true
  guard: {headway: 0, margin: 0.0}
  road_guard: true
  stop_gate: true
  stop_threshold_unprompted: -1.0
  forward_only: true
  interaction_prompts: true
  text: {fusion: cached_prefix, max_sentence_tokens: 128, max_prefix_tokens: 2048, prefix_cache_mb: 2048, interpret: free}
loss: {stop_gate: 1.0, executed_weight: 100.0}
data: {batch_size: 4, text_sentences: 10}
optim: {lr: 3.0e-4, warmup_steps: 10}
trainer:
  rollout: self_forced
  max_steps: 2400
