# @package _global_
# The tiny-but-real CPU run on the embedded synthetic set (what `make train` runs): 64x192,
# bf16 autocast, a step budget instead of epochs, the lr drop and validation counted in steps.
#   python -m fusionvo.train experiment=synthetic_quick [fusion=rgb]
defaults:
  - override /data: synthetic
  - override /trainer: cpu

experiment_name: synthetic_quick

data:
  height: 64
  width: 192
  batch_size: 6
  cache_images: true

trainer:
  max_epochs: -1
  max_steps: 2000
  max_time: "00:00:15:00"     # DD:HH:MM:SS; whichever of max_steps / max_time comes first
  check_val_every_n_epoch: null
  val_check_interval: 250     # optimiser steps between validations (across epochs)
  log_every_n_steps: 10

model:
  scheduler:
    milestones: [1500]        # steps: 1e-4 -> 5e-5 for the last quarter
    gamma: 0.5
  scheduler_interval: step
  log_images_every_n_steps: 250

callbacks:
  last_checkpoint:
    every_n_train_steps: 100
