# Weights & Biases, offline by default (no network needed): the run folder is written to
# <run_dir>/wandb/offline-run-*/; upload later with `wandb sync <run_dir>/wandb/offline-run-*`.
# Online: logger.wandb.offline=false (after `wandb login`).
# group: the study. A single run: experiment_name; a multirun: <experiment_name>-<sweep dir name>
# (fusionvo.utils.dashboards.study_group), so the jobs of one sweep share a group and two sweeps never
# merge. Each run's config["swept"] holds the job's overrides; its summary the final test metrics.
wandb:
  _target_: lightning.pytorch.loggers.wandb.WandbLogger
  save_dir: ${paths.output_dir}
  offline: true
  project: fusionvo
  group: ${study_group:${experiment_name},${hydra:mode},${hydra:sweep.dir}}
  name: ${fusion.name}-seed${seed}
  job_type: train
  tags: ${tags}
  log_model: false
  prefix: ""
