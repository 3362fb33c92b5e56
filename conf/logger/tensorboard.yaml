# tensorboard --logdir logs/   (event files in <run_dir>/tensorboard/)
# HParams view: one entry per tested run (at its end), hparams = the job's overrides (+ fusion.name, variant_name,
# seed, experiment_name), metrics = test/*_avg, test/depth/*, test/exchange_mean
# (fusionvo.utils.dashboards); `tensorboard --logdir <sweep_dir>` compares a multirun's jobs.
tensorboard:
  _target_: lightning.pytorch.loggers.TensorBoardLogger
  save_dir: ${paths.output_dir}
  name: tensorboard
  version: ""
  default_hp_metric: false
  log_graph: false
