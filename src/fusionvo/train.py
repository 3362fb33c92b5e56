"""``python -m fusionvo.train``: train one fusion variant, test it, write the run directory.

    python -m fusionvo.train experiment=synthetic_quick [fusion=rgb]       # what make train runs
    python -m fusionvo.train experiment=paper_kitti data.root=/data/kitti_odometry
    python -m fusionvo.train -m experiment=synthetic_quick fusion=rgb,mlf seed=0,1,2
    python -m fusionvo.train ckpt_path=<run>/checkpoints/last.ckpt     # resume exactly

The run directory and ``metrics.json`` (:class:`~fusionvo.run_record.RunRecord`): docs/architecture.md.
Errors (:mod:`fusionvo.utils.cli`): bad input, found before or during the run, is one ``error: ...`` line and
exit code 2; the traceback goes to the run's ``train.log`` (``debug=true``: to the console too). A failed
multirun job is recorded, the other jobs go on, and the sweep exits 1 naming the failed jobs' folders.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from omegaconf import DictConfig

from fusionvo.builders import (
    build_system,
    build_trainer,
    configure_cpu_allocator,
    log_config,
    tested_checkpoint,
)
from fusionvo.config_checks import ConfigError, check_overrides, validate_config
from fusionvo.run_record import (
    RunRecord,
    completed_record,
    interrupted_checkpoint,
    prepare_resume,
    print_results,
)
from fusionvo.utils.cli import is_multirun, is_rank_zero, run_hydra_app, run_job
from fusionvo.utils.dashboards import job_hparams, log_study_summary  # also registers ${study_group:}
from fusionvo.utils.loggers import close_wandb, finish_loggers

log = logging.getLogger("fusionvo.train")


def train(cfg: DictConfig, resume_from: Path | None = None) -> RunRecord:
    """Fit, test and write the run directory; returns the run's ``metrics.json`` record.

    Args:
        cfg: a composed ``conf/train.yaml`` (``paths.output_dir`` is the run directory).
        resume_from: the ``last.ckpt`` of this config's fit killed in flight in the run directory
            (:func:`~fusionvo.run_record.interrupted_checkpoint`): the fit goes on from it.
    """
    import lightning.pytorch as pl
    from hydra.utils import instantiate

    from fusionvo.callbacks import stop_on_signal
    from fusionvo.checkpoint import check_run_checkpoint
    from fusionvo.utils.run_files import write_resolved_config

    if cfg.get("ckpt_path"):  # one line for a file Lightning cannot load, before anything is built
        check_run_checkpoint(cfg.ckpt_path, fusion=cfg.fusion.name, resume=bool(cfg.get("train", True)))
    run_dir = Path(cfg.paths.output_dir)
    resumed_step = None if resume_from is None else prepare_resume(run_dir, resume_from, keep_curve=is_rank_zero())
    configure_cpu_allocator(cfg)
    pl.seed_everything(cfg.seed, workers=True)
    datamodule = instantiate(cfg.data)
    system = build_system(cfg)
    trainer = build_trainer(cfg)  # with the configured callbacks and loggers
    log_config(trainer, cfg)
    if trainer.is_global_zero:
        write_resolved_config(run_dir, cfg)

    record = RunRecord.of_config(
        cfg, val_is_test=bool(getattr(datamodule, "val_is_test", False)), train_seconds=0.0,
        checkpoint=cfg.get("ckpt_path"), depth_source=str(cfg.fusion.get("depth_source", "predicted")),
        depth_init=cfg.model.get("depth_init"), pose_init=cfg.model.get("pose_init"),
    )
    if cfg.get("train", True):
        started, data_before = time.perf_counter(), getattr(datamodule, "data_seconds", 0.0)
        with stop_on_signal(trainer):  # Ctrl-C / SIGTERM: TrainingInterrupted, last.ckpt written at the stop
            trainer.fit(system, datamodule=datamodule, ckpt_path=resume_from or cfg.get("ckpt_path"))
        record.add_fit(cfg.trainer, int(trainer.global_step), time.perf_counter() - started, resumed_step,
                       data_seconds=getattr(datamodule, "data_seconds", 0.0) - data_before)
        record.checkpoint = tested_checkpoint(trainer)
    record.best_val = system.best_val
    if cfg.get("test", True):
        if record.checkpoint is None:
            log.warning("no checkpoint was written (callbacks off?): testing the weights in memory")
        trainer.test(system, datamodule=datamodule, ckpt_path=record.checkpoint)
        record.add_test(system, datamodule)
    if trainer.is_global_zero:
        record.write(run_dir)
        print_results(record)
        log_study_summary(trainer.loggers, job_hparams(cfg), record.to_dict(), step=trainer.global_step)
    finish_loggers(trainer.loggers)
    return record


def _record_failure(cfg: DictConfig, err: BaseException) -> None:
    close_wandb(exit_code=1)
    if is_rank_zero():
        try:
            RunRecord.failed(cfg, err).write(cfg.paths.output_dir)
        except Exception as write_err:  # noqa: BLE001 - e.g. paths.output_dir itself is broken
            if not isinstance(err, ConfigError):  # a config that does not resolve cannot be hashed: its one line says it
                log.error("could not write metrics.json: %s", write_err)


def run(cfg: DictConfig) -> float:
    """The Hydra task function's body: :func:`train` (or the kept record of ``skip_completed``) under the
    error policy of the module docstring; returns the sweeper's objective (NaN for a failed job)."""
    from fusionvo.callbacks import NonFiniteLossError
    from fusionvo.utils.logs import route_lightning_logs

    route_lightning_logs()

    def job() -> RunRecord:
        validate_config(cfg)
        kept = completed_record(cfg)
        if kept is None:
            return train(cfg, resume_from=interrupted_checkpoint(cfg))
        log.info("skip_completed: %s already holds this job's %s result: kept, not trained again",
                 cfg.paths.output_dir, kept.status)
        return kept

    record = run_job(job, on_failure=lambda err: _record_failure(cfg, err), usage_errors=(ConfigError,),
                     failures=(NonFiniteLossError,), keep_going=is_multirun(), debug=cfg.get("debug", False),
                     prog="fusionvo.train", logger=log)
    return float("nan") if record is None else record.objective(cfg.optimized_metric)


def task(cfg: DictConfig) -> float:
    """The Hydra task function (Hydra names the job, and its log file ``train.log``, after this module)."""
    return run(cfg)


def main(argv: list[str] | None = None) -> None:
    """``python -m fusionvo.train ARGS`` in this process (``argv``: ARGS, None: ``sys.argv[1:]``): our
    config-group overrides checked first (one line, exit code 2), then Hydra; a failure ends in
    ``SystemExit`` with the code of :mod:`fusionvo.utils.cli`."""
    run_hydra_app(task, "train", argv, prog="fusionvo.train", before=check_overrides)


def cli() -> None:
    """Entry point of ``python -m fusionvo.train``."""
    main()


if __name__ == "__main__":
    cli()
