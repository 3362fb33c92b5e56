# The LightningModule: the depth net, the loss and the optimiser shared by every fusion, the pose net
# of fusion/ (Hydra instantiates all of it; fusionvo.train adds only run_dir and the checkpoint meta).
# Every key is a FusionVOSystem argument, so model.<kwarg>=... reaches it without code changes.
_target_: fusionvo.system.FusionVOSystem
pose_net: ${fusion.pose_net}
fusion: ${fusion.name}
depth_source: ${fusion.depth_source}
force_nan_steps: ${debug_nan_steps}
depth_net:
  _target_: fusionvo.models.DepthNet
  pretrained: null         # local torchvision resnet18 .pth, never downloaded
  # fixed: Monodepth2's (x - 0.45) / 0.225; per_image: each image by its own mean and std (a frame at a
  # few per cent of the light looks to the net as a lit one; fusion.pose_net.normalize_rgb=per_pair is
  # the pose nets' counterpart)
  normalize_input: fixed
loss:
  _target_: fusionvo.losses.SelfSupervisedLoss
  ssim_weight: 0.85
  lambda_gc: 1.0e-2        # λ1 geometric consistency
  lambda_smooth: 1.0e-3    # λ2 edge-aware smoothness
  lambda_reg: ${fusion.lambda_reg}   # λ3 channel-exchange regulariser (mlf only)
  alpha: 0.1               # α of the regulariser
  num_scales: 4            # disparity scales in the loss, finest first (1..4; 1 = full resolution only)
  automask: true
  min_depth: ${model.min_depth}
  max_depth: ${model.max_depth}
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-4
# The paper: 1e-4 for 20 of 40 epochs, then 5e-5.
scheduler:
  _target_: torch.optim.lr_scheduler.MultiStepLR
  _partial_: true
  milestones: [20]
  gamma: 0.5
# epoch: milestones count epochs; step: they count optimiser steps (short CPU runs)
scheduler_interval: epoch
# Feed the pose net detached disparities (no pose-loss gradient into the depth net through its
# input). The paper does not detach.
detach_pose_disp: false
# The pose net's learning rate = optimizer.lr × this (1: one learning rate for both nets, the paper).
pose_lr_scale: 1.0
# mlf: the γ of the channel-exchange batch norms learn at optimizer.lr × this (their own param group);
# null: as the rest of the pose net (the paper). Adam moves a weight ~lr per step, so a short run
# needs it for any γ to reach the exchange threshold (experiment=synthetic_quick sets it).
exchange_lr_scale: null
# Start the depth net from this checkpoint's depth weights (a Lightning or fusionvo checkpoint,
# e.g. the study's cached experiment=depth_pretrain run); null: a fresh depth net.
depth_init: null
# Start the pose net from this checkpoint's rgb pose net (e.g. the same depth start): every
# ResNet trunk of the variant takes its encoder (conv1 spread over the trunk's frames), a regressor
# of the same shape its weights; null: a fresh pose net.
pose_init: null
# What pose_init starts: all (every trunk, and the regressors of the start's shape: rgb, depth, early,
# late, mlf, attention) or trunks (the trunks only, every regressor and fusion layer fresh: the one rule
# every row can follow, the study's controlled design; fusionvo.controlled.load_pose_start says why).
pose_init_parts: all
# No gradient into the depth net for this many first steps: from a depth start, the untrained pose
# net's first poses would otherwise undo it.
depth_frozen_steps: 0
# Keep the depth net as it starts (depth_init) for the whole run: batch norm in eval mode, no gradient,
# weights and statistics unchanged (the study's controlled design). Its disparities are those of the
# un-jittered frames (flipped ones included): the colour jitter reaches only the pose net, for every row.
freeze_depth: false
# With freeze_depth: its training disparities (every loss scale, each frame as read and flipped; 446 MiB
# at 64x192 on the default synthetic set) are computed once, kept in memory and in disparities/ beside
# depth_init, when they take at most this many MiB; else (192x640: 1.31 MB a frame) it runs on the fly.
disparity_cache_mib: 1024
# torch.compile of the training step's calls: false, true (depth_net, pose_net and loss) or a list
# of those names; validation and test run the plain modules. The first step then takes the compile
# time (logged). Measured: benchmarks/train_throughput.py --compile, experiments/results/.
compile: false
# Conv weights and activations in channels-last layout (oneDNN's and the tensor cores' native one):
# the same numbers, a faster step (0.83x the step time at 64x192 bf16-mixed on the 2-core CPU).
channels_last: true
# Validate, select and test an exponential moving average of the weights with this decay
# (fusionvo.callbacks.WeightAveraging, which the module attaches); null: the weights as trained (the paper).
ema_decay: null
# The validation average that selects best.ckpt (lower is better): t_rel, r_rel, ate_rmse, rpe_trans,
# rpe_rot, or photometric (data without ground truth: data=folder sets it); callbacks.model_checkpoint.monitor follows it.
select_on: ${oc.select:data.select_on,t_rel}
min_depth: 0.1
max_depth: 100.0
# Trajectory alignment of the validation/test odometry metrics: 7dof (the monocular protocol), 6dof,
# scale or none.
alignment: 7dof
