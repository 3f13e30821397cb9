# An experimental third stage of the default model (measured in docs/MODEL_CARD.md, not shipped: it fails
# the editor's goal test, tests/server/test_browser.py): the self-forced model fine-tuned with the
# traffic-signal input (model.signal_input: the Policy reads each lane's light at every re-plan, so a car
# queued at a red light knows when it turns green; the embeddings start at zero) and with a quarter of the
# training scenes keeping one prompt type only (data.single_type_prob: the conditions the per-type
# evaluation rows prompt a model in). Same self-forced windows, losses and learning rate as the stage before.
# The stop gate holds an agent from a logit of -2 (probability 0.12; model.stop_threshold): a release is
# final for the rest of the 8 s rollout, a hold is decided again after 1 s.
base: default_model_self_forced.yaml
model: {signal_input: true, stop_threshold: -2.0}
data: {single_type_prob: 0.25}
trainer: {max_steps: 1200}
