"""Where a study's numbers come from: the commits and code digests its jobs ran, the machines, the starts,
what the training cost."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from fusionvo.report.table import ReportTable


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


def cost_line(table: ReportTable) -> str:
    """What the jobs' training cost: their summed training and data-loading time (``train_seconds`` +
    ``data_seconds``), and that time times the CPU cores of each job's machine (CPU-hours).

    Example: ``"Cost: 15 jobs trained for 2.50 h, 5.00 CPU-hours (the held-out tests and the starts not
    counted)."``
    """
    costs = [run.cost for row in table.rows if row.kind != "baseline" for run in row.runs if run.cost is not None]
    if not costs:
        return "Cost: not recorded (no job records its train_seconds).\n"
    hours = sum(seconds for seconds, _ in costs) / 3600
    cpu_hours = sum(seconds * cores for seconds, cores in costs) / 3600
    return (f"Cost: {len(costs)} job{'s' * (len(costs) > 1)} trained for {hours:.2f} h, {cpu_hours:.2f} CPU-hours "
            "(the held-out tests and the starts not counted).\n")
