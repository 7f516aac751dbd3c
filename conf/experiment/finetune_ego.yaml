# @package _global_
# BootsTAP finetune of the ego-motion model (camera moving through a mostly static scene) on your
# unlabeled footage: folders of video, MCAP logs, tar shards.
#   bootstap train experiment=finetune_ego model.checkpoint=model/weights/ego-small.pt \
#     'data.real=[/data/wrist_videos,/logs/run.mcap]' 'data.held_out=[/data/held_out.mp4]'
# The synthetic stream is the pretraining domain (camera-only generator clips), so the model keeps
# what it learned there; evaluation runs on its validation split at eval.clip_len frames.
defaults:
  - override /eval: finetune_ego
experiment:
  name: finetune_ego
data:
  batch_size: 4
  num_queries: 32
  clip_len: 16
  syn_clip_len: 16
  max_side: 256
  generator: {num_layers: 0, camera_tilt: 0.08, motion_blur: true, blur_samples: 3}
optim:
  lr: 1.0e-4
  warmup_steps: 10
ema:
  momentum: 0.99
  final_momentum: 0.99
trainer:
  steps: 100
  checkpoint_every: 50
logging:
  log_every: 5
