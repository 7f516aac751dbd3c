defaults:
  - eval_schema
  - _self_
every: 0
labeled: generator
num_videos: 4
