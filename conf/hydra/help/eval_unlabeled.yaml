# `bootstap eval-unlabeled --help` (selected in conf/eval_unlabeled.yaml). Resolvers: bootstap/cli/help_text.py.
app_name: bootstap eval-unlabeled
header: |
  bootstap eval-unlabeled: label-free metrics of a TAPNext on your own video (files, image folders, tar
  shards, MCAP logs): equivariance under a warped, JPEG-compressed view, visibility agreement, cycle error,
  jitter and appearance error. Lower errors are better; compare runs only on the same clips and eval.seed.
  Writes metrics.json to outputs/eval_unlabeled/<time>/.
footer: |
  Examples:
    bootstap eval-unlabeled 'data.real=[/data/my_videos]' 'eval.baselines=[static]'
    bootstap eval-unlabeled 'data.real=[/logs/run.mcap]' 'data.topics=[/camera/front/*]' model.checkpoint=runs/my_domain/export/teacher.pt

  Overrides: key=value changes a key, group=option picks a file of a group; a misspelt key fails before any
  work. --cfg job prints the composed config, --hydra-help for Hydra.
template: |
  ${hydra.help.header}
  == Config groups ==
  ${bootstap_groups:}

  == Keys people change most (value now) ==
  ${bootstap_key:data.real,'video files, image folders, tar-shard globs, .mcap files, ROS bags'}
  ${bootstap_key:data.topics,'MCAP camera topics (names or globs); null = every camera topic'}
  ${bootstap_key:model.checkpoint,'the model: .pt / official .npz; null = bundled small model'}
  ${bootstap_key:data.clip_len,'frames per clip'}
  ${bootstap_key:data.max_clips,'clips in total; null = one pass over everything'}
  ${bootstap_key:data.max_side,'cap on the longer image side; null = source size'}
  ${bootstap_key:eval.num_queries,'query points per clip'}
  ${bootstap_key:eval.baselines,'extra rows on the same clips: static, lk'}
  ${bootstap_key:eval.refine,'none | zncc | zncc+lk: refine the tracks at full resolution'}
  ${bootstap_key:view.kind,'drift (similarity warp + JPEG) | augment (the augment group)'}

  ${hydra.help.footer}
