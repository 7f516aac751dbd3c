# @package _global_
# Camera-motion-first curriculum for the bundled small model (docs/results.md §1.1-1.2):
#   bootstap pretrain experiment=pretrain_camera_first hydra.run.dir=runs/pretrain_camera_first
# Short probes (scripts/pretrain_probe.py) found that the network leaves the "static" answer on
# camera-only clips (no sprites) at T=2 with large motion, and stays at it otherwise; so it starts
# there and adds sprites, length and realistic motion in stages. Resumable; trainer.stop_after=N.
defaults:
  - override /eval: pretrain_camera_first
experiment:
  name: pretrain_camera_first
  notes: 64x64, width 128, depth 4, per-layer loss; camera-only T=2 -> sprites -> T=8
model:
  random_init: true
  image_size: [64, 64]
  width: 128
  depth: 4
  num_heads: 4
  lru_width: 256
data:
  batch_size: 8
  num_queries: 64
  clip_len: 8
  curriculum:
    - {until: 500, length: 2, num_layers: 0, motion_scale: 4.0}
    - {until: 1000, length: 4, num_layers: 0, motion_scale: 3.0}
    - {until: 1800, length: 4, num_layers: 2, motion_scale: 2.0}
    - {until: 2600, length: 8, num_layers: 4, motion_scale: 1.5}
optim:
  lr: 1.0e-3
  warmup_steps: 100
loss:
  per_layer: true
trainer:
  steps: 2600
  checkpoint_every: 100
  keep_last: 3
logging:
  log_every: 10
