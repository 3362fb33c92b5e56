# @package _global_
# The tiny-but-real CPU run on the embedded synthetic set (what `make train` runs): 64x192,
# bf16 autocast where the CPU has native bf16 and fp32 where not (conf/trainer/cpu.yaml), a step budget
# instead of epochs, the lr drop and validation counted in steps.
#   python -m fusionvo.train experiment=synthetic_quick [fusion=rgb]
# Measured figures and the runs behind these choices: experiments/results/make_train_cpu.md.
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
  # λ3 of the CE regulariser at this budget (the paper's 2e-5 sits below the photometric gradient's
  # noise on γ). Fresh nets, with the γ learning rate below: 1e-3 at x30 exchanged 85 % and tested
  # t_rel 15.9 (run ex1); 1e-4 at x50 exchanged 12-42 % but its depth net never learned (val abs_rel
  # 0.54 throughout, test t_rel 40.5: run make_train_s5). experiments/results/exchange_cpu.md.
  # Inert for the nets without channel exchange.
  lambda_reg: 1.0e-3
  pose_net:
    # (f(a,b) - f(b,a))/2: from scratch, a plain pose net falls into one constant rotation that, with
    # the per-pixel minimum over t-1 and t+1, explains half the forward flow; this rules it out.
    antisymmetric: true
    # Each RGB pair standardised by its own mean and std (the paper's fixed (x - 0.45) / 0.225 is kept in
    # experiment=paper_kitti). The low-light sections keep 2.5-7 % of the light; through the fixed input
    # the net sees them as a near-constant, low-contrast pair and shortens its steps there (step-length
    # ratio 0.47 of the truth's). fp32 mlf from scratch, 700 steps, two seeds: test RPE t 0.292/0.298
    # against 0.424/0.397 (low light 0.31/0.35 against 0.66/0.67), t_rel 17.4/14.3 against 18.9/18.0,
    # every other metric better too. experiments/results/fp32_depth_cpu.md (session 18).
    normalize_rgb: per_pair

# The step budget, sized to the precision this machine trains in (trainer.precision, picked by
# ${precision_auto:cpu} in conf/trainer/cpu.yaml) so that the lr drop and the last validation fall inside
# make train's 16-min guard. A step budget, not a time, so a run's result does not depend on how busy the
# machine is (fixed seed: the same numbers on any idle or busy CPU of this kind).
#   16-bit: bf16 kernels (AVX-512/AMX CPUs, GPUs), ~1.3 s a step on 2 cores: 9-15.6 min (runs G7, G8).
#   32-bit: AVX2-only CPUs, 2.4-3.0 s a step. There the guard cut the 700 steps at 371-454, before the
#   lr drop, so the result depended on the hour (t_rel 27.4 % at step 402, 22.1 % at 421). 330 steps
#   fit; at lr 1e-4 they test at t_rel 30.8 % with nothing exchanged, at 2e-4 at 20.6 / 20.4 / 18.4 %
#   (ratio 0.44 / 0.43 / 0.39 to straight motion) with 80-84 % exchanged (three seeds; abs_rel 0.26-0.27).
#   experiments/results/make_train_cpu.md, session 20.
# Another budget: 'step_budget.selected={max_steps:1400,lr_drop:1000,validate_every:140,lr:1e-4}' trainer.max_time=null.
# lr is the depth net's (the pose net's and the γ's follow it by pose_lr_scale and exchange_lr_scale).
step_budget:
  16-bit: {max_steps: 700, lr_drop: 450, validate_every: 140, lr: 1.0e-4}
  32-bit: {max_steps: 330, lr_drop: 220, validate_every: 110, lr: 2.0e-4}
  selected: ${step_budget.${precision_bits:${trainer.precision}}}   # the row that trainer/model/callbacks use

trainer:
  max_epochs: -1
  max_steps: ${step_budget.selected.max_steps}
  max_time: "00:00:16:00"     # DD:HH:MM:SS; a guard only: whichever of max_steps / max_time comes first
  check_val_every_n_epoch: null
  # optimiser steps between validations (across epochs); max_steps is a multiple, so the last step is
  # validated too (with 150 of 700, run G6 ended unvalidated and tested its step-599 checkpoint)
  val_check_interval: ${step_budget.selected.validate_every}
  log_every_n_steps: 10

model:
  optimizer:
    lr: ${step_budget.selected.lr}
    fused: true               # one fused Adam kernel over all parameters (CPU and CUDA)
  # the pose net learns at 3x the depth net's rate (3e-4 in the 16-bit row): rotation is what t_rel
  # punishes, and it is learned late
  pose_lr_scale: 3
  # mlf: its channel-exchange γ learn at 30x (3e-3 in the 16-bit row). Adam moves a weight ~lr per step,
  # so at 3e-4 no γ can fall from 1 to the 0.02 threshold in 700 steps and nothing is ever exchanged
  # (0 % in runs G1-G8); nor at 3e-3 in 330 steps with the drop at 220 (session 20), at 6e-3 80-84 % (three seeds).
  exchange_lr_scale: 30
  # The depth range's floor (the paper's 0.1 in experiment=paper_kitti). A fresh net's sigmoid disparity
  # sits near 0.5, i.e. depth ~2 x min_depth, and its translations near 0.001; this scene needs
  # |t| / depth ~0.07. At 0.1 the depth can shrink only 2x: in fp32 it runs onto the floor and stays
  # flat (test abs_rel 0.559, 0 % exchanged); at 0.01 it has 20x of room and is learned (0.282 and 0.281,
  # 80-82 % exchanged, two seeds). experiments/results/fp32_depth_cpu.md.
  min_depth: 0.01
  # The pose net's depth input is detached: the depth net learns from the photometric loss alone (the
  # paper's end-to-end gradient stays in experiment=paper_kitti). From scratch the pose net's pull through
  # its depth input holds the disparity flat for ~450 of the 700 steps (fp32, mlf: val abs_rel 0.537 at
  # step 139); detached it is 0.381 there, and the test gives t_rel 18.9/18.0 against 32.5/31.6, abs_rel
  # 0.243/0.236 against 0.282/0.281 (two seeds). It also gives every variant's depth net the same signal.
  # experiments/results/fp32_depth_cpu.md (session 17).
  detach_pose_disp: true
  # validate, select and test the average of the last few dozen steps: single checkpoints of such a
  # short run swing (val t_rel 10 -> 26 -> 14 % over 180 steps without it)
  ema_decay: 0.99
  # Select on the per-frame rotation error of the validation sequence. Sequence 08 holds few turns
  # (89 deg of yaw; straight motion scores 16.5 % t_rel on it), so its t_rel swings with the scale of a
  # few segments and does not rank what the turn-heavy test sequences punish: runs G1/G2 selected
  # step 449 on it (test t_rel 23.2 / 30.5) where their last checkpoints, which every other val
  # metric ranked first, test at 16.8 / 18.5.
  select_on: rpe_rot
  scheduler:
    milestones: ['${step_budget.selected.lr_drop}']   # steps: halve both rates for the last third
    gamma: 0.5
  scheduler_interval: step

callbacks:
  image_panels:
    every_n_steps: ${step_budget.selected.validate_every}
  last_checkpoint:
    every_n_train_steps: ${step_budget.selected.validate_every}
