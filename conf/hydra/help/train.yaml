# `bootstap train --help` (selected in conf/train.yaml). The resolvers are in bootstap/cli/help_text.py.
app_name: bootstap train
header: |
  bootstap train: BootsTAP finetuning of a TAPNext point tracker on unlabeled video. An EMA teacher
  tracks points on clean clips; the student learns those tracks on warped, JPEG-corrupted views, mixed
  with synthetic clips that have exact labels. Writes checkpoints, metrics.jsonl and the exported teacher
  to the run folder (hydra.run.dir, default outputs/train/<time>/); the same folder again resumes.
footer: |
  Examples:
    bootstap train trainer.steps=5
    bootstap train data=real_videos 'data.real=[/data/my_videos]' model.checkpoint=/data/tapnext_ckpt.npz trainer.steps=1500 hydra.run.dir=runs/my_domain

  Overrides: key=value changes a key, group=option picks a file of a group; a misspelt key fails before any
  work. --cfg job prints the composed config, -m runs a sweep (optim.lr=1e-4,3e-4), --hydra-help for Hydra.
template: |
  ${hydra.help.header}
  == Config groups ==
  ${bootstap_groups:}

  == Keys people change most (value now) ==
  ${bootstap_key:trainer.steps,'optimizer steps of the run'}
  ${bootstap_key:optim.lr,'peak learning rate'}
  ${bootstap_key:optim.warmup_steps,'linear warm-up (shortened to fit short runs unless set here)'}
  ${bootstap_key:model.checkpoint,'initial model: .pt / official .npz; null = bundled small model'}
  ${bootstap_key:data.real,'videos, folders, shard globs (*.tar), .mcap files, ROS bags; [] = built-in stand-in'}
  ${bootstap_key:data.clip_len,'frames per real clip'}
  ${bootstap_key:data.batch_size,'clips per step, all ranks together (real + synthetic)'}
  ${bootstap_key:data.num_queries,'query points per clip'}
  ${bootstap_key:eval.every,'steps between evaluations (0 = at the end only)'}
  ${bootstap_key:trainer.threads,'torch intra-op threads; 0 = one per free core (start-up log says how many)'}

  ${hydra.help.footer}
