# Sweeps on a SLURM cluster, one job per sweep point:
#   python -m fusionvo.train -m hydra/launcher=slurm experiment=fusion_study \
#       hydra.launcher.partition=gpu trainer=gpu
# Multi-GPU / multi-node jobs: set tasks_per_node = gpus_per_node = trainer.devices and
# nodes = trainer.num_nodes with trainer=ddp; Lightning's SLURMEnvironment picks up the ranks.
# Every other key of the submitit plugin (qos, account, constraint, setup, ...) can be overridden.
defaults:
  - submitit_slurm

partition: null
timeout_min: 1440      # the paper's 40 KITTI epochs fit in a day on one modern GPU
nodes: 1
gpus_per_node: 1
tasks_per_node: 1      # one Lightning process per GPU
cpus_per_task: 8       # data-loader workers
mem_gb: 32
array_parallelism: 16
signal_delay_s: 120    # SIGUSR1 before the time limit; Lightning saves and requeues
max_num_timeout: 0
