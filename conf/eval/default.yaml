defaults:
  - eval_schema
  - _self_
every: 0
labeled: generator
num_videos: 4
clip_len: 24  # frames per evaluation clip, whatever data.clip_len is (comparable across runs)
# The bundled model (ego-long.pt) was made for a camera moving through a static scene: the main job scores it
# on the generator's camera-only clips (no independently moving sprites), with Lucas-Kanade beside it.
generator: {num_layers: 0, camera_tilt: 0.08, motion_blur: true, blur_samples: 3}
baselines: [static, lk]
