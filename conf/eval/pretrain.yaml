# evaluation of `bootstap pretrain` (the primary config selects this group option, so eval=none wins)
defaults:
  - eval_schema
  - _self_
every: 250
labeled: generator
best_metric: eval/labeled/average_jaccard
