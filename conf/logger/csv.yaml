# <run_dir>/csv/metrics.csv (+ hparams.yaml); images and plots as PNGs under <run_dir>/csv/images/.
csv:
  _target_: lightning.pytorch.loggers.CSVLogger
  save_dir: ${paths.output_dir}
  name: csv
  version: ""
  flush_logs_every_n_steps: 50
