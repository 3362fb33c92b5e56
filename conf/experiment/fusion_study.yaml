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
  # from the study's depth start (run_study.py): λ3 1e-4 with the γ at 5e-3 exchanged 41 % (layer 4 all,
  # layer 3 partly, layers 1-2 none) with test t_rel 12.5 (experiments/results/exchange_cpu.md)
  lambda_reg: 1.0e-4

model:
  exchange_lr_scale: 50

# Every variant gets synthetic_quick's full 700-step schedule whatever the precision, and no time guard:
# the guard and the shorter 32-bit schedule are for make train's 20-min budget (the guard cut the slower
# two-stream nets short: late 581, middle 580 steps in the 2026-12-13 run).
step_budget:
  selected: ${step_budget.16-bit}

trainer:
  max_time: null

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      # the paper's six, the mlf net without channel exchange, and two oracle rows fed the true depth
      variant: rgb,depth,early,late,middle,mlf,mlf_exchange_none,mlf_gt_depth,early_gt_depth
