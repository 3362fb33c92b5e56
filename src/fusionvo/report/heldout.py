"""The held-out protocol of a study report: each job's ``heldout.json`` as a table of its own.

``python -m fusionvo.heldout`` (or the study's test step) writes ``<job>/heldout.json``: the job's checkpoint
on drives nothing was trained, validated or tuned on, in the layout of ``metrics.json``'s test blocks. Where
the jobs have one, the report shows it beside the old protocol (the test sequences of the training data), and
the primary comparison, its power and the collapsed runs are computed on it.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence

from fusionvo.heldout import HELDOUT_FILE
from fusionvo.report.records import JobRun, condition_block, metric_block
from fusionvo.report.table import ReportTable, build_table


def heldout_runs(runs: Sequence[JobRun]) -> list[JobRun]:
    """The jobs that have a ``heldout.json``, with its blocks in place of their test blocks; failed jobs as
    they are (a failed row in both protocols)."""
    found: list[JobRun] = []
    for run in runs:
        path = run.job_dir / HELDOUT_FILE
        if run.status != "ok":
            found.append(run)
            continue
        if not path.is_file():
            continue
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            found.append(dataclasses.replace(run, status="failed", error=f"{HELDOUT_FILE} is not valid JSON ({exc})",
                                             test={}))
            continue
        found.append(dataclasses.replace(
            run, test=metric_block(data.get("test"), path, "test"),
            baseline=metric_block(data.get("baseline_straight"), path, "baseline_straight"),
            conditions=condition_block(data.get("test_conditions")),
            baseline_conditions=condition_block(data.get("baseline_straight_conditions")),
            run_values={k: v for k, v in run.run_values.items() if k == "exchanged"}))
    return found if any(run.status == "ok" for run in found) else []


def heldout_table(runs: Sequence[JobRun]) -> ReportTable | None:
    """The held-out protocol's table, or None when no job has a ``heldout.json``."""
    held = heldout_runs(runs)
    return build_table(held) if held else None
