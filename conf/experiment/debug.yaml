# @package _global_
# a 2-step CPU smoke run on a tiny random model
experiment:
  name: debug
model:
  random_init: true
  image_size: [32, 32]
  width: 32
  depth: 1
  num_heads: 2
  lru_width: 32
data:
  batch_size: 2
  num_queries: 8
  clip_len: 4
optim:
  warmup_steps: 0
trainer:
  steps: 2
  checkpoint_every: 1
logging:
  tensorboard: false
