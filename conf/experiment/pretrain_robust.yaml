# @package _global_
# Robust ego-motion training: the camera conditions users' cameras have, on the clip lengths they track.
# Continues from the bundled ego-small.pt (camera motion over real textures) with camera nuisances on every
# supervised clip: motion blur, sensor noise, JPEG, colour, and changes over the clip (exposure, contrast and
# gamma drift, white-balance drift, flicker, per-frame blur and noise: augment.drift); the clip length grows
# 24 -> 48 -> 96 with the motion alternating between x1 and x2 (x0.5 and x1 at 96 frames).
#   bootstap pretrain experiment=pretrain_robust data.synthetic=realtex "data.texture_videos=[/data/videos]" \
#     hydra.run.dir=runs/robust
# Without data.texture_videos it trains on the built-in generator's textures. Resumable: the same
# hydra.run.dir continues; trainer.stop_after=N for time slices. What the bundled ego-robust.pt is: README.
defaults:
  - override /eval: pretrain_robust
experiment:
  name: pretrain_robust
  notes: ego-small + camera nuisances over the clip, T 24 -> 96
model:
  checkpoint: bundled:ego-small
  random_init: false
data:
  batch_size: 4
  num_queries: 64
  clip_len: 24
  generator: {num_layers: 0, camera_tilt: 0.08, motion_blur: true, blur_samples: 3}
  curriculum:
    - {until: 125, length: 24, motion_scale: 1.0}
    - {until: 250, length: 24, motion_scale: 2.0}
    - {until: 280, length: 48, motion_scale: 1.0}
    - {until: 300, length: 48, motion_scale: 2.0}
    - {until: 320, length: 96, motion_scale: 0.5}
    - {until: 340, length: 96, motion_scale: 1.0}
  syn_nuisance:
    blur_p: 0.25
    blur_sigma: [0.3, 1.5]
    noise_p: 0.4
    noise_std: [1.0, 12.0]
    color_p: 0.3
    brightness_p: 0.3
    brightness: [-0.15, 0.15]
    contrast: [0.6, 1.5]
    jpeg_p: 0.6
    jpeg_quality: [15, 95]
    drift:
      exposure_p: 0.6
      gain: [0.35, 2.8]
      offset: [-0.15, 0.15]
      contrast_p: 0.4
      contrast: [0.5, 1.8]
      gamma_p: 0.3
      gamma: [0.6, 1.6]
      white_balance_p: 0.3
      white_balance: [0.75, 1.33]
      flicker_p: 0.15
      flicker_amp: [0.02, 0.15]
      blur_p: 0.15
      blur_sigma: [0.0, 1.5]
      noise_p: 0.15
      noise_std: [0.0, 12.0]
      knots: [2, 5]
optim:
  lr: 3.0e-4
  warmup_steps: 30
  final_lr_ratio: 0.05
loss:
  per_layer: true
trainer:
  steps: 340
  checkpoint_every: 25
  keep_last: 2
logging:
  log_every: 10
