# bootstap train: BootsTAP finetuning. Compose groups with e.g. `data=real_videos model.checkpoint=...`.
defaults:
  - train_groups  # the shared groups: conf/train_groups.yaml
  - eval: default  # a group option (conf/eval/default.yaml): eval=none on the command line wins
  - _self_
  - experiment: default  # last, so `experiment=...` presets override this file
  - override hydra/help: train  # `--help`: conf/hydra/help/train.yaml

mode: finetune

hydra:
  run:
    dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
