# Student view (method.md §E.4 step 4): one crop box per clip, resized to 256x256, then JPEG.
# Keys are the fields of augment.AugmentConfig (the schema); ranges are [lo, hi].
defaults:
  - augment_schema
  - _self_
enabled: true
out_size: [256, 256]  # (height, width)
antialias: true

crop_area: [0.3, 1.0]  # box area / frame area, uniform
aspect: [0.5, 2.0]  # box aspect / frame aspect, log-uniform
zoom_out: 1.0  # off
zoom_out_p: 0.5
rotation_deg: 0.0  # off
hflip_p: 0.0  # off

time_varying: false
path_drift: 0.1
path_zoom: 0.1

jpeg_p: 1.0
jpeg_quality: [15, 95]  # inclusive, one draw per clip
jpeg_per_frame: false

blur_p: 0.0
blur_sigma: [0.3, 1.5]
noise_p: 0.0
noise_std: [1.0, 8.0]
color_p: 0.0
saturation: [0.7, 1.3]
channel_gain: [0.9, 1.1]
brightness_p: 0.0
brightness: [-0.1, 0.1]
contrast: [0.75, 1.33]

device: cpu  # cpu | cuda: render warp + JPEG on the GPU just before the step (no blur/noise/colour then)
