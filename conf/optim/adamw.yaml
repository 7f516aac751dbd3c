defaults:
  - optim_schema
  - _self_
lr: 1.0e-4
weight_decay: 0.01
warmup_steps: 5
grad_clip: 1.0
