# @package _global_
# Ego-motion pretraining of the small model: camera motion only (no independently moving objects).
#   bootstap pretrain experiment=pretrain_ego hydra.run.dir=runs/pretrain_ego
# Camera paths: pan, roll, zoom, a smooth perspective tilt and motion blur, on the built-in generator's
# textures; the clip length grows 2 -> 4 -> 8 -> 16 -> 24 while the motion falls to its natural size.
# Real photographs as textures (what the bundled ego-small.pt was trained on), from your own videos:
#   bootstap pretrain experiment=pretrain_ego data.synthetic=realtex "data.texture_videos=[/data/videos]"
# Score it on a labeled set while it trains (a TAP-Vid pickle, e.g. from scripts/make_real_texture_set.py
# --layers 0 0 on videos the training never sees): eval.labeled=/data/camera_only.pkl
# Resumable: the same hydra.run.dir continues; trainer.stop_after=N for time slices.
defaults:
  - override /eval: pretrain_ego
experiment:
  name: pretrain_ego
  notes: 64x64, width 128, depth 4, per-layer loss; camera-only clips, T 2 -> 24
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
  clip_len: 24
  generator: {num_layers: 0, camera_tilt: 0.08, motion_blur: true, blur_samples: 3}
  curriculum:
    - {until: 300, length: 2, motion_scale: 3.0}
    - {until: 700, length: 4, motion_scale: 2.0}
    - {until: 1100, length: 8, motion_scale: 1.5}
    - {until: 1350, length: 16, motion_scale: 1.0}
    - {until: 1450, length: 24, motion_scale: 1.0}
optim:
  lr: 1.0e-3
  warmup_steps: 100
  final_lr_ratio: 0.05
loss:
  per_layer: true
trainer:
  steps: 1450
  checkpoint_every: 100
  keep_last: 2
logging:
  log_every: 10
