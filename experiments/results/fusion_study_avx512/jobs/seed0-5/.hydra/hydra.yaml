hydra:
  run:
    dir: ${paths.log_dir}/${task_name}/runs/${now:%Y-%m-%d}_${now:%H-%M-%S}
  sweep:
    dir: logs/study/fusion_study_avx512/2026-12-24_17-52-36
    subdir: seed0-5
  launcher:
    _target_: hydra._internal.core_plugins.basic_launcher.BasicLauncher
  sweeper:
    _target_: hydra._internal.core_plugins.basic_sweeper.BasicSweeper
    max_batch_size: null
    params:
      variant: rgb,depth,early,late,middle,mlf,attention,mlf_exchange_none,mlf_gt_depth,early_gt_depth
  help:
    app_name: ${hydra.job.name}
    header: '${hydra.help.app_name} is powered by Hydra.

      '
    footer: 'Powered by Hydra (https://hydra.cc)

      Use --hydra-help to view Hydra specific help

      '
    template: '${hydra.help.header}

      == Configuration groups ==

      Compose your configuration from those groups (group=option)


      $APP_CONFIG_GROUPS


      == Config ==

      Override anything in the config (foo.bar=value)


      $CONFIG


      ${hydra.help.footer}

      '
  hydra_help:
    template: 'Hydra (${hydra.runtime.version})

      See https://hydra.cc for more info.


      == Flags ==

      $FLAGS_HELP


      == Configuration groups ==

      Compose your configuration from those groups (For example, append hydra/job_logging=disabled
      to command line)


      $HYDRA_CONFIG_GROUPS


      Use ''--cfg hydra'' to Show the Hydra config.

      '
    hydra_help: ???
  hydra_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][HYDRA] %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
    root:
      level: INFO
      handlers:
      - console
    loggers:
      logging_example:
        level: DEBUG
      alembic:
        level: WARNING
    disable_existing_loggers: false
  job_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
      file:
        class: logging.FileHandler
        formatter: simple
        filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
    root:
      level: INFO
      handlers:
      - console
      - file
    disable_existing_loggers: false
    loggers:
      alembic:
        level: WARNING
  env: {}
  mode: MULTIRUN
  searchpath: []
  callbacks: {}
  output_subdir: .hydra
  overrides:
    hydra:
    - hydra.sweep.dir=logs/study/fusion_study_avx512/2026-12-24_17-52-36
    - hydra.sweep.subdir=seed0-5
    task:
    - variant=mlf
    - experiment=fusion_study
    - seed=0
    - skip_completed=True
    - skip_failed=True
    - resume_interrupted=True
    - model.depth_init=data/depth_start/c46d9378ad2bc517c60e/depth_start_2018bcd2f507.ckpt
    - model.freeze_depth=True
    - model.pose_init=data/depth_start/c46d9378ad2bc517c60e/depth_start_2018bcd2f507.ckpt
    - model.pose_init_parts=trunks
  job:
    name: train
    chdir: false
    override_dirname: experiment=fusion_study,model.depth_init=data/depth_start/c46d9378ad2bc517c60e/depth_start_2018bcd2f507.ckpt,model.freeze_depth=True,model.pose_init=data/depth_start/c46d9378ad2bc517c60e/depth_start_2018bcd2f507.ckpt,model.pose_init_parts=trunks,resume_interrupted=True,seed=0,skip_completed=True,skip_failed=True,variant=mlf
    id: '0'
    num: 0
    config_name: train
    env_set: {}
    env_copy: []
    config:
      override_dirname:
        kv_sep: '='
        item_sep: ','
        exclude_keys: []
  runtime:
    version: 1.3.8
    version_base: '1.3'
    cwd: .
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: logs/study/worktrees/b6c3f24f014d5e795ad881003c411124d73ceff6/conf
      schema: file
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: logs/study/fusion_study_avx512/2026-12-24_17-52-36/seed0-5
    choices:
      hparams_search: null
      experiment: fusion_study
      variant: mlf
      hydra: default
      paths: default
      callbacks: default
      logger: csv
      trainer: cpu
      model: default
      fusion: mlf
      data: synthetic
      data/synthetic_generator@data.synthetic: default
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: default
      hydra/hydra_logging: default
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: basic
      hydra/launcher: basic
      hydra/output: default
  verbose: false
