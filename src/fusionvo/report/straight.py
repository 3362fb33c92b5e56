"""Which rows beat constant straight motion, the bar a study judges every odometry metric against.

A job beats the bar on a metric when its average is below the straight-motion value on the same drives
(its own ``baseline_straight``); a row, when the mean over its jobs is below the baseline row's.
Pure, like :mod:`fusionvo.report.compare`: a :class:`ReportTable` in, rows out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from fusionvo.report.records import AVERAGE
from fusionvo.report.table import ReportTable

#: (metrics.json key, title): every odometry metric the report shows, in the table's order.
STRAIGHT_METRICS: tuple[tuple[str, str], ...] = (
    ("ate_rmse", "RMSE"), ("t_rel", "t_rel"), ("r_rel", "r_rel"), ("rpe_trans", "RPE t"), ("rpe_rot", "RPE r"),
)


@dataclass(frozen=True)
class AgainstStraight:
    """One variant row against the bar: per metric, how many of its jobs are below it and whether its mean is."""

    label: str
    jobs: int
    below: dict[str, int]
    mean_below: dict[str, bool]
    below_everywhere: int  # jobs below the bar on every metric

    @property
    def beats_everywhere(self) -> bool:
        return all(self.mean_below.values())


def _below(value: float | None, bar: float | None) -> bool:
    return value is not None and bar is not None and math.isfinite(value) and value < bar


def against_straight(table: ReportTable) -> list[AgainstStraight]:
    """Every variant row of ``table`` against constant straight motion on each of :data:`STRAIGHT_METRICS`.

    Example: a row of two jobs with t_rel 9 and 50 against a bar of 46.8 (both drives) gives
    ``below["t_rel"] == 1``, and its mean, 29.5, is below: ``mean_below["t_rel"]``.
    """
    from fusionvo.report.compare import run_value

    baseline = next((row for row in table.rows if row.kind == "baseline"), None)
    found = []
    for row in (r for r in table.rows if r.kind == "variant"):
        per_run = [{m: _below(run_value(run, m), run.baseline.get(AVERAGE, {}).get(m)) for m, _ in STRAIGHT_METRICS}
                   for run in row.runs]
        mean_below = {}
        for metric, _ in STRAIGHT_METRICS:
            cell = row.cells.get(f"avg_{metric}")
            bar = baseline.cells.get(f"avg_{metric}") if baseline is not None else None
            mean_below[metric] = _below(cell.mean if cell else None, bar.mean if bar else None)
        below = {m: sum(flags[m] for flags in per_run) for m, _ in STRAIGHT_METRICS}
        found.append(AgainstStraight(row.label, len(row.runs), below, mean_below,
                                     sum(all(flags.values()) for flags in per_run)))
    return found


def straight_markdown(rows: Sequence[AgainstStraight], protocol: str) -> list[str]:
    """The section of ``report.md``: one line per row, ``yes 4/4`` = mean below the bar, 4 of 4 jobs below."""
    def cell(yes: bool, count: int, jobs: int) -> str:
        return f"{'yes' if yes else '**no**'} {count}/{jobs}"

    from fusionvo.report.render import _markdown_table  # render imports this module

    header = ["variant", "jobs", *[t for _, t in STRAIGHT_METRICS], "every metric"]
    table = _markdown_table(header, [[r.label, str(r.jobs), *[cell(r.mean_below[m], r.below[m], r.jobs)
                                                              for m, _ in STRAIGHT_METRICS],
                                      cell(r.beats_everywhere, r.below_everywhere, r.jobs)] for r in rows])
    beating = sum(r.beats_everywhere for r in rows)
    return [f"## Against constant straight motion ({protocol})\n", table,
            f"yes/no: whether the row's mean is below straight motion's on the same drives; k/n: its jobs "
            f"below their own straight-motion value. {beating} of {len(rows)} rows are below on every metric.\n"]
