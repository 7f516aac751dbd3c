defaults:
  - data_schema
  - _self_
real: []          # empty: the built-in "target domain" generator stands in for real video
synthetic: generator
real_ratio: 0.5
batch_size: 2
num_queries: 32
clip_len: 8
