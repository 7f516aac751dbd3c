defaults:
  - dist_schema
  - _self_
# launch with torchrun --nproc_per_node=N -m bootstap.cli train dist=ddp ...
backend: auto
timeout_min: 30
