"""Re-train one published job of a study and compare its cells with the published record.

``python -m fusionvo.study reproduce=seed0-5`` finds ``<results>/jobs/seed0-5/``, makes (or finds) the
job's shared start and checks that its depth weights are the ones the published job started from (the
12-digit digest in its ``model.depth_init`` name), trains the job afresh into
``logs/study/<name>/reproduce/<job>/`` with the study's code, runs its held-out test, and prints every cell
the report shows beside the published one: the test averages of the odometry metrics, the depth abs_rel and
the exchanged fraction, the held-out averages, at the report's digits and exactly, and says whether the
job composed to the published config hash. The comparison is written to ``<results>/reproduction/<job>.json``.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from fusionvo.heldout import HELDOUT_FILE
from fusionvo.metrics import ODOMETRY_KEYS
from fusionvo.report.table import metric_decimals
from fusionvo.study.commands import job_command, job_overrides, jobs
from fusionvo.study.spec import Study
from fusionvo.utils.atomic import atomic_write_text

#: The report's digits (report/render.py's default; one more for its fine metrics, RPE and abs_rel).
DIGITS = 2
_WEIGHTS_IN_NAME = re.compile(r"_([0-9a-f]{12})\.ckpt$")


def cells(metrics: Mapping[str, Any], heldout: Mapping[str, Any] | None) -> dict[str, float | None]:
    """The values a report shows of one job: ``test/<key>`` and ``heldout/<key>`` averages, the depth
    ``abs_rel`` and the ``exchanged`` fraction (%)."""
    found: dict[str, float | None] = {}
    for block, record in (("test", metrics), ("heldout", heldout)):
        average = ((record or {}).get("test") or {}).get("average") or {}
        if record is not None:
            found.update({f"{block}/{key}": average.get(key) for key in ODOMETRY_KEYS})
    found["test_depth/abs_rel"] = (metrics.get("test_depth") or {}).get("abs_rel")
    exchange = metrics.get("exchange") or {}
    if exchange.get("mean_exchangeable") is not None:
        found["exchanged"] = 100.0 * float(exchange["mean_exchangeable"])
    return found


def compare_cells(published: Mapping[str, float | None], reproduced: Mapping[str, float | None],
                  digits: int = DIGITS) -> list[dict[str, Any]]:
    """One row per cell: both values, whether they print the same at ``digits`` and whether they are equal.

    >>> compare_cells({"t_rel": 12.3284}, {"t_rel": 12.3281})[0]["same_printed"]
    True
    """
    rows = []
    for key in published:
        a, b = published[key], reproduced.get(key)
        places = metric_decimals(key.rsplit("/", 1)[-1], digits)
        printed = (None if a is None else f"{a:.{places}f}", None if b is None else f"{b:.{places}f}")
        rows.append({"cell": key, "published": a, "reproduced": b, "digits": places,
                     "same_printed": printed[0] == printed[1], "equal": a == b})
    return rows


def start_digest(depth_init: str | None) -> str | None:
    """The 12-digit depth-weights digest in a start's checkpoint name (``depth_start_<sha12>.ckpt``)."""
    found = _WEIGHTS_IN_NAME.search(str(depth_init or ""))
    return found.group(1) if found else None


def reproduce(study: Study, job_name: str, root: Path, results_dir: Path, code: Any,
              resolve_start: Any, python: str = sys.executable) -> int:
    """Re-train ``job_name`` of ``study`` and print its cells against the published record: 0 when every
    cell prints the same, 1 otherwise.

    Raises:
        ValueError: no such published job, or the start made here is not the published job's start.
    """
    record_dir = results_dir / "jobs" / job_name
    if not (record_dir / "metrics.json").is_file():
        raise ValueError(f"reproduce={job_name}: no published job record {record_dir / 'metrics.json'}")
    published = json.loads((record_dir / "metrics.json").read_text())
    job = next((j for j in jobs(study, None) if j.name == job_name), None)
    if job is None or published.get("status") != "ok":
        raise ValueError(f"reproduce={job_name}: expected a finished job of study {study.name} "
                         f"(seeds {list(study.seeds)}, rows {list(study.rows)})")
    depth_init, start_record = resolve_start(study, root, code, study.start_seed(job.seed))
    want, have = start_digest(published.get("depth_init")), start_digest(depth_init)
    if want != have:
        raise ValueError(f"reproduce={job_name}: the start made here has depth weights {have}, the published "
                         f"job's start {want}: the start trains the same weights only on the CPU kind that "
                         f"made it ({published.get('provenance', {}).get('hardware', {}).get('cpu_isa')})")
    out = root / "logs" / "study" / study.name / "reproduce" / job_name
    if out.exists():
        shutil.rmtree(out)
    command = job_command(replace(job, overrides=(f"variant={job.row}", *job_overrides(study, job.seed, depth_init))),
                          out, python)
    print(f"[reproduce] {job_name}: {' '.join(command)}", flush=True)
    done = subprocess.run(command, cwd=root, env=code.env())
    if done.returncode != 0 or not (out / "metrics.json").is_file():
        raise RuntimeError(f"reproduce={job_name}: training exited with {done.returncode} ({out / 'train.log'})")
    heldout_published = _read(record_dir / HELDOUT_FILE)
    if study.test_heldout and heldout_published is not None:
        from fusionvo.study.runner import heldout_command

        held = heldout_command(out, study.test_heldout, python, study.test_heldout_overrides)
        if subprocess.run(held, cwd=root, env=code.env()).returncode != 0 and code.worktree:
            subprocess.run(held, cwd=root)  # as the study's held-out step: this checkout's code (an oracle row)
    reproduced = json.loads((out / "metrics.json").read_text())
    rows = compare_cells(cells(published, heldout_published), cells(reproduced, _read(out / HELDOUT_FILE)))
    same_config = reproduced.get("config_hash") == published.get("config_hash")
    if not same_config:
        print(f"[reproduce] {job_name}: the job trained here has config hash {reproduced.get('config_hash')}, the "
              f"published one {published.get('config_hash')}: another config (a changed default or override)",
              flush=True)
    _print_rows(job_name, rows)
    same = all(row["same_printed"] for row in rows)
    record = {"job": job_name, "row": job.row, "seed": job.seed, "same_printed": same, "same_config": same_config,
              "equal": all(row["equal"] for row in rows), "digits": DIGITS, "cells": rows,
              "start_digest": have, "published_commit": published.get("provenance", {}).get("commit"),
              "commit": code.commit, "code_digest": code.digest(),
              "published_cpu_isa": published.get("provenance", {}).get("hardware", {}).get("cpu_isa"),
              "cpu_isa": reproduced.get("provenance", {}).get("hardware", {}).get("cpu_isa"),
              "train_seconds": reproduced.get("train_seconds"), "command": command[1:]}
    path = atomic_write_text(results_dir / "reproduction" / f"{job_name}.json",
                             json.dumps(_portable(record, root), indent=2) + "\n")
    print(f"[reproduce] {job_name}: {'every cell' if same else 'NOT every cell'} prints the same at "
          f"{DIGITS} digits ({DIGITS + 1} for RPE and abs_rel); written to {path}")
    return 0 if same else 1


def _read(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _portable(value: Any, root: Path) -> Any:
    from fusionvo.study.runner import portable

    return portable(value, root)


def _print_rows(job_name: str, rows: list[dict[str, Any]]) -> None:
    def text(value: float | None, digits: int) -> str:
        return "n/a" if value is None else f"{value:.{digits}f}"

    width = max(len(row["cell"]) for row in rows)
    print(f"{'cell'.ljust(width)}  published  reproduced  same")
    for row in rows:
        mark = "exact" if row["equal"] else ("yes" if row["same_printed"] else "NO")
        print(f"{row['cell'].ljust(width)}  {text(row['published'], row['digits']):>9}  {text(row['reproduced'], row['digits']):>10}  {mark}")
