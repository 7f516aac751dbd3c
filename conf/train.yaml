# bootstap train: BootsTAP finetuning. Compose groups with e.g. `data=real_videos model.checkpoint=...`.
defaults:
  - train_schema
  - model: small
  - data: default
  - augment: default
  - optim: adamw
  - ema: default
  - loss: default
  - pseudo_label: default
  - dist: single
  - logging: default
  - trainer: default
  - eval: default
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
