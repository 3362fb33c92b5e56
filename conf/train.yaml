# fusionvo.train: self-supervised depth + ego-motion training (MLF-VO and its fusion study).
#   python -m fusionvo.train                          # mlf on the embedded synthetic set
#   python -m fusionvo.train fusion=rgb logger=many   # another fusion, all dashboards
#   python -m fusionvo.train experiment=paper_kitti data.root=/data/kitti_odometry
#   python -m fusionvo.train -m fusion=rgb,mlf seed=0,1,2
# Every group mirrors a piece of src/fusionvo (fusion -> models.pose, model -> depth net + loss +
# optimiser, data -> data.datamodule); `experiment` and `hparams_search` override them last.
defaults:
  - _self_
  - data: synthetic
  - fusion: mlf
  - model: default
  - trainer: default
  - logger: csv
  - callbacks: default
  - paths: default
  - hydra: default
  - variant: null
  - experiment: null
  - hparams_search: null

task_name: train
# Name of the study this run belongs to: the wandb group and the "experiment" field of metrics.json.
experiment_name: default
tags: []
# The row this run is in a study's report (conf/variant/ sets it, e.g. "mlf exchange=none").
variant_name: ${fusion.name}

seed: 0
# Keep freed CPU memory in the process (glibc, fusionvo.models.tune_cpu_allocator(heap_only=True)):
# the big activations and loss tensors of every step are then not page-faulted in afresh. At 192x640
# on the 2-core CPU an mlf training step takes 0.83-0.88x the time (benchmarks/train_throughput.py
# --allocator both); the resident memory stays at its peak.
tune_cpu_allocator: true
# Resume a run exactly (weights, optimiser, scheduler, loop position, RNG): a path to a Lightning
# checkpoint, e.g. <run_dir>/checkpoints/last.ckpt.
ckpt_path: null
# A study run again (python -m fusionvo.study): keep a job whose run dir already holds the
# metrics.json of this very config (its config_hash), instead of training it again; a failed job is
# kept as failed unless skip_failed=false (retry it).
skip_completed: false
skip_failed: true
# A job killed in flight (a process stopped, a machine lost) whose run dir holds checkpoints/last.ckpt of
# this very config (its config.yaml's config hash) and no finished metrics.json: go on from that
# checkpoint instead of step 0 (exact: the same weights as an unbroken run). The curve logged before it
# is kept as csv/metrics.before_step_<N>.csv. The study turns it on for its jobs and its shared start.
resume_interrupted: false
# train=false + ckpt_path=...: only the test stage on that checkpoint.
train: true
# After fit: test on the test sequences with checkpoints/best.ckpt (last.ckpt without validation)
# and write trajectories/, plots/ and metrics.json into the run directory.
test: true
# Testing/debugging aid: force the training loss of these global steps to NaN (exercises the
# non-finite guard). Empty in every real run.
debug_nan_steps: []
# true: a failed run prints its full traceback on the console too (it is always in the run's log file);
# result-neutral, like HYDRA_FULL_ERROR=1
debug: false
# What the task function returns to a sweeper (optuna minimises it): this key of the best
# validation average (t_rel: KITTI translational error, %); without validation the test average.
optimized_metric: t_rel
