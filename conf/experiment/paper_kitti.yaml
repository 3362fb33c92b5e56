# @package _global_
# The paper's setting (MLF-VO, ICRA 2022, Sec. IV-A) on real KITTI odometry:
#   python -m fusionvo.train experiment=paper_kitti data.root=/data/kitti_odometry
# 192x640 inputs, batch 12, 40 epochs, Adam lr 1e-4 dropped to 5e-5 after epoch 20,
# λ1 = 1e-2, λ2 = 1e-3, λ3 = 2e-5, α = 0.1, CE threshold 0.02 (conf/fusion/mlf.yaml),
# train on 00-08, test on 09-10.
# The fusion study on KITTI: python -m fusionvo.train -m experiment=paper_kitti fusion=rgb,depth,early,late,middle,mlf
defaults:
  - override /data: kitti
  - override /fusion: mlf
  - override /trainer: gpu

experiment_name: paper_kitti

data:
  height: 192
  width: 640
  batch_size: 12
  train_sequences: ["00", "01", "02", "03", "04", "05", "06", "07", "08"]
  test_sequences: ["09", "10"]
  # VALIDATION ON THE TEST SEQUENCES, as the authors did: the checkpoint kept (best.ckpt) is the
  # one with the lowest t_rel on 09-10. metrics.json records it ("val_is_test": true). For an
  # unbiased protocol set data.val_sequences to held-out sequences (or [] and test last.ckpt).
  val_sequences: ${data.test_sequences}

trainer:
  max_epochs: 40
  max_steps: -1
  check_val_every_n_epoch: 1

model:
  optimizer:
    lr: 1.0e-4
  scheduler:
    milestones: [20]
    gamma: 0.5
  scheduler_interval: epoch
  loss:
    lambda_gc: 1.0e-2
    lambda_smooth: 1.0e-3
    alpha: 0.1
  detach_pose_disp: false

callbacks:
  last_checkpoint:
    every_n_train_steps: 500
