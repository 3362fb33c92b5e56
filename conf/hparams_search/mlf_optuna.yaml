# @package _global_
# Optuna (TPE) over the loss weights and the channel-exchange threshold of mlf, minimising the
# best validation average t_rel (optimized_metric; fusionvo.train returns it, NaN for a failed job):
#   python -m fusionvo.train hparams_search=mlf_optuna experiment=synthetic_quick hydra.sweeper.n_trials=30
# Results: <sweep dir>/optimization_results.yaml, one run directory per trial.
defaults:
  - override /hydra/sweeper: optuna
  - override /fusion: mlf

optimized_metric: t_rel

hydra:
  mode: MULTIRUN
  sweeper:
    _target_: hydra_plugins.hydra_optuna_sweeper.optuna_sweeper.OptunaSweeper
    # null = in memory; a shared study: storage=sqlite:///optuna.db (SQLAlchemy 1.x pinned for optuna 2.x)
    storage: null
    study_name: mlf_optuna
    n_jobs: 1
    direction: minimize
    n_trials: 20
    # a failed trial (NaN, e.g. diverged) is recorded as FAIL and the study goes on
    max_failure_rate: 1.0
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: ${seed}
      n_startup_trials: 5
    params:
      model.loss.lambda_gc: tag(log, interval(1.0e-3, 1.0e-1))        # λ1
      model.loss.lambda_smooth: tag(log, interval(1.0e-4, 1.0e-2))    # λ2
      fusion.lambda_reg: tag(log, interval(1.0e-6, 1.0e-4))           # λ3
      model.loss.alpha: interval(0.0, 0.5)                            # α
      fusion.pose_net.threshold: interval(0.005, 0.05)                # CE threshold on |γ|
