# python -m fusionvo.study: train a study's jobs, tabulate them, publish the report. What the study is
# lives in conf/study/<name>.yaml; the keys here say how this run of it goes.
#   python -m fusionvo.study                                   # conf/study/default.yaml
#   python -m fusionvo.study study=quick                       # every row for 2 steps: checks the pipeline
#   python -m fusionvo.study study.seeds=[0,1,2] -- trainer=gpu   # after --: more fusionvo.train overrides
#   python -m fusionvo.study resume=true                       # go on with the latest sweep of the study
#   python -m fusionvo.study reproduce=seed0-5                 # re-train one published job, compare its cells
defaults:
  - study: default
  - _self_

# Go on with sweep_dir, else with the latest sweep of study.name: its job records in
# <results_dir>/jobs/ are restored first, and every finished job is kept.
resume: false
# Train the failed jobs again (a failed job is kept as failed otherwise).
retry_failed: false
# The multirun folder; null: logs/study/<study.name>/<date_time> (resume: the latest one).
sweep_dir: null
# Where the report, study.json and jobs/ are published; null: experiments/results/<study.name>.
results_dir: null
# No training: report on sweep_dir (null: the latest sweep of study.name) and publish.
report_only: false
# Copy the finished jobs' records of sweep_dir (null: the latest sweep) to <results_dir>/jobs/ and stop.
archive_only: false
# Print the training commands and each job's row, seed and start, then stop.
dry_run: false
# A published job (e.g. seed0-5): train it again from its start and compare its cells with
# <results_dir>/jobs/<job>/, into <results_dir>/reproduction/<job>.json (fusionvo.study.reproduce).
reproduce: null
# The checkout whose data/, logs/ and experiments/results/ the study uses, and where its jobs run;
# null: the checkout this package is in.
root_dir: null
# true: an error shows its traceback on the console too.
debug: false
