"""Where a study's numbers come from: the commits and code digests its jobs ran, the machines, the starts,
what the training cost."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

from fusionvo.report.cost import JobCost, run_cost
from fusionvo.report.table import ReportTable

#: The record a study's start cache keeps beside each start checkpoint (fusionvo.study.start.RECORD_NAME).
START_RECORD = "depth_start.json"
#: Where a study keeps a copy of each start's record, as ``<fingerprint>.json`` (fusionvo.study.records.STARTS_DIR).
START_COPIES = "starts"


def _counted(items: Counter) -> str:
    return "; ".join(f"{item} ({n} job{'s' * (n > 1)})" for item, n in sorted(items.items()))


def commits_line(table: ReportTable) -> str:
    """The commits and code digests the study's jobs ran at, with their job counts (a dirty tree marked).

    One code digest means one training code, whatever the commits say.
    """
    runs = [run for row in table.rows if row.kind != "baseline" for run in row.runs]
    commits = Counter((run.commit[:10] if run.commit else "unknown") + (" (dirty)" if run.dirty else "") for run in runs)
    digests = Counter(run.code_digest or "unknown" for run in runs)
    return f"Commits: {_counted(commits)}. Code digests: {_counted(digests)}.\n"


def machines_line(table: ReportTable) -> str:
    """The CPU kinds (instruction sets) and precisions the jobs trained on."""
    runs = [run for row in table.rows if row.kind != "baseline" for run in row.runs]
    return f"Machines: {_counted(Counter(run.machine or 'unknown' for run in runs))}.\n"


def start_name(path: str | None) -> str:
    """The checkpoint's last three path parts (the study's cache: ``depth_start/<fingerprint>/
    depth_start_<weights digest>.ckpt``), which name it on any machine; the folder above is local."""
    if not path:
        return "none (fresh depth net)"
    parts = Path(path).parts
    return path if len(parts) <= 3 else ".../" + "/".join(parts[-3:])


def depth_start_line(table: ReportTable) -> str:
    """Which depth-net start the variants used (``model.depth_init``); with several, the seeds of each,
    since the paired differences pair runs of one seed (and so of one start)."""
    seeds: dict[str, set] = {}
    for row in table.rows:
        for run in row.runs if row.kind == "variant" else ():
            seeds.setdefault(start_name(run.depth_init), set()).add(run.seed)
    if len(seeds) < 2:
        return f"Depth start (model.depth_init): {next(iter(seeds), 'n/a')}.\n"
    named = [f"{start} (seed{'s' * (len(s) > 1)} {', '.join(str(x) for x in sorted(s, key=lambda x: (x is None, x or 0)))})"
             for start, s in sorted(seeds.items())]
    return f"Depth starts (model.depth_init): {'; '.join(named)}.\n"


def start_costs(table: ReportTable, records_dir: Path | None = None) -> dict[str, JobCost | None]:
    """The training cost of each depth start the variants name (``model.depth_init``), from the
    ``depth_start.json`` beside its checkpoint (a study's start cache), else from the copy a study keeps
    as ``records_dir/starts/<fingerprint>.json``; None where neither is here."""
    costs: dict[str, JobCost | None] = {}
    for run in (run for row in table.rows if row.kind == "variant" for run in row.runs if run.depth_init):
        if run.depth_init in costs:
            continue
        path = Path(run.depth_init)
        path = path if path.is_absolute() or run.launch_dir is None else run.launch_dir / path
        kept = [records_dir / START_COPIES / f"{path.parent.name}.json"] if records_dir else []
        found = [p for p in (path.parent / START_RECORD, *kept) if p.is_file()]
        try:
            record = json.loads(found[0].read_text())
            steps = record["config"]["trainer"]["max_steps"]
        except (IndexError, OSError, json.JSONDecodeError, KeyError, TypeError):
            costs[run.depth_init] = None
            continue
        cores = run.cost.cores if run.cost is not None else 1  # a start trains on its study's machine
        costs[run.depth_init] = run_cost(record, cores, steps)
    return costs


def cost_line(table: ReportTable, records_dir: Path | None = None) -> str:
    """What the study's training cost: the jobs' summed training and data-loading time (``train_seconds``
    + ``data_seconds``), that time times the CPU cores of each job's machine (CPU-hours), and the same for
    the depth starts whose ``depth_start.json`` is found (:func:`start_costs`). A run resumed part-way
    counts its time before the resume at the rate after it (an estimate, said so).

    Example: ``"Cost: 15 jobs trained for 2.50 h, 5.00 CPU-hours; 1 depth start for 1.75 h, 3.50 CPU-hours;
    in all 4.25 h, 8.50 CPU-hours (not counted: the held-out tests)."``
    """
    costs = [run.cost for row in table.rows if row.kind != "baseline" for run in row.runs if run.cost is not None]
    if not costs:
        return "Cost: not recorded (no job records its train_seconds).\n"
    starts = start_costs(table, records_dir)
    found = [cost for cost in starts.values() if cost is not None]
    estimated = sum(cost.estimated for cost in (*costs, *found))

    def hours(items: list[JobCost]) -> str:
        return (f"{sum(c.seconds for c in items) / 3600:.2f} h, "
                f"{sum(c.seconds * c.cores for c in items) / 3600:.2f} CPU-hours")

    text = f"Cost: {len(costs)} job{'s' * (len(costs) > 1)} trained for {hours(costs)}"
    if found:
        text += f"; {len(found)} depth start{'s' * (len(found) > 1)} for {hours(found)}; in all {hours(costs + found)}"
    missing = len(starts) - len(found)
    uncounted = ["the held-out tests", *([f"{missing} depth start{'s' * (missing > 1)} with no depth_start.json "
                                          "here"] if missing else [])]
    text += f" (not counted: {', '.join(uncounted)})."
    if estimated:
        text += (f" {estimated} run{'s' * (estimated > 1)} resumed part-way count their time before the resume "
                 "at the rate after it.")
    return text + "\n"
