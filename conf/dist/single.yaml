defaults:
  - dist_schema
  - _self_
backend: auto
