# The student view of a camera with auto-exposure: the default crop + JPEG, plus blur, sensor noise, colour,
# and photometric changes over the clip (exposure, contrast and gamma drift, white-balance drift, flicker,
# per-frame blur and noise: augment.drift). The teacher still sees the clean clip, so the student learns to
# track through what the camera does to the image.
defaults:
  - augment_schema
  - _self_
enabled: true
out_size: [256, 256]
crop_area: [0.3, 1.0]
aspect: [0.5, 2.0]
jpeg_p: 1.0
jpeg_quality: [15, 95]
jpeg_per_frame: true
blur_p: 0.3
blur_sigma: [0.3, 1.5]
noise_p: 0.5
noise_std: [1.0, 10.0]
color_p: 0.3
brightness_p: 0.3
drift:
  exposure_p: 0.8
  gain: [0.4, 2.5]
  offset: [-0.12, 0.12]
  contrast_p: 0.5
  contrast: [0.55, 1.7]
  gamma_p: 0.3
  gamma: [0.65, 1.5]
  white_balance_p: 0.3
  white_balance: [0.8, 1.25]
  flicker_p: 0.1
  blur_p: 0.15
  blur_sigma: [0.0, 1.5]
  noise_p: 0.15
  noise_std: [0.0, 10.0]
  knots: [2, 4]
