defaults:
  - data_schema
  - _self_
# the shared real footage: three videos for training, two held out for label-free evaluation
real: [../shared/data/videos/cat.mp4, ../shared/data/videos/pillow.mp4, ../shared/data/videos/paragliding-launch.mp4]
held_out: [../shared/data/videos/backpack.mp4, ../shared/data/videos/apple.mp4]
synthetic: generator
real_ratio: 0.5
batch_size: 4
num_queries: 32
clip_len: 16
max_side: 256
