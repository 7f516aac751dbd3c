# @package _global_
# BootsTAP finetune of the small model on the shared real footage (issue 7 adaptation evidence):
#   bootstap train experiment=finetune_real model.checkpoint=model/weights/small-synthetic.pt
# Three videos train, two (backpack, apple) stay held out for the label-free metrics and the
# real-texture labeled set (scripts/make_real_texture_set.py).
experiment:
  name: finetune_real
defaults:
  - override /data: real_videos
data:
  batch_size: 4
  num_queries: 32
  clip_len: 16
  syn_clip_len: 8
  max_side: 256
optim:
  lr: 2.0e-4
  warmup_steps: 10
ema:
  momentum: 0.99
  final_momentum: 0.99
trainer:
  steps: 150
  checkpoint_every: 50
eval:
  every: 50
  labeled: generator
  num_videos: 4
  unlabeled_clips: 2
  num_queries: 32
logging:
  log_every: 5
  panel_every: 50
