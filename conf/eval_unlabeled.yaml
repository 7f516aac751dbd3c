# bootstap eval-unlabeled: label-free metrics (equivariance, cycle, jitter, appearance) on real video.
# Schema: bootstap.evaluation.eval_config.EvalUnlabeledAppConfig (unknown keys and wrong types fail at compose time).
#   bootstap eval-unlabeled 'data.real=[/data/videos]' model.checkpoint=run/final.pt
#   bootstap eval-unlabeled 'data.real=[/logs/run.mcap]' 'data.topics=[/camera/front/*]'
#   bootstap eval-unlabeled 'data.real=[clip.mp4]' view.kind=augment augment=strong
defaults:
  - eval_unlabeled_schema
  - augment: default  # the training augmentation (conf/augment/*.yaml); used when view.kind=augment
  - _self_
  - override hydra/help: eval_unlabeled  # `--help`: conf/hydra/help/eval_unlabeled.yaml

model:
  checkpoint: null  # null: the bundled small model (a random-init one, with a warning, if absent)

data:
  real: ???  # list: video files, image folders, tar-shard globs ('shards/real-{000..015}.tar'), .mcap files, ROS bags (.bag, .db3, bag folders)
  topics: null  # MCAP camera topics (patterns); null: every camera topic
  clip_len: 24
  stride: 1  # every stride-th frame (ignored when fps is set)
  fps: null  # resample to this frame rate
  max_clips: 8  # in total; null: one pass over all inputs
  max_side: 256  # cap the longer side; null: source resolution
  image_fps: 30.0  # frame rate assumed for image folders

eval:
  num_queries: 256  # per clip, uniform in space; a first_frame_fraction of them at t=0
  seed: 0  # queries, views, clip order: same seed, same numbers
  first_frame_fraction: 0.5
  use_certainty: false
  baselines: []  # extra rows: static, lk
  autocast: null  # null (fp32) | bf16 | fp16
  batch_queries: null

view:
  kind: drift  # drift: similarity warp drifting over the clip + JPEG; augment: the `augment` section
  out_size: null  # [H, W] of the view; null: the clip's size (augment.out_size is not used)
  max_rotation_deg: 10.0  # drift only
  scale_range: [0.85, 1.15]
  max_shift_frac: 0.08
  jpeg_quality: [40, 90]  # null: no JPEG

device: auto

hydra:
  run:
    dir: outputs/eval_unlabeled/${now:%Y-%m-%d_%H-%M-%S}
  sweep:  # -m / --multirun
    dir: outputs/eval_unlabeled/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
