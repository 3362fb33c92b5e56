# The fusion study (the paper's Table I on the synthetic set): ten rows trained from shared starts.
# Every key is part of what the study means; study.json records them all.
#   python -m fusionvo.study study.seeds=[0,1,2]

# Results in experiments/results/<name>/ (report, study.json, jobs/, starts/); sweeps in logs/study/<name>/.
name: fusion_study
# What every job runs: python -m fusionvo.train -m experiment=<experiment> variant=<row> seed=<seed>.
experiment: fusion_study
# controlled: every row asks its fusion question of one depth net, the start's, frozen for the whole
# job (model.freeze_depth=true: eval-mode batch norm, no gradient; its training disparities computed once,
# of the un-jittered frames, and kept beside the start: fusionvo.controlled). joint: every job trains its
# depth net (from the start) together with its pose net, so each row infers a depth of its own.
design: controlled
# The commit whose code and configs train every job (a git worktree under logs/study/worktrees/<sha>),
# so a study spread over several checkouts trains one code; null: this checkout as it is.
commit: null

start:
  # true: every job starts its depth net from the shared start (model.depth_init); false: fresh nets.
  use: true
  # Trained once and cached under data/depth_start/<fingerprint>/ while its config and data are unchanged.
  experiment: depth_pretrain
  # A checkpoint file to start from instead of the cached pretraining (relative to the checkout).
  checkpoint: null
  # One shared start per seed, each a block: job seed s starts from seeds[s % len(seeds)], so the rows
  # of a seed are paired within one start and the intervals span starts as well as pose-net seeds.
  seeds: [0, 1]

# joint only: from the start, the depth net is held for this many first steps: the untrained pose net's
# first poses otherwise undo it (mlf: test abs_rel 0.279 without, 0.205 with; experiments/results/depth_start_cpu.md).
depth_frozen_steps: 200
# How the pose nets start (model.pose_init): none: fresh; start: every trunk, and each regressor of the
# rgb net's shape (not middle's), from the start's rgb pose net; trunks: the trunks alone, every regressor
# and fusion layer fresh, the one rule every row can follow (controlled allows none and trunks).
# null: the design's own (joint: none, controlled: trunks).
pose_init: null

# The report's rows, one conf/variant/ option each: the paper's six, cross-attention (the seventh
# strategy), mlf without channel exchange, and two oracle rows fed the true depth.
rows: [rgb, depth, early, late, middle, mlf, attention, mlf_exchange_none, mlf_gt_depth, early_gt_depth]
# One multirun per seed (jobs seed<S>-<n>): a study stopped part-way holds whole seeds.
seeds: [0, 1, 2, 3]
# Seeds that train only some rows, seed: [rows], e.g. {4: [rgb, depth, early, mlf, attention]}: more
# seeds for the rows a power analysis asks them of. null: every seed trains every row.
seed_rows: null
# More fusionvo.train overrides for every job and for the start (not the row or sweep ones);
# `python -m fusionvo.study -- KEY=VALUE ...` appends to them.
overrides: []

test:
  # What every job is tested on: test_split, the test sequences of the data it trains on.
  protocol: test_split
  # A held-out test data config (a conf/data option) for a later protocol; null: the training data's own.
  data: null
  # The held-out test: after its seed's multirun, each job's checkpoints/best.ckpt runs over these
  # drives (a conf/data option; fusionvo.heldout) into <job>/heldout.json. null: no held-out test.
  heldout: heldout
  # More fusionvo.heldout overrides (conf/heldout.yaml), e.g. [batch_size=16].
  heldout_overrides: []
