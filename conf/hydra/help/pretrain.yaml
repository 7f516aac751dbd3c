# `bootstap pretrain --help` (selected in conf/pretrain.yaml). The resolvers are in bootstap/cli/help_text.py.
app_name: bootstap pretrain
header: |
  bootstap pretrain: supervised TAPNext training on clips with exact tracks: the built-in generator
  (default), real frames under known motions (data.synthetic=realtex), Kubric or a TAP-Vid pickle. Same
  trainer, checkpoints and exports as bootstap train; the EMA teacher is what gets exported.
footer: |
  Examples:
    bootstap pretrain experiment=debug
    bootstap pretrain experiment=pretrain_small trainer.stop_after=200 hydra.run.dir=runs/pretrain_small

  Overrides: key=value changes a key, group=option picks a file of a group; a misspelt key fails before any
  work. --cfg job prints the composed config, -m runs a sweep (optim.lr=1e-4,3e-4), --hydra-help for Hydra.
template: |
  ${hydra.help.header}
  == Config groups ==
  ${bootstap_groups:}

  == Keys people change most (value now) ==
  ${bootstap_key:trainer.steps,'optimizer steps of the run'}
  ${bootstap_key:trainer.stop_after,'save and exit after N steps (rerun the same hydra.run.dir to go on)'}
  ${bootstap_key:optim.lr,'peak learning rate'}
  ${bootstap_key:optim.warmup_steps,'linear warm-up (shortened to fit short runs unless set here)'}
  ${bootstap_key:data.synthetic,'generator | realtex | kubric:<root> | tapvid:<pickle>'}
  ${bootstap_key:data.clip_len,'frames per clip'}
  ${bootstap_key:data.batch_size,'clips per step, all ranks together'}
  ${bootstap_key:model.random_init,'start from a new model of the size in model.*'}
  ${bootstap_key:eval.every,'steps between evaluations on the generator validation clips'}
  ${bootstap_key:trainer.threads,'torch intra-op threads; 0 = one per free core (start-up log says how many)'}

  ${hydra.help.footer}
