# evaluation of `experiment=pretrain_gpu` (its preset selects this group option, so a group chosen on
# the command line, e.g. eval=none, wins over it)
defaults:
  - eval_schema
  - _self_
every: 1000
labeled: generator
num_videos: 16
num_queries: 64
baselines: [static, lk]
best_metric: eval/labeled/average_jaccard
