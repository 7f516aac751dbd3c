defaults:
  - eval_schema
  - _self_
every: 0
labeled: null
unlabeled_clips: 0
