# Full WOMD on a multi-GPU machine / cluster: DDP over NCCL, bf16 mixed precision, paper model size.
# prosim train --config womd_multigpu stage=stage1 data.cache=WOMD_CACHE trainer.devices=8 trainer.num_nodes=1
base: base.yaml
data:
  batch_size: 8
  num_workers: 8
  batch: {max_agents: 128, max_segments: 1536}
trainer:
  accelerator: gpu
  devices: 8
  strategy: ddp
  process_group_backend: nccl
  precision: bf16-mixed
  max_steps: 200000
  log_every_n_steps: 100
  checkpoint_every_n_steps: 2000
