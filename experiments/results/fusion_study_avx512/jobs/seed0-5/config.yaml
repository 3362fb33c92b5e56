task_name: train
experiment_name: fusion_study
tags: []
variant_name: mlf
seed: 0
tune_cpu_allocator: true
ckpt_path: null
skip_completed: true
skip_failed: true
resume_interrupted: true
train: true
test: true
debug_nan_steps: []
debug: false
optimized_metric: t_rel
data:
  synthetic:
    height: 96
    width: 320
    num_train: 8
    num_val: 1
    num_test: 2
    frames:
    - 300
    - 500
    seed: 0
    supersample: 2
    hard_cases: true
    hard_train_every: 2
    hard_val: false
    hard_test: true
    overexposure: true
    low_light: true
    repetitive: true
    hard_fraction: 0.15
    speed_min: 0.6
    speed_max: 1.4
    camera_height: 1.65
    fps: 10.0
    max_distance: 200.0
    png_compression: 3
    workers: 2
  _target_: fusionvo.data.KittiOdometryDataModule
  root: data/synthetic_96x320
  height: 64
  width: 192
  batch_size: 6
  eval_batch_size: null
  num_workers: 0
  train_sequences: null
  val_sequences: null
  test_sequences: null
  augment:
    color_jitter: true
    jitter_prob: 0.5
    brightness: 0.2
    contrast: 0.2
    saturation: 0.2
    hue: 0.1
    flip: true
    flip_prob: 0.5
  num_scales: 4
  cache_images: true
  load_depth: true
  train_depth: false
  frame_stride: 1
  seed: 0
  pin_memory: null
fusion:
  name: mlf
  lambda_reg: 0.0001
  depth_source: predicted
  pose_net:
    _target_: fusionvo.models.build_pose_net
    name: mlf
    height: 64
    width: 192
    rotation: axisangle
    output_scale: 0.01
    depth_channels: 1
    pretrained: null
    normalize_rgb: per_pair
    antisymmetric: true
    threshold: 0.02
    exchange: paper
model:
  _target_: fusionvo.system.FusionVOSystem
  pose_net:
    _target_: fusionvo.models.build_pose_net
    name: mlf
    height: 64
    width: 192
    rotation: axisangle
    output_scale: 0.01
    depth_channels: 1
    pretrained: null
    normalize_rgb: per_pair
    antisymmetric: true
    threshold: 0.02
    exchange: paper
  fusion: mlf
  depth_source: predicted
  force_nan_steps: []
  depth_net:
    _target_: fusionvo.models.DepthNet
    pretrained: null
    normalize_input: fixed
  loss:
    _target_: fusionvo.losses.SelfSupervisedLoss
    ssim_weight: 0.85
    lambda_gc: 0.01
    lambda_smooth: 0.001
    lambda_reg: 0.0001
    alpha: 0.1
    num_scales: 4
    automask: true
    min_depth: 0.01
    max_depth: 100.0
  optimizer:
    _target_: torch.optim.Adam
    _partial_: true
    lr: 0.0001
    fused: true
  scheduler:
    _target_: torch.optim.lr_scheduler.MultiStepLR
    _partial_: true
    milestones:
    - 450
    gamma: 0.5
  scheduler_interval: step
  detach_pose_disp: true
  pose_lr_scale: 3
  exchange_lr_scale: 50
  depth_init: data/depth_start/c46d9378ad2bc517c60e/depth_start_2018bcd2f507.ckpt
  pose_init: data/depth_start/c46d9378ad2bc517c60e/depth_start_2018bcd2f507.ckpt
  pose_init_parts: trunks
  depth_frozen_steps: 0
  freeze_depth: true
  disparity_cache_mib: 1024
  compile: false
  channels_last: true
  ema_decay: 0.99
  select_on: rpe_rot
  min_depth: 0.01
  max_depth: 100.0
  alignment: 7dof
trainer:
  _target_: lightning.pytorch.Trainer
  default_root_dir: logs/study/fusion_study_avx512/2026-12-24_17-52-36/seed0-5
  accelerator: cpu
  devices: 1
  num_nodes: 1
  max_epochs: -1
  max_steps: 700
  max_time: null
  precision: 32-true
  log_every_n_steps: 10
  check_val_every_n_epoch: null
  val_check_interval: 140
  limit_train_batches: null
  limit_val_batches: null
  limit_test_batches: null
  num_sanity_val_steps: 0
  gradient_clip_val: null
  deterministic: true
  benchmark: false
  enable_model_summary: false
  enable_progress_bar: true
logger:
  csv:
    _target_: lightning.pytorch.loggers.CSVLogger
    save_dir: logs/study/fusion_study_avx512/2026-12-24_17-52-36/seed0-5
    name: csv
    version: ''
    flush_logs_every_n_steps: 50
callbacks:
  model_checkpoint:
    _target_: fusionvo.callbacks.AtomicModelCheckpoint
    dirpath: logs/study/fusion_study_avx512/2026-12-24_17-52-36/seed0-5/checkpoints
    filename: best
    monitor: val/rpe_rot_avg
    mode: min
    save_top_k: 1
    save_last: false
    auto_insert_metric_name: false
    enable_version_counter: false
    save_on_train_epoch_end: false
    save_weights_only: true
  last_checkpoint:
    _target_: fusionvo.callbacks.LastCheckpoint
    dirpath: logs/study/fusion_study_avx512/2026-12-24_17-52-36/seed0-5/checkpoints
    every_n_train_steps: 140
  rng_state:
    _target_: fusionvo.callbacks.RNGStateCallback
  nonfinite_guard:
    _target_: fusionvo.callbacks.NonFiniteLossGuard
    max_nonfinite_steps: 10
  lr_monitor:
    _target_: lightning.pytorch.callbacks.LearningRateMonitor
    logging_interval: step
  progress_bar:
    _target_: fusionvo.callbacks.progress.RunProgressBar
    refresh_rate: 1
  run_plan:
    _target_: fusionvo.callbacks.progress.RunPlan
    every_s: 300
  model_summary:
    _target_: fusionvo.callbacks.summary.ParameterSummary
    max_depth: 1
  image_panels:
    _target_: fusionvo.callbacks.ImagePanels
    every_n_steps: 140
    num_images: 2
  run_outputs:
    _target_: fusionvo.callbacks.RunOutputs
    dirpath: logs/study/fusion_study_avx512/2026-12-24_17-52-36/seed0-5
paths:
  root_dir: .
  data_dir: data
  log_dir: logs
  output_dir: logs/study/fusion_study_avx512/2026-12-24_17-52-36/seed0-5
