"""A job's place in its study, for the dashboards: its swept keys and final test metrics.

At the end of a run :func:`log_study_summary` hands every logger the job's hyper-parameters
(:func:`job_hparams`: the Hydra task overrides of the job, plus ``fusion.name``, ``variant_name``,
``seed`` and ``experiment_name``) and its final test metrics (:func:`final_metrics`):

- TensorBoard: one HParams entry per job (``TensorBoardLogger.log_hyperparams(params, metrics)``
  writes the hparams plugin's experiment summaries and the metrics as scalars), so a
  multirun's jobs are compared in the HParams view of ``tensorboard --logdir <sweep_dir>``.
- Weights & Biases: ``config["swept"] = {key: value}`` and the metrics in the run summary. Runs are
  grouped by study: ``conf/logger/wandb.yaml`` sets ``group: ${study_group:...}`` (:func:`study_group`).

Importing this module registers the ``${study_group:...}`` resolver.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

log = logging.getLogger(__name__)

# task overrides that locate things rather than choose a variant: never hyper-parameters
PATH_KEYS = ("hydra", "paths", "data.root", "ckpt_path", "model.depth_init")


def study_group(name: Any, mode: Any = None, sweep_dir: Any = None) -> str:
    """The wandb group of a run: ``name`` alone for a single run; in a multirun ``<name>-<sweep dir name>``
    (by default the sweep's start time, ``fusion_study-2024-05-01_12-00-00``), so two studies never merge.

    Args:
        name: the study's name (``experiment_name``).
        mode: Hydra's run mode (``${hydra:mode}``: a ``RunMode`` or its name; None outside Hydra).
        sweep_dir: ``${hydra:sweep.dir}``.
    """
    if mode is not None and str(mode).rsplit(".", 1)[-1] == "MULTIRUN" and sweep_dir:
        return f"{name}-{Path(str(sweep_dir)).name}"
    return str(name)


def register_resolvers() -> None:
    """``${study_group:name,mode,sweep_dir}`` (see :func:`study_group`); idempotent."""
    if not OmegaConf.has_resolver("study_group"):
        OmegaConf.register_new_resolver("study_group", study_group)


register_resolvers()


def _is_path_like(key: str, value: Any) -> bool:
    if any(key == k or key.startswith((f"{k}.", f"{k}/")) for k in PATH_KEYS):
        return True
    return isinstance(value, str) and value.startswith(("/", "~"))


def parse_task_overrides(overrides: Sequence[str]) -> dict[str, Any]:
    """``key=value`` overrides as ``{key: value}``, value as a dashboard scalar (bool/int/float/str).

    Hydra's override grammar is used (``+key=``, ``key@pkg=``, quoting); deletions (``~key``) and
    path-like overrides (:data:`PATH_KEYS`, absolute or home paths) are left out; lists, dicts and
    null keep their override text (``debug_nan_steps=[0]`` → ``"[0]"``). A repeated key keeps its last value.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    swept: dict[str, Any] = {}
    for override in OverridesParser.create().parse_overrides(list(overrides)):
        if override.is_delete():
            continue
        key = override.key_or_group + (f"@{override.package}" if override.package else "")
        value = override.value()
        if not isinstance(value, (bool, int, float, str)):
            value = override.get_value_element_as_str()
        if _is_path_like(key, value):
            continue
        swept[key] = value
    return swept


def task_overrides() -> list[str]:
    """The running Hydra job's task overrides (``hydra.overrides.task``); [] outside Hydra."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return []
    return list(HydraConfig.get().overrides.task)


def job_hparams(cfg: DictConfig, overrides: Sequence[str] | None = None) -> dict[str, Any]:
    """What tells this job apart in its study: ``fusion.name``, ``variant_name``, ``seed``,
    ``experiment_name`` and the job's task overrides (default: :func:`task_overrides`)."""
    fusion = cfg.get("fusion")
    base = {
        "fusion.name": fusion.get("name") if fusion is not None else None,
        "variant_name": cfg.get("variant_name"),
        "seed": cfg.get("seed"),
        "experiment_name": cfg.get("experiment_name"),
    }
    params = {k: v for k, v in base.items() if v is not None}
    params.update(parse_task_overrides(task_overrides() if overrides is None else overrides))
    return params


def final_metrics(payload: Mapping[str, Any]) -> dict[str, float]:
    """The test metrics of a ``metrics.json`` payload under the tags the system logs them with:
    ``test/<key>_avg`` (odometry average), ``test/depth/<key>``, ``test/exchange_mean``. {} without a test."""
    metrics: dict[str, float] = {}
    average = (payload.get("test") or {}).get("average") or {}
    metrics.update({f"test/{k}_avg": v for k, v in average.items()})
    metrics.update({f"test/depth/{k}": v for k, v in (payload.get("test_depth") or {}).items()})
    exchange = payload.get("exchange") or {}
    if exchange.get("mean_exchangeable") is not None:
        metrics["test/exchange_mean"] = exchange["mean_exchangeable"]
    return {k: float(v) for k, v in metrics.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def log_study_summary(loggers: Iterable[Any], swept: Mapping[str, Any], payload: Mapping[str, Any],
                      step: int | None = None) -> None:
    """Give each logger the job's hyper-parameters and final test metrics (call once, on rank zero,
    before the loggers are finalised). A dashboard that fails is logged as a warning, never raised:
    the run itself is done and recorded by then."""
    from lightning.pytorch.loggers import TensorBoardLogger, WandbLogger

    metrics = final_metrics(payload)
    params = dict(swept)
    for logger in loggers:
        try:
            if isinstance(logger, TensorBoardLogger) and metrics:
                # with metrics, Lightning writes the hparams plugin summaries (one HParams session)
                logger.log_hyperparams(params, metrics=metrics, step=step)
            elif isinstance(logger, WandbLogger):
                logger.log_hyperparams({"swept": params})
                if metrics:
                    logger.experiment.summary.update(metrics)
        except Exception as err:  # noqa: BLE001 - a dashboard must not fail a finished run
            log.warning("could not log the study summary to %s: %s: %s", type(logger).__name__,
                        type(err).__name__, err)
