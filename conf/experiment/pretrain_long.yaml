# @package _global_
# Long clips: ego-robust.pt (experiment=pretrain_robust) trained on camera paths of 96 and 192 frames,
# back-propagated in windows of 24 frames that carry the recurrent state (trainer.tbptt_window: truncated BPTT,
# the memory of a 24-frame clip), so the network learns to hold tracks far past the length it was trained on
# (issue "Tracks that hold over minutes of real footage"). 24-frame stages in between keep the short clips.
# The camera nuisances of pretrain_robust stay on.
#   bootstap pretrain experiment=pretrain_long data.synthetic=realtex "data.texture_videos=[/data/videos]" \
#     hydra.run.dir=runs/long
# Resumable: the same hydra.run.dir continues; trainer.stop_after=N for time slices.
defaults:
  - pretrain_robust
  - _self_
experiment:
  name: pretrain_long
  notes: ego-robust + camera paths of 96-192 frames, TBPTT windows of 24
model:
  checkpoint: bundled:ego-robust
data:
  batch_size: 2
  curriculum:
    - {until: 40, length: 96, motion_scale: 0.5}
    - {until: 60, length: 24, motion_scale: 1.0}
    - {until: 110, length: 96, motion_scale: 1.0}
    - {until: 130, length: 24, motion_scale: 2.0}
    - {until: 190, length: 192, motion_scale: 0.5}
    - {until: 210, length: 24, motion_scale: 1.0}
    - {until: 300, length: 96, motion_scale: 0.5}
optim:
  lr: 1.0e-4
  warmup_steps: 10
  final_lr_ratio: 0.05
trainer:
  steps: 300
  tbptt_window: 24
  checkpoint_every: 20
