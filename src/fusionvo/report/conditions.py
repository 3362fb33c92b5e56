"""The RPE per camera condition of a study: one row per variant, the mean over its seeds per condition.

Pure, like :mod:`fusionvo.report.compare`: a :class:`ReportTable` in, rows out.
"""

from __future__ import annotations

from dataclasses import dataclass

from fusionvo.report.records import AVERAGE
from fusionvo.report.stats import mean_interval
from fusionvo.report.table import BASELINE_LABEL, Cell, ReportTable

CONDITION_ORDER: tuple[str, ...] = ("normal", "overexposed", "low_light", "repetitive")
CONDITION_METRICS: tuple[tuple[str, str], ...] = (("rpe_trans", "RPE t (m)"), ("rpe_rot", "RPE r (deg)"))


@dataclass
class ConditionRow:
    """One row of the condition table: ``cells[(metric, condition)]`` over the row's seeds.

    ``n`` is ``None`` for the straight-motion row: a baseline computed from the ground truth has no seeds.
    """

    label: str
    n: int | None
    cells: dict[tuple[str, str], Cell]


def _condition_cells(blocks: list[dict[str, dict[str, float]]]) -> dict[tuple[str, str], Cell]:
    cells = {}
    for metric, _ in CONDITION_METRICS:
        for condition in CONDITION_ORDER:
            values = [b[condition][metric] for b in blocks if metric in b.get(condition, {})]
            if values:
                cells[(metric, condition)] = mean_interval(values)
    return cells


def condition_table(table: ReportTable) -> tuple[list[str], list[ConditionRow]]:
    """The conditions present and one row per variant (test average per condition), then straight motion."""
    rows: list[ConditionRow] = []
    baseline = None
    for row in table.rows:
        if row.kind != "variant":
            continue
        blocks = [run.conditions[AVERAGE] for run in row.runs if AVERAGE in run.conditions]
        if blocks:
            rows.append(ConditionRow(row.label, len(blocks), _condition_cells(blocks)))
        baseline = baseline or next((r.baseline_conditions[AVERAGE] for r in row.runs
                                     if AVERAGE in r.baseline_conditions), None)
    if baseline is not None and rows:
        rows.append(ConditionRow(BASELINE_LABEL, None, _condition_cells([baseline])))
    present = [c for c in CONDITION_ORDER if any((m, c) in r.cells for r in rows for m, _ in CONDITION_METRICS)]
    return present, rows
