"""A study's job records: what of a finished job travels with the repository, and how it comes back.

While a study runs (and when it ends), every finished job's record (metrics.json, its configs,
trajectories; no checkpoints) is copied to ``experiments/results/<name>/jobs/<job>/``, which is committed
with the report. A resume on another checkout or machine copies those records back into a sweep folder
first (``skip_completed`` then keeps each one whose config hash is the same), so a study spread over
several runs or machines only trains what none of them finished. A record folder is copied to a hidden sibling
first and renamed into place: a reader finds the old record whole or the new one, never half of either.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Any

from fusionvo.study.start import RECORD_NAME

# Enough for the report and for a resume elsewhere (the config hash re-roots paths below the checkout).
JOB_RECORD_FILES = ("metrics.json", "heldout.json", "config.yaml", ".hydra/config.yaml", ".hydra/overrides.yaml",
                    ".hydra/hydra.yaml")
JOB_RECORD_DIRS = ("trajectories",)
#: Of the held-out test's folder, its plots only: its trajectories (0.5 MB a job) stay in the sweep.
JOB_RECORD_GLOBS = ("heldout/*.png",)


def is_finished(job: Path) -> bool:
    """Whether ``job`` holds a complete metrics.json of a finished job (status ok or failed)."""
    try:
        return json.loads((job / "metrics.json").read_text()).get("status") in ("ok", "failed")
    except (OSError, json.JSONDecodeError, AttributeError):
        return False


def finished_jobs(folder: Path) -> list[Path]:
    """The job folders of ``folder`` with a complete metrics.json, by name (hidden folders left out)."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".") and is_finished(p))


#: A study's own sweep folders are named by their start time; ``reproduce/`` and others are not studies.
_SWEEP_NAME = re.compile(r"\d{4}-\d{2}-\d{2}_\d{2}-\d{2}-\d{2}")


def latest_sweep(sweeps: Path) -> Path | None:
    """The newest ``<sweeps>/<YYYY-mm-dd_HH-MM-SS>`` folder (None when there is none)."""
    folders = sorted(p for p in sweeps.iterdir() if p.is_dir() and _SWEEP_NAME.fullmatch(p.name)) \
        if sweeps.is_dir() else []
    return folders[-1] if folders else None


def replace_folder(target: Path, fill: Any) -> Path:
    """Make ``target`` anew: ``fill(tmp)`` fills a hidden sibling folder, which is then renamed onto it.

    An older ``target`` is moved aside first and removed after the rename; on an error the temporary
    folder goes and ``target`` stays as it was.
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    old = None
    try:
        fill(tmp)
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old", dir=target.parent))
            os.replace(target, old / target.name)
        os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None and not target.exists() and (old / target.name).exists():
            os.replace(old / target.name, target)  # put the older record back
        raise
    finally:
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    return target


def portable_text(path: Path, root: Path | None) -> bytes:
    """The bytes of a record file with the paths below ``root`` made relative to it (None: as they are),
    so a record committed with the repository names no folder of the machine that made it."""
    data = path.read_bytes()
    if root is None:
        return data
    prefix = str(Path(root).resolve()).encode()
    return data.replace(prefix + b"/", b"").replace(prefix, b".")


def _copy_record(job: Path, into: Path, root: Path | None = None) -> None:
    for name in JOB_RECORD_FILES:
        if (job / name).is_file():
            (into / name).parent.mkdir(parents=True, exist_ok=True)
            (into / name).write_bytes(portable_text(job / name, root))
            shutil.copystat(job / name, into / name)
    for name in JOB_RECORD_DIRS:
        if (job / name).is_dir():
            shutil.copytree(job / name, into / name)
    for pattern in JOB_RECORD_GLOBS:
        for path in sorted(job.glob(pattern)):
            (into / path.relative_to(job)).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, into / path.relative_to(job))


def _same_record(job: Path, target: Path, root: Path | None = None) -> bool:
    """Whether ``target`` holds ``job``'s metrics.json and heldout.json as they are now."""
    for name in ("metrics.json", "heldout.json"):
        here, there = job / name, target / name
        if here.is_file() != there.is_file() or \
                (here.is_file() and portable_text(here, root) != there.read_bytes()):
            return False
    return True


def archive_jobs(sweep_dir: Path, jobs_dir: Path, root: Path | None = None) -> list[str]:
    """Copy the record of every finished job of ``sweep_dir`` not yet (or differently) in ``jobs_dir``;
    with ``root`` (the checkout), the paths below it written relative to it.

    Returns:
        The names of the jobs copied now.
    """
    copied = []
    for job in finished_jobs(sweep_dir):
        target = jobs_dir / job.name
        if _same_record(job, target, root):
            continue
        replace_folder(target, lambda tmp, job=job: _copy_record(job, tmp, root))
        copied.append(job.name)
    return copied


def restore_jobs(jobs_dir: Path, sweep_dir: Path) -> list[str]:
    """Copy the archived job records of ``jobs_dir`` into ``sweep_dir`` where it has no finished job of
    that name (``skip_completed`` then keeps each one whose config is the same).

    Returns:
        The names of the jobs restored.
    """
    restored = []
    for record in finished_jobs(jobs_dir):
        target = sweep_dir / record.name
        if is_finished(target):
            continue
        replace_folder(target, lambda tmp, record=record: shutil.copytree(record, tmp, dirs_exist_ok=True))
        restored.append(record.name)
    return restored


def jobs_starts_and_seeds(sweep_dir: Path) -> tuple[dict | None, list[int]]:
    """What the finished jobs of ``sweep_dir`` hold (a report-only study): the ``model.depth_init``
    checkpoints they name (None: fresh depth nets) and their seeds."""
    records = [json.loads((job / "metrics.json").read_text()) for job in finished_jobs(sweep_dir)]
    named = sorted({r.get("depth_init") for r in records if r.get("depth_init")})
    seeds = sorted({r.get("seed") for r in records if isinstance(r.get("seed"), int)})
    return ({"source": "the jobs' model.depth_init", "checkpoints": named} if named else None), seeds


def jobs_training_code(sweep_dir: Path) -> dict[str, list[str]]:
    """The commits and code digests (``provenance`` of metrics.json) the finished jobs of ``sweep_dir`` trained
    with: a published study has one code digest, whatever code made its report."""
    provenance = [json.loads((job / "metrics.json").read_text()).get("provenance") or {}
                  for job in finished_jobs(sweep_dir)]
    return {key: sorted({p[key] for p in provenance if isinstance(p.get(key), str)})
            for key in ("commit", "code_digest")}


#: Beside ``jobs/``: each start's ``depth_start.json`` as ``<fingerprint>.json``, so that what a start cost and
#: tested at outlives its cache (``data/depth_start/``, not committed).
STARTS_DIR = "starts"


def keep_start_record(checkpoint: Path, into: Path, root: Path | None = None) -> Path | None:
    """Copy the ``depth_start.json`` beside a cached start ``checkpoint`` to ``into/<fingerprint>.json``
    (paths below ``root`` made relative); None where the checkpoint has no such record (a given start)."""
    record = Path(checkpoint).parent / RECORD_NAME
    if not record.is_file():
        return None
    target = into / f"{record.parent.name}.json"
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_bytes(portable_text(record, root))
    return target


def restore_start_records(results_starts: Path, sweep_dir: Path) -> list[str]:
    """Copy the kept start records of ``results_starts`` into ``sweep_dir/starts/`` (where the report looks
    for a start whose cache is not on this machine); returns the fingerprints copied."""
    copied = []
    for record in sorted(results_starts.glob("*.json")) if results_starts.is_dir() else ():
        (sweep_dir / STARTS_DIR).mkdir(parents=True, exist_ok=True)
        shutil.copy2(record, sweep_dir / STARTS_DIR / record.name)
        copied.append(record.stem)
    return copied
