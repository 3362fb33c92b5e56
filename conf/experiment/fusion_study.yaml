# @package _global_
# The fusion study (the paper's Table I): every fusion variant, same data, same seed, as one
# multirun (no -m needed). Add seeds with seed=0,1,2; then `python -m fusionvo.report <sweep dir>`.
#   python -m fusionvo.train experiment=fusion_study            # CPU, embedded synthetic set
#   python -m fusionvo.train experiment=fusion_study seed=0,1,2 hydra/launcher=slurm trainer=gpu
# On KITTI with the paper's settings: python -m fusionvo.train -m experiment=paper_kitti \
#   fusion=rgb,depth,early,late,middle,mlf
defaults:
  - synthetic_quick

experiment_name: fusion_study

fusion:
  # λ3 1e-4 with the γ at 50x: from a frozen shared start it exchanges 97 % of the exchangeable channels
  # (experiments/results/fusion_study/jobs/seed0-5/metrics.json, "exchange")
  lambda_reg: 1.0e-4

# 700 steps at lr 1e-4 from the shared start (conf/study/default.yaml hands it over)
trainer:
  max_steps: 700
  val_check_interval: 140

model:
  exchange_lr_scale: 50
  optimizer:
    lr: 1.0e-4
  scheduler:
    milestones: [450]

callbacks:
  image_panels:
    every_n_steps: 140
  last_checkpoint:
    every_n_train_steps: 140

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      # the paper's six, cross-attention, the mlf net without channel exchange, two oracle rows fed the true depth
      variant: rgb,depth,early,late,middle,mlf,attention,mlf_exchange_none,mlf_gt_depth,early_gt_depth
