# The official Kubric-only TAPNext-B export; download it yourself (no network at run time) and name it:
#   bootstap train model=tapnext_b model.checkpoint=/data/tapnext_ckpt.npz
defaults:
  - model_schema
  - _self_
checkpoint: ???
use_checkpointing: true
