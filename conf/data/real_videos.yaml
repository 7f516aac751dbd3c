# Your own footage: `bootstap train data=real_videos 'data.real=[/data/my_videos]'`
# (video files, folders of videos or images; add 'data.held_out=[...]' to keep videos out of
# training for the label-free evaluation). There is no default: the preset needs your paths.
defaults:
  - data_schema
  - _self_
real: ???
held_out: []
synthetic: generator
real_ratio: 0.5
batch_size: 4
num_queries: 32
clip_len: 16
max_side: 256
