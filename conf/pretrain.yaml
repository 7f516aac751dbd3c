# bootstap pretrain: supervised TAPNext training on the built-in generator (or Kubric / TAP-Vid).
defaults:
  - train_groups  # the shared groups: conf/train_groups.yaml
  - eval: pretrain  # a group option (conf/eval/pretrain.yaml): eval=none on the command line wins
  - _self_
  - experiment: default  # last, so `experiment=...` presets override this file
  - override hydra/help: pretrain  # `--help`: conf/hydra/help/pretrain.yaml

mode: pretrain
data:
  real_ratio: 0.0
  batch_size: 8
  num_queries: 32
  clip_len: 8
optim:
  lr: 1.0e-3
  warmup_steps: 200
trainer:
  steps: 2000
  checkpoint_every: 100
hydra:
  run:
    dir: outputs/pretrain/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/pretrain/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
