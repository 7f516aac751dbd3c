defaults:
  - logging_schema
  - _self_
log_every: 1
tensorboard: true
panel_every: 0
