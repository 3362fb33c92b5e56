# Checkpoints go to <run_dir>/checkpoints/{best,last}.ckpt.
model_checkpoint:
  # the model selected on validation: lowest average of model.select_on (t_rel by default) over the
  # validation sequences
  _target_: fusionvo.callbacks.AtomicModelCheckpoint   # Lightning's, written beside the target and renamed
  dirpath: ${paths.output_dir}/checkpoints
  filename: best
  monitor: val/${model.select_on}_avg
  mode: min
  save_top_k: 1
  save_last: false
  auto_insert_metric_name: false
  enable_version_counter: false
  save_on_train_epoch_end: false
  # weights (+ the fusionvo meta) only: a third of a full checkpoint; resuming uses last.ckpt
  save_weights_only: true
last_checkpoint:
  # the resume point (ckpt_path=<run_dir>/checkpoints/last.ckpt): every N optimiser steps, at the end,
  # and on Ctrl-C / SIGTERM; the file it replaces is kept as last.prev.ckpt
  _target_: fusionvo.callbacks.LastCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  every_n_train_steps: 100
rng_state:
  # torch / numpy / python RNG states saved in every checkpoint and restored on resume
  _target_: fusionvo.callbacks.RNGStateCallback
nonfinite_guard:
  # a non-finite loss skips its step (logged as train/skipped_steps); this many in a row stop the run
  _target_: fusionvo.callbacks.NonFiniteLossGuard
  max_nonfinite_steps: 10
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
progress_bar:
  # Lightning's rich bar with the whole run's step and ETA beside the epoch's
  _target_: fusionvo.callbacks.progress.RunProgressBar
  refresh_rate: 1
run_plan:
  # the planned steps up front, then the measured time a step and the estimated end, and a
  # progress line every every_s seconds (for output that goes to a file)
  _target_: fusionvo.callbacks.progress.RunPlan
  every_s: 300
model_summary:
  _target_: fusionvo.callbacks.summary.ParameterSummary
  max_depth: 1
image_panels:
  # to the dashboards: input, disparity, warped sources and auto-mask every N training steps (0:
  # never), the first validation batch's disparities and each validation's trajectories
  _target_: fusionvo.callbacks.ImagePanels
  every_n_steps: 250
  num_images: 2
run_outputs:
  # into the run dir: trajectories/NN.txt and plots/ after the test, γ histograms (mlf)
  _target_: fusionvo.callbacks.RunOutputs
  dirpath: ${paths.output_dir}
