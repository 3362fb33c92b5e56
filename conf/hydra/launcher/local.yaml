# Sweep jobs as local submitit processes (same interface as the SLURM launcher; handy to test a
# cluster sweep on a workstation):  python -m fusionvo.train -m hydra/launcher=local fusion=rgb,mlf
# The default launcher (Hydra's `basic`: jobs one after another in this process) needs no config:
# hydra/launcher=basic.
defaults:
  - submitit_local

timeout_min: 240
nodes: 1
tasks_per_node: 1
cpus_per_task: null
gpus_per_node: null
mem_gb: null
