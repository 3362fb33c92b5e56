# tensorboard --logdir logs/   (event files in <run_dir>/tensorboard/)
tensorboard:
  _target_: lightning.pytorch.loggers.TensorBoardLogger
  save_dir: ${paths.output_dir}
  name: tensorboard
  version: ""
  default_hp_metric: false
  log_graph: false
