# python -m fusionvo.evaluate pred_dir=DIR gt_dir=DIR seqs=[9,10] alignment=7dof
# Writes metrics.json and plots/ next to the predictions (out_dir), never into outputs/.
defaults:
  - _self_
  - override hydra/job_logging: none
  - override hydra/hydra_logging: none

pred_dir: ???        # folder of NN.txt pose files, a folder of method folders, or a list of folders
gt_dir: ???          # folder of ground-truth NN.txt poses (KITTI odometry poses/)
seqs: null           # e.g. [9, 10] or ["09", "10"]; null = every sequence in the predictions
alignment: 7dof      # none | scale | 6dof | 7dof (Umeyama with scale: the monocular protocol)
plots: true          # trajectory, per-length error and per-frame RPE PNGs
out_dir: null        # null = pred_dir (or the common parent of several pred_dirs)

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
# true: a failure prints its full traceback on the console too
debug: false
