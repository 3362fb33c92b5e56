# @package _global_
# The tiny-but-real CPU run on the embedded synthetic set (what `make train` runs): 64x192, fp32 on
# every machine, 330 optimiser steps with the lr drop and the validations counted in steps.
#   python -m fusionvo.train experiment=synthetic_quick [fusion=rgb]
#   python -m fusionvo.train experiment=synthetic_quick trainer.precision=bf16-mixed   # opt-in, AVX-512/AMX CPUs
# Why these settings: experiments/results/make_train_cpu.md.
defaults:
  - override /data: synthetic
  - override /trainer: cpu

experiment_name: synthetic_quick

data:
  height: 64
  width: 192
  batch_size: 6
  cache_images: true
  # the frames are cached in memory: on 2 cores, loader worker processes only take CPU from the nets
  num_workers: 0

fusion:
  # λ3 of the CE regulariser at this budget: the paper's 2e-5 sits below the photometric gradient's
  # noise on γ (experiments/results/exchange_cpu.md). Inert for the nets without channel exchange.
  lambda_reg: 1.0e-3
  pose_net:
    # (f(a,b) - f(b,a))/2: rules out the constant rotation a fresh pose net falls into
    antisymmetric: true
    # each RGB pair standardised by its own mean and std: low-light pairs keep their contrast
    # (experiments/results/fp32_depth_cpu.md); experiment=paper_kitti keeps the paper's fixed input
    normalize_rgb: per_pair

trainer:
  # fp32 on every CPU, so one config is one experiment whatever the machine (bf16-mixed is an opt-in)
  precision: 32-true
  max_epochs: -1
  max_steps: 330
  max_time: null
  check_val_every_n_epoch: null
  # optimiser steps between validations (across epochs); max_steps is a multiple, so the last step is validated
  val_check_interval: 110
  log_every_n_steps: 10

model:
  optimizer:
    lr: 2.0e-4                # the depth net's; the pose net's and the γ's follow by the scales below
    fused: true               # one fused Adam kernel over all parameters (CPU and CUDA)
  # the pose net learns at 3x the depth net's rate: rotation is what t_rel punishes, and it is learned late
  pose_lr_scale: 3
  # mlf: the channel-exchange γ learn at 30x; Adam moves a weight ~lr per step, so at the pose net's rate
  # no γ falls from 1 to the 0.02 threshold in a few hundred steps (experiments/results/exchange_cpu.md)
  exchange_lr_scale: 30
  # a fresh net's depth sits near 2 x min_depth; at the paper's 0.1 it has too little room to shrink
  # and stays flat in fp32 (experiments/results/fp32_depth_cpu.md); experiment=paper_kitti keeps 0.1
  min_depth: 0.01
  # the pose net's depth input is detached, so the depth net learns from the photometric loss alone
  # (experiments/results/fp32_depth_cpu.md); experiment=paper_kitti keeps the paper's end-to-end gradient
  detach_pose_disp: true
  # validate, select and test an average of the last few dozen steps: single checkpoints of a short run swing
  ema_decay: 0.99
  # select on the validation sequence's per-frame rotation error: its t_rel swings with a few segments'
  # scale and does not rank what the turn-heavy test sequences punish (experiments/results/make_train_cpu.md)
  select_on: ${oc.select:data.select_on,rpe_rot}
  scheduler:
    milestones: [220]         # steps: halve every rate for the last third
    gamma: 0.5
  scheduler_interval: step

callbacks:
  image_panels:
    every_n_steps: 110
  last_checkpoint:
    every_n_train_steps: 110
