defaults:
  - experiment_schema
  - _self_
name: default
