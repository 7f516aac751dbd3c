# @package hydra.launcher
# `bootstap train hydra/launcher=slurm -m ...` (needs hydra-submitit-launcher installed).
# One task per GPU; every rank shares hydra.run.dir / sweep dir, so rank 0 writes and all resume together.
defaults:
  - submitit_slurm
timeout_min: 240
nodes: 1
tasks_per_node: 8
gpus_per_node: 8
cpus_per_task: 8
mem_gb: 400
