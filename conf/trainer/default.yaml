defaults:
  - trainer_schema
  - _self_
steps: 20
checkpoint_every: 10
keep_last: 2
