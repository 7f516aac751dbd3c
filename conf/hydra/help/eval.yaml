# `bootstap eval --help` (selected in conf/eval.yaml). The resolvers are in bootstap/cli/help_text.py.
app_name: bootstap eval
header: |
  bootstap eval: TAP-Vid metrics of a TAPNext on a labeled set (a TAP-Vid pickle, a Kubric folder or the
  built-in generator): AJ, δavg and OA in 256×256 space, optionally next to the static and Lucas-Kanade
  baselines. Writes metrics.json and predictions.npz to outputs/eval/<time>/ and prints the table.
footer: |
  Examples:
    bootstap eval data.path=generator data.num_videos=16 'eval.baselines=[static,lk]'
    bootstap eval data.path=/data/tapvid_davis/tapvid_davis.pkl model.checkpoint=runs/my_domain/export/teacher.pt

  Overrides: key=value; a misspelt key fails before any work. --cfg job prints the composed config,
  --hydra-help for Hydra.
template: |
  ${hydra.help.header}
  == Config groups ==
  ${bootstap_groups:}

  == Keys people change most (value now) ==
  ${bootstap_key:data.path,'TAP-Vid pickle / folder / glob, a Kubric folder, or generator'}
  ${bootstap_key:model.checkpoint,'the model: .pt / official .npz; null = bundled small model'}
  ${bootstap_key:eval.query_mode,'first | strided'}
  ${bootstap_key:eval.baselines,'extra rows on the same clips: static, lk'}
  ${bootstap_key:eval.checkpoints,'several models in one table (instead of model.checkpoint)'}
  ${bootstap_key:eval.refine,'none | zncc | zncc+lk: refine the tracks at full resolution'}
  ${bootstap_key:data.num_videos,'generator: validation clips'}
  ${bootstap_key:data.num_frames,'generator / kubric: frames per clip'}
  ${bootstap_key:eval.support_grid,'0 = all queries jointly; n = one at a time with an n×n support grid'}
  ${bootstap_key:device,'auto | cpu | cuda'}

  ${hydra.help.footer}
