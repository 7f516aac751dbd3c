# evaluation of `experiment=pretrain_robust` (its preset selects this group option, so a group chosen on
# the command line, e.g. eval=none, wins over it)
defaults:
  - eval_schema
  - _self_
every: 100
labeled: generator
num_videos: 8
num_queries: 64
baselines: [static]
best_metric: eval/labeled/average_jaccard
