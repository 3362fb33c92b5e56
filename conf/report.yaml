# python -m fusionvo.report DIR   (or: python -m fusionvo.report dir=DIR gt_dir=... decimals=3)
# Reads a Hydra multirun folder of fusionvo.train jobs; writes DIR/report.md, DIR/report.csv, DIR/plots/.
dir: ???            # the multirun folder (DIR/<job>/metrics.json, .hydra/, trajectories/)
gt_dir: null        # folder with NN.txt (or poses/NN.txt) ground truth; null: <data.root>/poses of each job
alignment: 7dof     # how predicted trajectories are aligned to the ground truth for the plots
decimals: 2         # digits shown in report.md and on screen (report.csv keeps full precision)
plots: true         # overlaid top-down trajectory plots per test sequence
figure:             # per-frame translation error along one test sequence, hard sections shaded
  sequence: null    # null: the last test sequence ("10")
  variants: [rgb, mlf]

defaults:
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/hydra_logging: disabled

hydra:
  run:
    dir: .           # write nothing of Hydra's own: the report goes into `dir`
  output_subdir: null
# true: a failure prints its full traceback on the console too
debug: false
