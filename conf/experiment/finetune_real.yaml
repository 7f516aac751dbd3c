# @package _global_
# BootsTAP finetune of the small model on your own footage (the issue 7 adaptation evidence used five
# real videos, see scripts/adaptation_experiment.py):
#   bootstap train experiment=finetune_real model.checkpoint=model/weights/small-synthetic.pt \
#     'data.real=[/data/videos/cat.mp4,/data/videos/pillow.mp4]' 'data.held_out=[/data/videos/apple.mp4]'
# data.real is required (the data=real_videos preset has no default paths); data.held_out videos stay out of
# training, for the label-free metrics and the real-texture labeled set (scripts/make_real_texture_set.py).
experiment:
  name: finetune_real
defaults:
  - override /eval: finetune_real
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
logging:
  log_every: 5
  panel_every: 50
