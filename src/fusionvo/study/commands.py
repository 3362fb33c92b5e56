"""The jobs a study trains (:func:`jobs`) and the ``fusionvo.train`` commands that train them.

Every job is ``fusionvo.train`` of ``experiment=<study.experiment> variant=<row> seed=<seed>``, handed the
shared start (``model.depth_init``, ``model.depth_frozen_steps``, ``model.pose_init``) and
``study.overrides``. ``design: controlled`` adds ``model.freeze_depth=true`` (:mod:`fusionvo.controlled`)
in place of the frozen first steps, and its pose start is one rule for every row (``trunks``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig

from fusionvo.study.spec import Study, parsed_overrides
from fusionvo.utils.cli import CONF_DIR

#: A job's start: one checkpoint for every seed, one per seed (:meth:`Study.start_seed` picks), or none.
Starts = str | Path | Mapping[int, str | Path] | None
#: Overrides that pick or tune a row: the shared start is the depth net with the RGB pose net whatever
#: the rows, so these (and every sweep) never reach it.
ROW_KEYS = ("variant", "fusion", "experiment_name", "hydra", "model.pose_init")


def depth_start_overrides(overrides: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split the study's overrides into those the shared start takes and those it leaves out.

    Left out: the row keys (:data:`ROW_KEYS` and below) and every sweep (``a=1,2``, ``range(...)``):
    one start is shared by all jobs of a sweep, so it is trained from the unswept config.
    """
    kept, left_out = [], []
    for text, (key, override) in zip(overrides, parsed_overrides(overrides)):
        row_key = any(key == root or key.startswith(f"{root}.") or key.startswith(f"{root}/") for root in ROW_KEYS)
        (left_out if row_key or override.is_sweep_override() else kept).append(text)
    return kept, left_out


@dataclass(frozen=True)
class Job:
    """One job of a study: row, seed, its name in the sweep, and the overrides its config is made of."""

    row: str
    seed: int
    name: str
    overrides: tuple[str, ...]


def start_of(study: Study, seed: int, start: Starts) -> str | Path | None:
    """The checkpoint job seed ``seed`` starts from: ``start`` itself, or its entry for the seed's start."""
    return start.get(study.start_seed(seed)) if isinstance(start, Mapping) else start


def job_overrides(study: Study, seed: int, start: Starts, retry_failed: bool = False) -> list[str]:
    """The overrides every job of ``seed`` gets besides its row; ``start``: the start's checkpoint, or
    one per start seed (None: fresh depth nets). ``study.overrides`` come last."""
    start = start_of(study, seed, start)
    frozen = ["model.freeze_depth=true"] if study.design == "controlled" else \
        [f"model.depth_frozen_steps={study.depth_frozen_steps}"]
    started = [f"model.depth_init={start}", *frozen] if start is not None else []
    posed = [f"model.pose_init={start}", *(["model.pose_init_parts=trunks"] if study.pose_init == "trunks" else [])]
    return [
        f"experiment={study.experiment}", f"seed={seed}", "skip_completed=true",
        f"skip_failed={'false' if retry_failed else 'true'}", "resume_interrupted=true", *started,
        *(posed if study.pose_init != "none" and start is not None else []), *study.overrides,
    ]


def jobs(study: Study, start: Starts, retry_failed: bool = False) -> list[Job]:
    """Every job of the study, seed by seed, rows in order (Hydra's job numbers within a seed)."""
    return [Job(row, seed, f"seed{seed}-{num}", (f"variant={row}", *job_overrides(study, seed, start, retry_failed)))
            for seed in study.seeds for num, row in study.rows_of(seed)]


def multirun_command(study: Study, seed: int, sweep_dir: Path, start: Starts,
                     retry_failed: bool = False, python: str = "python") -> list[str]:
    """The ``fusionvo.train`` multirun of one seed: every row, jobs ``seed<S>-<n>`` in ``sweep_dir``.

    One multirun per seed: a study stopped part-way has every row of its first seeds rather than
    every seed of its first rows.
    """
    return [python, "-m", "fusionvo.train", "-m", f"hydra.sweep.dir={sweep_dir}",
            f"hydra.sweep.subdir=seed{seed}-${{hydra.job.num}}", f"variant={','.join(study.rows)}",
            *job_overrides(study, seed, start, retry_failed)]


def seed_commands(study: Study, seed: int, sweep_dir: Path, start: Starts, retry_failed: bool = False,
                  python: str = "python") -> list[list[str]]:
    """The ``fusionvo.train`` runs of one seed: its multirun of every row (:func:`multirun_command`), or, for
    a seed of ``study.seed_rows``, one single-job multirun per row it trains, each named as in a whole seed."""
    if seed not in study.seed_rows:
        return [multirun_command(study, seed, sweep_dir, start, retry_failed, python)]
    return [[python, "-m", "fusionvo.train", "-m", f"hydra.sweep.dir={sweep_dir}", f"hydra.sweep.subdir={job.name}",
             *job.overrides] for job in jobs(study, start, retry_failed) if job.seed == seed]


def job_command(job: Job, run_dir: Path, python: str = "python", extra: Sequence[str] = ()) -> list[str]:
    """The ``fusionvo.train`` run of ``job`` alone, into ``run_dir``: the study's multirun of this one job
    (the same config hash as in the study), trained whatever a folder of that name holds."""
    overrides = [o for o in job.overrides if not o.startswith("skip_")]
    return [python, "-m", "fusionvo.train", "-m", f"hydra.sweep.dir={run_dir.parent}",
            f"hydra.sweep.subdir={run_dir.name}", *overrides, *extra]


def compose_job(job: Job, conf_dir: str | Path | None = None, root_dir: str | Path | None = None) -> DictConfig:
    """The train config of ``job`` from ``conf_dir`` (default this package's), without training:
    ``paths.root_dir`` is ``root_dir`` (default the current directory), ``paths.output_dir`` its job folder."""
    from hydra import compose, initialize_config_dir

    root = Path(root_dir) if root_dir is not None else Path.cwd()
    with initialize_config_dir(config_dir=str(conf_dir or CONF_DIR), version_base="1.3"):
        return compose("train", overrides=[*job.overrides, f"paths.root_dir={root}",
                                           f"paths.output_dir={root / 'logs' / 'study' / job.name}"])


def check_rows(study: Study, conf_dir: str | Path | None = None) -> None:
    """Raise ValueError for a row that is no ``conf/variant/`` option of ``conf_dir``."""
    folder = Path(conf_dir or CONF_DIR) / "variant"
    options = sorted(p.stem for p in folder.glob("*.yaml"))
    for row in study.rows:
        if row not in options:
            raise ValueError(f"study.rows: {row!r} is no conf/variant/ option: choose from {', '.join(options)}")
