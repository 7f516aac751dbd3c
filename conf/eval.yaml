# bootstap eval: TAP-Vid metrics (AJ, <δavg, OA) of a TAPNext on a labeled set.
# Schema: bootstap.evaluation.eval_config.EvalAppConfig (unknown keys and wrong types fail at compose time).
#   bootstap eval data.path=/data/tapvid_davis/tapvid_davis.pkl model.checkpoint=run/final.pt
#   bootstap eval data.path=generator data.num_videos=16 eval.baselines=[static,lk]
defaults:
  - eval_schema
  - _self_
  - override hydra/help: eval  # `--help`: conf/hydra/help/eval.yaml

model:
  checkpoint: null  # null: the bundled small model (a random-init one, with a warning, if absent)

data:
  path: ???  # TAP-Vid pickle / folder / glob (DAVIS, RGB-Stacking, Kinetics shards, RoboTAP), a Kubric folder, or 'generator'
  format: auto  # auto | davis | kinetics | rgb_stacking | robotap | generator | kubric
  num_videos: 8  # generator: validation clips (frames at the model's size)
  num_frames: 24  # generator / kubric: clip length
  num_points: 256  # generator / kubric: tracks per clip
  kubric_num_val: 30  # kubric: the first N sequences are the validation split

eval:
  query_mode: first  # first | strided (forward + time-reversed run per clip)
  stride: 5  # strided: queries at frames 0, 5, 10, ...
  support_grid: 0  # 0: all queries jointly; n: one query at a time with a local n×n grid (9 in the paper)
  support_global: 4  # global support grid (with support_grid > 0)
  support_extent: 24.0  # local grid extent in pixels of the evaluated frames
  use_certainty: false  # occluded unless sigmoid(logit)·certainty > 0.5 (method.md §A.8)
  resolution: 256  # frames are read at resolution²; null: source size. Metrics are always in 256² space
  baselines: []  # extra rows: static, lk
  max_videos: null
  autocast: null  # null (fp32) | bf16 | fp16
  batch_queries: null  # at most this many queries per model call
  save_predictions: true

device: auto  # auto | cpu | cuda | cuda:1
seed: 0

hydra:
  run:
    dir: outputs/eval/${now:%Y-%m-%d_%H-%M-%S}
  sweep:  # -m / --multirun
    dir: outputs/eval/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
