"""``python -m fusionvo.train``: train one fusion variant, test it, write the run directory.

    python -m fusionvo.train                                  # mlf on the embedded synthetic set
    python -m fusionvo.train fusion=rgb trainer=cpu logger=many
    python -m fusionvo.train experiment=paper_kitti data.root=/data/kitti_odometry
    python -m fusionvo.train -m experiment=fusion_study seed=0,1,2
    python -m fusionvo.train ckpt_path=<run>/checkpoints/last.ckpt     # resume exactly
    python -m fusionvo.train train=false ckpt_path=<run>/checkpoints/best.ckpt   # test only

The run directory (docs/architecture.md, "Run directory"): ``.hydra/`` (Hydra's composed config),
``config.yaml`` (the same, resolved), ``checkpoints/{best,last}.ckpt``, ``trajectories/NN.txt``,
``plots/*.png``, ``metrics.json``, and the loggers' folders (``csv/``, ``tensorboard/``, ``wandb/``).

Errors: a bad configuration prints one ``error: ...`` line and exits with code 2; a failed run
exits non-zero after writing ``metrics.json`` with ``"status": "failed"``. In a multirun a failed
job is recorded the same way and returns NaN, and the other jobs go on.
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf

from fusionvo.utils.cli import CONF_DIR
from fusionvo.utils.dashboards import job_hparams, log_study_summary  # also registers ${study_group:}

log = logging.getLogger("fusionvo.train")

# config groups of conf/ whose options are files (checked before Hydra composes, see check_overrides)
OPTION_GROUPS = ("data", "fusion", "model", "trainer", "logger", "callbacks", "paths", "variant", "experiment",
                 "hparams_search", "hydra/launcher")
PLUGIN_OPTIONS = {"hydra/launcher": {"basic", "submitit_local", "submitit_slurm"}}


class ConfigError(ValueError):
    """A configuration value fusionvo.train cannot run with (reported as one line, exit code 2)."""


# ----------------------------------------------------------------------------- validation


def _group_options(group: str) -> list[str]:
    folder = CONF_DIR / group
    return sorted(p.stem for p in folder.glob("*.yaml")) if folder.is_dir() else []


def check_overrides(overrides: Sequence[str]) -> None:
    """Reject unknown options of our config groups (``fusion=foo``) with a one-line message.

    Hydra's own message is several lines and a hint about HYDRA_FULL_ERROR; this runs before it.
    Sweep values (``fusion=rgb,mlf``) are checked one by one; sweep functions are left to Hydra.

    Raises:
        ConfigError: naming the group, the bad value and the valid options.
    """
    for item in overrides:
        if item.startswith("-") or "=" not in item:
            continue
        key, value = item.split("=", 1)
        key = key.lstrip("+~")
        if key not in OPTION_GROUPS or any(c in value for c in "()[]{}$*"):
            continue
        options = set(_group_options(key)) | PLUGIN_OPTIONS.get(key, set())
        for choice in (v.strip() for v in value.split(",")):
            if choice in ("", "null") or choice in options:
                continue
            raise ConfigError(
                f"unknown {key} option {choice!r} in override {item!r}: choose one of "
                f"{', '.join(sorted(options))} (conf/{key}/)"
            )


def _is_multiple_of_32(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value > 0 and value % 32 == 0


def validate_config(cfg: DictConfig) -> None:
    """Check what would otherwise fail late (or silently) before anything is built.

    Raises:
        ConfigError: one line naming the key, the value and what is expected.
    """
    from fusionvo.models import POSE_NETS

    for key in ("data", "fusion", "model", "trainer"):
        if key not in cfg or cfg[key] is None:
            raise ConfigError(f"config has no '{key}' section (is conf/train.yaml's defaults list intact?)")
    name = cfg.fusion.get("name")
    if name not in POSE_NETS:
        raise ConfigError(f"fusion.name={name!r}: expected one of {', '.join(sorted(POSE_NETS))}")
    for key in ("height", "width"):
        value = cfg.data.get(key)
        if not _is_multiple_of_32(value):
            raise ConfigError(f"data.{key}={value!r}: expected a positive multiple of 32 (the networks need it)")
    if cfg.data.get("synthetic") is None:
        if OmegaConf.is_missing(cfg.data, "root"):
            raise ConfigError(
                "data.root is not set: point it at a KITTI odometry root holding sequences/ and poses/ "
                "(e.g. data.root=/data/kitti_odometry)"
            )
        root = cfg.data.get("root")
        if root is None or not Path(str(root)).expanduser().is_dir():
            raise ConfigError(
                f"data.root={root!r}: not a directory; point it at a KITTI odometry root holding "
                f"sequences/ and poses/ (e.g. data.root=/data/kitti_odometry)"
            )
    interval = cfg.model.get("scheduler_interval", "epoch")
    if interval not in ("epoch", "step"):
        raise ConfigError(f"model.scheduler_interval={interval!r}: expected 'epoch' or 'step'")
    for split in ("val", "test"):
        limit = cfg.trainer.get(f"limit_{split}_batches")
        whole = limit is None or (isinstance(limit, float) and limit == 1.0)
        off = split == "val" and limit in (0, 0.0) and not isinstance(limit, bool)
        if not (whole or off):
            raise ConfigError(
                f"trainer.limit_{split}_batches={limit!r}: odometry needs every pair of a sequence; "
                f"leave it unset (or 0 to switch validation off)"
            )
    depth_source = cfg.fusion.get("depth_source", "predicted")
    if depth_source not in ("predicted", "ground_truth"):
        raise ConfigError(f"fusion.depth_source={depth_source!r}: expected 'predicted' or 'ground_truth'")
    if depth_source == "ground_truth" and not cfg.data.get("train_depth", False):
        raise ConfigError(
            "fusion.depth_source=ground_truth feeds the pose net the true depth: set data.train_depth=true too "
            "(the data needs depth/ maps)"
        )
    depth_init = cfg.model.get("depth_init")
    if depth_init is not None and not Path(str(depth_init)).is_file():
        raise ConfigError(f"model.depth_init={depth_init!r}: no such checkpoint file")
    ckpt_path = cfg.get("ckpt_path")
    if ckpt_path is not None and not Path(str(ckpt_path)).is_file():
        raise ConfigError(f"ckpt_path={ckpt_path!r}: no such checkpoint file")
    if not cfg.get("train", True) and ckpt_path is None:
        raise ConfigError("train=false needs ckpt_path=<checkpoint to test>")
    if not isinstance(cfg.get("seed"), int):
        raise ConfigError(f"seed={cfg.get('seed')!r}: expected an integer")
    _check_distributed_sweep(cfg)
    if cfg.get("optimized_metric") not in ("t_rel", "r_rel", "ate_rmse", "rpe_trans", "rpe_rot"):
        raise ConfigError(
            f"optimized_metric={cfg.get('optimized_metric')!r}: expected one of t_rel, r_rel, ate_rmse, "
            f"rpe_trans, rpe_rot"
        )


def _num_processes(trainer_cfg: DictConfig) -> int:
    devices = trainer_cfg.get("devices", 1)
    per_node = len(devices) if OmegaConf.is_list(devices) else (int(devices) if str(devices).isdigit() else 1)
    return per_node * int(trainer_cfg.get("num_nodes", 1) or 1)


def _check_distributed_sweep(cfg: DictConfig) -> None:
    """DDP inside a local multirun would relaunch the whole sweep once per rank (Lightning re-executes
    the command line); on SLURM the ranks are SLURM tasks instead, which works."""
    from hydra.core.hydra_config import HydraConfig

    if not _is_multirun() or _num_processes(cfg.trainer) <= 1:
        return
    launcher = HydraConfig.get().runtime.choices.get("hydra/launcher")
    if launcher not in ("slurm", "submitit_slurm"):
        raise ConfigError(
            f"trainer.devices={cfg.trainer.get('devices')} (num_nodes={cfg.trainer.get('num_nodes', 1)}) in a multirun "
            f"with hydra/launcher={launcher}: Lightning would relaunch the whole sweep per rank; run multi-device "
            f"jobs one at a time or sweep with hydra/launcher=slurm (tasks_per_node = devices)"
        )


# ----------------------------------------------------------------------------- building


def _kwargs_of(node: DictConfig, drop: Sequence[str] = ("_target_", "_partial_")) -> dict[str, Any]:
    kwargs = OmegaConf.to_container(node, resolve=True)
    assert isinstance(kwargs, dict)
    return {k: v for k, v in kwargs.items() if k not in drop}


def checkpoint_meta(cfg: DictConfig) -> dict[str, Any]:
    """The ``checkpoint["fusionvo"]`` meta that rebuilds both nets without Hydra."""
    from fusionvo.checkpoint import build_checkpoint_meta

    pose_kwargs = _kwargs_of(cfg.fusion.pose_net, drop=("_target_", "_partial_", "name"))
    return build_checkpoint_meta(
        pose_name=cfg.fusion.name,
        pose_kwargs=pose_kwargs,
        depth_kwargs=_kwargs_of(cfg.model.depth_net),
        image_size=[int(cfg.data.height), int(cfg.data.width)],
        min_depth=float(cfg.model.min_depth),
        max_depth=float(cfg.model.max_depth),
        depth_source=str(cfg.fusion.get("depth_source", "predicted")),
    )


def build_system(cfg: DictConfig, run_dir: str | Path | None = None):
    """The :class:`~fusionvo.system.FusionVOSystem` of a composed config: ``cfg.model`` instantiated by Hydra
    (nets, loss, optimiser and scheduler nested), plus the run directory and the checkpoint meta."""
    from hydra.utils import instantiate

    # _convert_="all": plain lists and dicts, never OmegaConf containers, reach the module (its
    # hyper-parameters are saved in every checkpoint, which torch.load(weights_only=True) must read)
    try:
        return instantiate(cfg.model, _convert_="all", run_dir=run_dir, checkpoint_meta=checkpoint_meta(cfg))
    except Exception as err:  # Hydra wraps the constructor's error: raise that one (one line for the user)
        raise _root_cause(err) from None


def _instantiate_all(section: DictConfig | None, what: str) -> list[Any]:
    from hydra.utils import instantiate

    objects = []
    for key, node in (section or {}).items():
        if isinstance(node, DictConfig) and "_target_" in node:
            log.debug("instantiating %s %s <%s>", what, key, node._target_)
            objects.append(instantiate(node))
    return objects


def build_trainer(cfg: DictConfig):
    """The Lightning Trainer with the configured callbacks and loggers."""
    from hydra.utils import instantiate
    from lightning.pytorch.callbacks import ProgressBar

    callbacks = _instantiate_all(cfg.get("callbacks"), "callback")
    if not cfg.trainer.get("enable_progress_bar", True):
        # trainer.enable_progress_bar=false means "no bar": drop the configured one rather than
        # letting Lightning reject the combination.
        callbacks = [c for c in callbacks if not isinstance(c, ProgressBar)]
    loggers = _instantiate_all(cfg.get("logger"), "logger")
    return instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)


def _log_config(trainer: Any, cfg: DictConfig) -> None:
    config = OmegaConf.to_container(cfg, resolve=True)
    for logger in trainer.loggers:
        logger.log_hyperparams(config)


def _best_checkpoint(trainer: Any) -> str | None:
    from lightning.pytorch.callbacks import ModelCheckpoint

    from fusionvo.callbacks import LastCheckpoint

    for callback in trainer.callbacks:
        if isinstance(callback, ModelCheckpoint) and not isinstance(callback, LastCheckpoint):
            if callback.best_model_path and Path(callback.best_model_path).is_file():
                return callback.best_model_path
    return None


def _last_checkpoint(trainer: Any) -> str | None:
    from fusionvo.callbacks import LastCheckpoint

    for callback in trainer.callbacks:
        if isinstance(callback, LastCheckpoint) and callback.best_model_path:
            if Path(callback.best_model_path).is_file():
                return callback.best_model_path
    return None


# ----------------------------------------------------------------------------- the job


def _is_multirun() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def _is_rank_zero() -> bool:
    return all(int(os.environ.get(var, "0")) == 0 for var in ("RANK", "LOCAL_RANK", "NODE_RANK"))


def _summary_header(cfg: DictConfig) -> dict[str, Any]:
    from fusionvo.utils.provenance import config_hash, provenance

    return {
        "fusion": cfg.fusion.get("name") if cfg.get("fusion") else None,
        "variant": cfg.get("variant_name"),
        "seed": cfg.get("seed"),
        "experiment": cfg.get("experiment_name"),
        "config_hash": config_hash(cfg),
        "provenance": provenance(),
    }


def completed_record(cfg: DictConfig) -> dict[str, Any] | None:
    """``skip_completed``: the run dir's ``metrics.json`` when it records this very config as done.

    Done means status ``ok``, or ``failed`` while ``skip_failed`` is on (a failed job is retried
    only on request); a record of another config, or none (a job killed in flight), means: run it.
    """
    from fusionvo.utils.provenance import config_hash
    from fusionvo.utils.run_files import METRICS_FILE

    path = Path(cfg.paths.output_dir) / METRICS_FILE
    if not cfg.get("skip_completed", False) or not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    done = {"ok", "failed"} if cfg.get("skip_failed", True) else {"ok"}
    if not isinstance(record, dict) or record.get("status") not in done or record.get("config_hash") != config_hash(cfg):
        return None
    return record


def configure_cpu_allocator(cfg: DictConfig) -> None:
    """``tune_cpu_allocator: true``: glibc keeps freed memory (~2 GB) and serves big blocks from the heap."""
    if cfg.get("tune_cpu_allocator", False):
        from fusionvo.models import tune_cpu_allocator

        if not tune_cpu_allocator(max_cached_bytes=(1 << 31) - 1, heap_only=True):
            log.info("tune_cpu_allocator: no glibc here, the allocator is left as it is")


def train(cfg: DictConfig) -> dict[str, Any]:
    """Fit, test and write the run directory; returns the ``metrics.json`` payload.

    Args:
        cfg: a composed ``conf/train.yaml`` (``paths.output_dir`` is the run directory).
    """
    import lightning.pytorch as pl
    from hydra.utils import instantiate

    from fusionvo.utils.run_files import (
        straight_motion_baseline,
        straight_motion_conditions,
        write_metrics_json,
    )

    run_dir = Path(cfg.paths.output_dir)
    configure_cpu_allocator(cfg)
    pl.seed_everything(cfg.seed, workers=True)
    datamodule = instantiate(cfg.data)
    system = build_system(cfg, run_dir=run_dir)
    trainer = build_trainer(cfg)
    _log_config(trainer, cfg)
    if trainer.is_global_zero:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))

    train_seconds = 0.0
    test_ckpt = cfg.get("ckpt_path")
    if cfg.get("train", True):
        started = time.perf_counter()
        trainer.fit(system, datamodule=datamodule, ckpt_path=cfg.get("ckpt_path"))
        train_seconds = time.perf_counter() - started
        test_ckpt = _best_checkpoint(trainer) or _last_checkpoint(trainer)
    payload: dict[str, Any] = {
        **_summary_header(cfg),
        "status": "ok",
        "error": None,
        "val_is_test": bool(getattr(datamodule, "val_is_test", False)),
        "test": None,
        "baseline_straight": None,
        "best_val": system.best_val,
        "train_seconds": train_seconds,
        "checkpoint": test_ckpt,
        "depth_source": str(cfg.fusion.get("depth_source", "predicted")),
        "depth_init": cfg.model.get("depth_init"),
        "exchange": None,
    }
    if cfg.get("test", True):
        if test_ckpt is None:
            log.warning("no checkpoint was written (callbacks off?): testing the weights in memory")
        trainer.test(system, datamodule=datamodule, ckpt_path=test_ckpt)
        payload["test"] = system.test_results
        payload["exchange"] = system.test_exchange
        if system.test_depth_results is not None:
            payload["test_depth"] = system.test_depth_results
        payload["baseline_straight"] = straight_motion_baseline(
            datamodule.gt_poses("test"), alignment=system.hparams.alignment
        )
        payload["test_conditions"] = system.test_conditions
        payload["baseline_straight_conditions"] = straight_motion_conditions(
            datamodule.gt_poses("test"), datamodule.frame_conditions("test"), alignment=system.hparams.alignment
        )
    if trainer.is_global_zero:
        write_metrics_json(run_dir, payload)
        print_results(payload)
        log_study_summary(trainer.loggers, job_hparams(cfg), payload, step=trainer.global_step)
    _finish_loggers(trainer)
    return payload


def _finish_loggers(trainer: Any) -> None:
    """Close what would leak into the next job of a multirun (wandb's run, open files)."""
    from lightning.pytorch.loggers import WandbLogger

    for logger in trainer.loggers:
        logger.finalize("success")
        if isinstance(logger, WandbLogger):
            _close_wandb(exit_code=0)


def print_results(payload: dict[str, Any]) -> None:
    """The test metrics per sequence, their average and the straight-motion baseline (rich table)."""
    from rich.console import Console
    from rich.table import Table

    test = payload.get("test")
    if not test:
        return
    keys = ("ate_rmse", "t_rel", "r_rel", "rpe_trans", "rpe_rot")
    table = Table(title=f"{payload.get('fusion')} (seed {payload.get('seed')}): test odometry")
    table.add_column("sequence")
    for key, unit in zip(keys, ("m", "%", "deg/100m", "m", "deg")):
        table.add_column(f"{key} ({unit})", justify="right")

    def cells(metrics: dict[str, float]) -> list[str]:
        return [f"{metrics[k]:.3f}" if metrics.get(k) is not None and math.isfinite(metrics[k]) else "n/a"
                for k in keys]

    for seq, metrics in test.items():
        table.add_row(seq, *cells(metrics), style="bold" if seq == "average" else None)
    baseline = payload.get("baseline_straight")
    if baseline:
        table.add_row("straight motion (avg)", *cells(baseline["average"]), style="dim")
    Console(stderr=False).print(table)


def failure_payload(cfg: DictConfig, err: BaseException) -> dict[str, Any]:
    """``metrics.json`` of a failed job: status, the error, and nothing measured."""
    return {
        **_summary_header(cfg),
        "status": "failed",
        "error": f"{type(err).__name__}: {err}",
        "test": None,
        "baseline_straight": None,
        "best_val": None,
        "train_seconds": None,
    }


def objective(payload: dict[str, Any], key: str) -> float:
    """The sweeper's value: the best validation average of ``key``, else the test average."""
    for source in (payload.get("best_val"), payload.get("test")):
        if source and source.get("average") and source["average"].get(key) is not None:
            return float(source["average"][key])
    return float("nan")


def _root_cause(err: BaseException) -> BaseException:
    """The error a net/datamodule constructor raised, not Hydra's InstantiationException around it."""
    from hydra.errors import InstantiationException

    while isinstance(err, InstantiationException) and err.__cause__ is not None:
        err = err.__cause__
    return err


def _close_wandb(exit_code: int = 1) -> None:
    """End the open wandb run and wait until its record is on disk.

    ``wandb.finish`` returns once the wandb service has acknowledged the run's exit, but the service
    process may still hold the offline ``run-*.wandb`` record unwritten (seen: only its 7-byte header
    when the job returned). ``wandb.teardown`` shuts the service down and waits for it, so the record is
    complete when a job ends; the next job of a multirun starts a service of its own.
    """
    wandb = sys.modules.get("wandb")
    if wandb is None:
        return
    if getattr(wandb, "run", None) is not None:
        wandb.finish(exit_code=exit_code)
    wandb.teardown()


def run(cfg: DictConfig) -> float:
    """The Hydra task function's body: :func:`train` with the error policy of the module docstring."""
    from fusionvo.callbacks import NonFiniteLossError
    from fusionvo.utils.logs import route_lightning_logs
    from fusionvo.utils.run_files import write_metrics_json

    route_lightning_logs()
    multirun = _is_multirun()
    try:
        validate_config(cfg)
        kept = completed_record(cfg)
        if kept is not None:
            log.info("skip_completed: %s already holds this job's %s result: kept, not trained again",
                     cfg.paths.output_dir, kept["status"])
            return objective(kept, cfg.optimized_metric)
        payload = train(cfg)
    except Exception as raised:  # every failure is recorded; a multirun goes on with its next job
        err = _root_cause(raised)
        _close_wandb()
        if _is_rank_zero():
            try:
                write_metrics_json(Path(cfg.paths.output_dir), failure_payload(cfg, err))
            except Exception as write_err:  # e.g. paths.output_dir itself is broken
                log.error("could not write metrics.json: %s", write_err)
        expected = isinstance(err, (ValueError, FileNotFoundError, NonFiniteLossError))
        log.error("job failed: %s: %s", type(err).__name__, err, exc_info=not isinstance(err, ConfigError))
        if multirun:
            return float("nan")
        print(f"error: {err}", file=sys.stderr)
        if isinstance(err, ConfigError):
            sys.exit(2)
        if expected:
            sys.exit(1)
        raise err from None
    return objective(payload, cfg.optimized_metric)


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="train")
def main(cfg: DictConfig) -> float:
    return run(cfg)


def cli() -> None:
    """Entry point: check our config-group overrides, then hand over to Hydra."""
    try:
        check_overrides(sys.argv[1:])
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    main()


if __name__ == "__main__":
    cli()
