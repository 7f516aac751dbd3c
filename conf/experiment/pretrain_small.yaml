# @package _global_
# The bundled small model (model/weights/small-synthetic.pt): `bootstap pretrain experiment=pretrain_small`.
# Time-sliced on a CPU: add trainer.stop_after=N and rerun the same command with the same hydra.run.dir.
defaults:
  - override /eval: pretrain_small
experiment:
  name: pretrain_small
  notes: 64x64, width 128, depth 4, per-layer loss, clip-length and motion curriculum
model:
  random_init: true  # from scratch, even when a bundled model exists
  image_size: [64, 64]
  width: 128
  depth: 4
  num_heads: 4
  lru_width: 256
data:
  batch_size: 8
  num_queries: 64
  clip_len: 16
  curriculum:
    - {until: 800, length: 4, motion_scale: 0.5}
    - {until: 2000, length: 8, motion_scale: 0.75}
    - {until: 3000, length: 8, motion_scale: 1.0}
optim:
  lr: 1.0e-3
  warmup_steps: 200
loss:
  per_layer: true
trainer:
  steps: 3000
  checkpoint_every: 100
  keep_last: 3
logging:
  log_every: 10
