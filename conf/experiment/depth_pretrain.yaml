# @package _global_
# The study's shared start: depth net + RGB pose net trained once on the training split, the analogue
# of the ImageNet start that KITTI work assumes. python -m fusionvo.study runs it when its cache
# (data/depth_start/<fingerprint>/) lacks it and starts every variant from its depth net
# (model.depth_init=...). By hand:
#   python -m fusionvo.train experiment=depth_pretrain
# Measured runs behind these settings: experiments/results/depth_start_cpu.md.
defaults:
  - synthetic_quick
  - override /fusion: rgb

experiment_name: depth_pretrain

fusion:
  lambda_reg: 0.0           # pinned: the channel-exchange settings of synthetic_quick do not concern
                            # the rgb net, and must not change this start's cache fingerprint

data:
  # sources two frames away: at 64x192 the flow near the image centre is sub-pixel at ~1 m per
  # frame, which leaves the photometric loss little to say about far depth
  frame_stride: 2

trainer:
  max_steps: 3400
  max_time: null
  val_check_interval: 300

model:
  optimizer:
    lr: 1.0e-4
  exchange_lr_scale: null   # pinned, as fusion.lambda_reg
  select_on: rpe_rot
  scheduler:
    milestones: [2600]

callbacks:
  image_panels:
    every_n_steps: 300
  last_checkpoint:
    every_n_train_steps: 300
