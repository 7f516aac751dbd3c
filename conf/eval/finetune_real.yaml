# evaluation of `experiment=finetune_real` (its preset selects this group option, so a group chosen on
# the command line, e.g. eval=none, wins over it)
defaults:
  - eval_schema
  - _self_
every: 50
labeled: generator
num_videos: 4
unlabeled_clips: 2
num_queries: 32
