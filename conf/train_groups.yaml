# The config groups `bootstap train` and `bootstap pretrain` share, with their defaults (`eval` is each
# primary config's own choice). Each primary
# config (train.yaml, pretrain.yaml) includes this list, then its own keys, then `experiment`.
defaults:
  - train_schema
  - model: small
  - data: default
  - augment: default
  - optim: adamw
  - ema: default
  - loss: default
  - pseudo_label: default
  - dist: single
  - logging: default
  - trainer: default
