# Stage 1: unconditional closed-loop training.
base: base.yaml
stage: stage1
