# Richer student view: default crop + JPEG, plus rotation, zoom-out, flip, slow drift/zoom
# over the clip, blur, sensor noise and colour/brightness jitter.
defaults:
  - augment_schema
  - _self_
enabled: true
out_size: [256, 256]
antialias: true

crop_area: [0.3, 1.0]
aspect: [0.5, 2.0]
zoom_out: 1.25  # zoomed-out views up to 1.25x the frame, zero-padded
zoom_out_p: 0.2
rotation_deg: 10.0
hflip_p: 0.5

time_varying: true
path_drift: 0.15  # box centre moves up to 0.15 box sizes over the clip
path_zoom: 0.15  # box size changes up to x1.15 over the clip

jpeg_p: 1.0
jpeg_quality: [15, 95]
jpeg_per_frame: true

blur_p: 0.3
blur_sigma: [0.3, 1.5]
noise_p: 0.3
noise_std: [1.0, 8.0]
color_p: 0.5
saturation: [0.7, 1.3]
channel_gain: [0.9, 1.1]
brightness_p: 0.5
brightness: [-0.1, 0.1]
contrast: [0.75, 1.33]
