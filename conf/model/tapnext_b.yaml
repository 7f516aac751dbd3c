defaults:
  - model_schema
  - _self_
# the official Kubric-only TAPNext-B export; download it yourself (no network at run time)
checkpoint: tapnext_ckpt.npz
use_checkpointing: true
