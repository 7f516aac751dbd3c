# evaluation of `experiment=pretrain_camera_first` (its preset selects this group option, so a group chosen on
# the command line, e.g. eval=none, wins over it)
defaults:
  - eval_schema
  - _self_
every: 500
labeled: generator
num_videos: 8
num_queries: 64
best_metric: eval/labeled/average_jaccard
