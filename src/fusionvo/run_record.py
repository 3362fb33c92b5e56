"""The run record: what a training job's ``metrics.json`` holds (docs/architecture.md, "Run directory").

:class:`RunRecord` is built by ``fusionvo.train`` (:meth:`RunRecord.of_config`, then the fit and test
results), or for a failed job by :meth:`RunRecord.failed`; :func:`completed_record` reads it back for
``skip_completed``, :func:`interrupted_checkpoint` finds what a job killed in flight left for
``resume_interrupted``. :func:`print_results` shows its test metrics.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from fusionvo.utils.run_files import METRICS_FILE, json_safe, write_metrics_json

log = logging.getLogger("fusionvo.train")  # the run's own log: train.log and the console
# keys of a finished job's record that are left out when there is nothing to say (no depth GT, no test)
OPTIONAL_KEYS = ("test_depth", "test_conditions", "baseline_straight_conditions")
# a failed job's record: the header, the error, and nothing measured
FAILED_KEYS = ("fusion", "variant", "seed", "experiment", "config_hash", "provenance", "status", "error",
               "test", "baseline_straight", "best_val", "train_seconds")


@dataclass
class RunRecord:
    """One job's ``metrics.json``; the field order is the file's key order. Metrics blocks are
    ``{"09": {t_rel, r_rel, ate_rmse, rpe_trans, rpe_rot}, ..., "average": {...}}``."""

    fusion: str | None = None
    variant: str | None = None
    seed: int | None = None
    experiment: str | None = None
    config_hash: str | None = None
    provenance: dict[str, Any] | None = None
    status: str = "ok"  # "ok" | "failed"
    error: str | None = None  # "<ExceptionType>: <message>" of a failed job
    val_is_test: bool = False
    test: dict[str, Any] | None = None
    baseline_straight: dict[str, Any] | None = None
    best_val: dict[str, Any] | None = None  # {"average", "sequences", "epoch", "step"}
    train_seconds: float | None = None  # wall time of the fit without data_seconds (validations included)
    data_seconds: float | None = None  # of the fit's wall time: data generation, checks and caching
    train_steps: int | None = None  # optimiser steps when the fit ended
    cut_short: str | None = None  # why it ended before trainer.max_steps (cut_short_note), else None
    resumed_from_step: int | None = None  # resume_interrupted: the step of the last.ckpt the fit went on from
    checkpoint: str | None = None  # the checkpoint the test stage used
    depth_source: str | None = None
    depth_init: str | None = None
    pose_init: str | None = None  # the checkpoint whose RGB pose net started the pose net
    exchange: dict[str, Any] | None = None
    test_depth: dict[str, Any] | None = None
    test_conditions: dict[str, Any] | None = None
    baseline_straight_conditions: dict[str, Any] | None = None

    @classmethod
    def of_config(cls, cfg: DictConfig, **values: Any) -> RunRecord:
        """The record of a job of ``cfg``: what it is (fusion, variant, seed, study, config hash, provenance)."""
        from fusionvo.utils.provenance import config_hash, provenance

        made = provenance()
        if cfg.get("trainer") is not None:  # the precision beside the CPU: what decides the step's numbers
            made["hardware"]["precision"] = str(cfg.trainer.get("precision"))
        return cls(fusion=cfg.fusion.get("name") if cfg.get("fusion") else None, variant=cfg.get("variant_name"),
                   seed=cfg.get("seed"), experiment=cfg.get("experiment_name"), config_hash=config_hash(cfg),
                   provenance=made, **values)

    @classmethod
    def failed(cls, cfg: DictConfig, err: BaseException) -> RunRecord:
        """A failed job's record: status, the error, and nothing measured."""
        return cls.of_config(cfg, status="failed", error=f"{type(err).__name__}: {err}")

    def add_test(self, system: Any, datamodule: Any) -> None:
        """The test stage's results (after ``trainer.test``) and the straight-motion baselines of its sequences."""
        from fusionvo.utils.run_files import straight_motion_baseline, straight_motion_conditions

        alignment = system.hparams.alignment
        self.test, self.exchange = system.test_results, system.test_exchange
        self.test_depth, self.test_conditions = system.test_depth_results, system.test_conditions
        gt_poses = datamodule.gt_poses("test")
        if not gt_poses:  # a user's own video without ground truth: nothing to compare with
            return
        self.baseline_straight = straight_motion_baseline(gt_poses, alignment=alignment)
        self.baseline_straight_conditions = straight_motion_conditions(
            gt_poses, datamodule.frame_conditions("test"), alignment=alignment
        )

    def objective(self, key: str) -> float:
        """The sweeper's value: the best validation average of ``key``, else the test average, else NaN."""
        for source in (self.best_val, self.test):
            if source and source.get("average") and source["average"].get(key) is not None:
                return float(source["average"][key])
        return float("nan")

    def to_dict(self) -> dict[str, Any]:
        """The ``metrics.json`` layout with the values as they are (NaN kept)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        if self.status == "failed":
            return {k: v for k, v in values.items() if k in FAILED_KEYS}
        return {k: v for k, v in values.items() if not (k in OPTIONAL_KEYS and v is None)}

    def to_json(self) -> dict[str, Any]:
        """:meth:`to_dict` as JSON can hold it (NaN and Inf as null, NumPy scalars as numbers)."""
        return json_safe(self.to_dict())

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> RunRecord:
        """The record of a parsed ``metrics.json`` (keys it does not know are ignored, missing ones are None)."""
        if not isinstance(data, Mapping):
            raise ValueError(f"a run record is a JSON object, got {type(data).__name__}")
        return cls(**{f.name: data[f.name] for f in fields(cls) if f.name in data})

    def add_fit(self, trainer_cfg: Mapping[str, Any], steps: int, seconds: float, resumed_from_step: int | None,
                data_seconds: float = 0.0) -> None:
        """The fit's figures; a fit that ended before ``trainer.max_steps`` says so (a warning, ``cut_short``).

        ``seconds`` is the fit's wall time, ``data_seconds`` the part of it the datamodule spent preparing
        (a fresh clone's data generation runs inside ``fit``): ``train_seconds`` is the difference.
        """
        self.train_seconds, self.data_seconds = seconds - data_seconds, data_seconds
        self.train_steps, self.resumed_from_step = steps, resumed_from_step
        self.cut_short = cut_short_note(trainer_cfg, steps)
        if self.cut_short:
            log.warning(self.cut_short)

    def write(self, run_dir: str | Path) -> Path:
        """Write ``<run_dir>/metrics.json`` (atomically)."""
        return write_metrics_json(run_dir, self.to_dict())


def cut_short_note(trainer_cfg: Mapping[str, Any], steps: int) -> str | None:
    """One line when a fit ended at ``steps`` before ``trainer.max_steps`` (by ``trainer.max_time`` when set):
    such a run trained less than its config says and is not comparable with the full ones."""
    max_steps = int(trainer_cfg.get("max_steps") or -1)
    if max_steps <= 0 or steps >= max_steps:
        return None
    max_time = trainer_cfg.get("max_time")
    cause = f" (trainer.max_time={max_time})" if max_time else ""
    return (f"training stopped at step {steps} of trainer.max_steps={max_steps}{cause}: "
            f"{100 * steps / max_steps:.0f} % of the step budget")


def completed_record(cfg: DictConfig) -> RunRecord | None:
    """``skip_completed``: the run dir's ``metrics.json`` when it records this very config as done.

    Done means status ``ok``, or ``failed`` while ``skip_failed`` is on (a failed job is retried
    only on request); a record of another config, or none (a job killed in flight), means: run it.
    """
    from fusionvo.utils.provenance import config_hash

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
    return RunRecord.from_json(record)


def interrupted_checkpoint(cfg: DictConfig) -> Path | None:
    """``resume_interrupted``: the resume point a fit of this very config killed in flight left in the run
    dir, ``checkpoints/last.ckpt``, else None.

    This very config: the run dir's ``config.yaml`` (written when that fit started) has ``cfg``'s config
    hash. Called after :func:`completed_record`, so a finished job never gets here; an explicit
    ``ckpt_path`` or ``train=false`` wins. A ``last.ckpt`` that cannot be read (cut short, not a
    checkpoint) is skipped with one warning line for the ``last.prev.ckpt`` it replaced; when neither
    can be read, one warning line says so and the fit starts afresh (None).
    """
    from omegaconf import OmegaConf

    from fusionvo.checkpoint import CheckpointError, kept_previous, read_checkpoint
    from fusionvo.utils.provenance import config_hash

    run_dir = Path(cfg.paths.output_dir)
    last = run_dir / "checkpoints" / "last.ckpt"
    candidates = [path for path in (last, kept_previous(last)) if path.is_file()]
    started = run_dir / "config.yaml"
    if not cfg.get("resume_interrupted", False) or cfg.get("ckpt_path") or not cfg.get("train", True):
        return None
    if not (candidates and started.is_file()):
        return None
    if config_hash(OmegaConf.load(started)) != config_hash(cfg):
        return None
    problems = []
    for path in candidates:
        try:
            read_checkpoint(path, expect="state_dict", resume=True, mmap=True)
        except CheckpointError as err:
            problems.append(str(err))
            continue
        if problems:
            log.warning("resume_interrupted: skipping %s; going on from %s instead", "; ".join(problems), path)
        return path
    log.warning("resume_interrupted: no readable checkpoint to go on from (%s): starting afresh", "; ".join(problems))
    return None


def prepare_resume(run_dir: str | Path, ckpt: Path, keep_curve: bool = True) -> int:
    """Before a fit resumes from ``ckpt`` in ``run_dir``: its step; with ``keep_curve`` (rank zero) each
    ``metrics.csv`` under ``run_dir`` (the CSV logger deletes its file when it starts) moves to
    ``metrics.before_step_<step>.csv`` with the rows before that step (the resumed fit logs the later ones)."""
    from fusionvo.checkpoint import read_checkpoint

    step = int(read_checkpoint(ckpt, expect="state_dict", resume=True, mmap=True)["global_step"])
    kept = _keep_curve_before(Path(run_dir), step) if keep_curve else []
    log.info("resume_interrupted: going on from %s (step %d); the curve before it: %s", ckpt, step,
             ", ".join(str(p.relative_to(run_dir)) for p in kept) or "none")
    return step


def _keep_curve_before(run_dir: Path, step: int) -> list[Path]:
    import csv

    from fusionvo.utils.atomic import atomic_open

    kept = []
    for path in sorted(Path(run_dir).rglob("metrics.csv")):
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            fieldnames, rows = reader.fieldnames or [], list(reader)
        earlier = [r for r in rows if r.get("step") not in (None, "") and int(float(r["step"])) < step]
        target = path.with_name(f"metrics.before_step_{step}.csv")
        with atomic_open(target, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fieldnames)
            writer.writeheader()
            writer.writerows(earlier)
        path.unlink()
        kept.append(target)
    return kept


def print_results(record: RunRecord) -> None:
    """The test metrics per sequence, their average and the straight-motion baseline (rich table)."""
    from rich.console import Console
    from rich.table import Table

    if not record.test:
        return
    keys = ("ate_rmse", "t_rel", "r_rel", "rpe_trans", "rpe_rot")
    table = Table(title=f"{record.fusion} (seed {record.seed}): test odometry")
    table.add_column("sequence")
    for key, unit in zip(keys, ("m", "%", "deg/100m", "m", "deg")):
        table.add_column(f"{key} ({unit})", justify="right")

    def cells(metrics: dict[str, float]) -> list[str]:
        return [f"{metrics[k]:.3f}" if metrics.get(k) is not None and math.isfinite(metrics[k]) else "n/a"
                for k in keys]

    for seq, metrics in record.test.items():
        table.add_row(seq, *cells(metrics), style="bold" if seq == "average" else None)
    if record.baseline_straight:
        table.add_row("straight motion (avg)", *cells(record.baseline_straight["average"]), style="dim")
    console = Console(stderr=False)
    console.print(table)
    if record.cut_short:
        console.print(f"[bold yellow]{record.cut_short}[/]")
