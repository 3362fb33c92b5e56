# Data-parallel GPU training: trainer=ddp trainer.devices=4 [trainer.num_nodes=2].
# Multi-node: on SLURM Lightning's SLURMEnvironment reads the ranks from srun (see
# hydra/launcher/slurm.yaml: tasks_per_node = devices, nodes = num_nodes); elsewhere torchrun's
# variables (MASTER_ADDR, NODE_RANK, ...) are picked up the same way.
# Batch size is per process: the effective batch is data.batch_size * devices * num_nodes.
# One checkpoint and one metrics.json (rank 0); validation/test metrics gather every rank's pairs.
# Sweeps: a local multirun cannot host DDP jobs (Lightning relaunches the command line per rank,
# i.e. the whole sweep); sweep with hydra/launcher=slurm, or run multi-device jobs one at a time.
defaults:
  - gpu

devices: 2
strategy:
  _target_: lightning.pytorch.strategies.DDPStrategy
  find_unused_parameters: false
  process_group_backend: nccl
sync_batchnorm: false
use_distributed_sampler: true
