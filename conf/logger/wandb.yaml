# Weights & Biases, offline by default (no network needed): the run folder is written to
# <run_dir>/wandb/offline-run-*/; upload later with `wandb sync <run_dir>/wandb/offline-run-*`.
# Online: logger.wandb.offline=false (after `wandb login`).
wandb:
  _target_: lightning.pytorch.loggers.wandb.WandbLogger
  save_dir: ${paths.output_dir}
  offline: true
  project: fusionvo
  group: ${experiment_name}
  name: ${fusion.name}-seed${seed}
  job_type: train
  tags: ${tags}
  log_model: false
  prefix: ""
