# @package _global_
# The small model on the full generator (sprites included) at a GPU batch; scripts/gpu_pretrain.sh
# runs it for a fixed wall-clock budget (SIGTERM saves), then exports and evaluates.
#   bootstap pretrain experiment=pretrain_gpu trainer.device=cuda hydra.run.dir=runs/pretrain_gpu
# Camera-only short clips first (the one signal this network picks up fast, docs/results.md §1.1),
# then sprites and longer clips. Resumable like every run.
defaults:
  - override /eval: pretrain_gpu
experiment:
  name: pretrain_gpu
  notes: 64x64, width 128, depth 4, per-layer loss; batch 64 x 64 queries; camera-only -> 4 sprites, T 4 -> 16
model:
  random_init: true
  image_size: [64, 64]
  width: 128
  depth: 4
  num_heads: 4
  lru_width: 256
data:
  batch_size: 64
  num_queries: 64
  clip_len: 16
  prefetch: 4
  generator: {camera_tilt: 0.08}
  curriculum:
    - {until: 600, length: 4, num_layers: 0, motion_scale: 2.0}
    - {until: 2000, length: 8, num_layers: 2, motion_scale: 1.5}
    - {until: 6000, length: 16, num_layers: 4, motion_scale: 1.0}
optim:
  lr: 1.0e-3
  warmup_steps: 200
  final_lr_ratio: 0.05
loss:
  per_layer: true
trainer:
  steps: 6000
  checkpoint_every: 250
  keep_last: 2
  precision: auto
logging:
  log_every: 50
