defaults:
  - trainer_schema
  - _self_
steps: 30
checkpoint_every: 10
keep_last: 2
