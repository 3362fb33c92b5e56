# Run directories: logs/<task>/runs/<time>/ for one run, logs/<task>/multiruns/<time>/<job_num>/
# for a sweep (the layout fusionvo.report reads).
defaults:
  - override hydra_logging: default
  - override job_logging: default

run:
  dir: ${paths.log_dir}/${task_name}/runs/${now:%Y-%m-%d}_${now:%H-%M-%S}
sweep:
  dir: ${paths.log_dir}/${task_name}/multiruns/${now:%Y-%m-%d}_${now:%H-%M-%S}
  subdir: ${hydra.job.num}

job:
  chdir: false

job_logging:
  loggers:
    # optuna imports alembic, whose plugin registry talks at INFO level
    alembic:
      level: WARNING
hydra_logging:
  loggers:
    alembic:
      level: WARNING
