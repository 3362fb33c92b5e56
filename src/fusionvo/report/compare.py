"""What a study resolves: paired differences between rows, and the RPE per camera condition.

Pure, like :mod:`fusionvo.report.table`: a :class:`ReportTable` in, comparisons out.
"""

from __future__ import annotations

from dataclasses import dataclass

from fusionvo.report.records import AVERAGE, JobRun
from fusionvo.report.stats import PairedDifference, mean_interval, paired_difference
from fusionvo.report.table import BASELINE_LABEL, Cell, ReportTable, Row

REFERENCE = "rgb"
# a row compared with its own ablation besides the reference
ABLATIONS: dict[str, str] = {"mlf": "mlf exchange=none"}
# an oracle row "<variant> gt-depth" (the depth stream fed the true depth) is compared with "<variant>":
# how much that strategy is held back by the inferred depth
ORACLE_SUFFIX = " gt-depth"
# (key, title): test averages, then per-run values (run_values)
DIFFERENCE_METRICS: tuple[tuple[str, str], ...] = (
    ("ate_rmse", "Δ RMSE (m)"), ("t_rel", "Δ t_rel (%)"), ("r_rel", "Δ r_rel (deg/100m)"),
    ("rpe_trans", "Δ RPE t (m)"), ("rpe_rot", "Δ RPE r (deg)"), ("abs_rel", "Δ depth abs_rel"),
)
CONDITION_ORDER: tuple[str, ...] = ("normal", "overexposed", "low_light", "repetitive")
CONDITION_METRICS: tuple[tuple[str, str], ...] = (("rpe_trans", "RPE t (m)"), ("rpe_rot", "RPE r (deg)"))


@dataclass
class Comparison:
    """``variant − reference`` per metric, paired over the seeds both rows ran."""

    variant: Row
    reference: Row
    differences: dict[str, PairedDifference]

    @property
    def label(self) -> str:
        return f"{self.variant.label} − {self.reference.label}"


def run_value(run: JobRun, metric: str) -> float | None:
    """A run's test average of ``metric``, else its per-run value (depth abs_rel)."""
    value = run.test.get(AVERAGE, {}).get(metric)
    return value if value is not None else run.run_values.get(metric)


def _by_seed(row: Row, metric: str, seeds: set[int]) -> dict[int, float]:
    return {run.seed: v for run in row.runs if run.seed in seeds and (v := run_value(run, metric)) is not None}


def _pairable_seeds(variant: Row, reference: Row) -> set[int]:
    """Seeds both rows ran from the same depth start: the start is pooled with the seeds (a replicate
    key), so a seed whose two runs started elsewhere is no pair."""
    start = {run.seed: run.depth_init for run in reference.runs if run.seed is not None}
    return {run.seed for run in variant.runs if run.seed in start and start[run.seed] == run.depth_init}


def compare_rows(variant: Row, reference: Row) -> Comparison:
    """The paired differences of every :data:`DIFFERENCE_METRICS` both rows have."""
    differences = {}
    seeds = _pairable_seeds(variant, reference)
    for metric, _ in DIFFERENCE_METRICS:
        found = paired_difference(_by_seed(variant, metric, seeds), _by_seed(reference, metric, seeds))
        if found is not None:
            differences[metric] = found
    return Comparison(variant, reference, differences)


def comparisons(table: ReportTable) -> list[Comparison]:
    """Every variant row against the ``rgb`` row of the same other swept values, mlf against its ablation and
    each oracle row ``X gt-depth`` against ``X``."""
    variants = [row for row in table.rows if row.kind == "variant"]
    by_name = {(row.fusion, tuple(sorted(row.params.items()))): row for row in variants}
    found: list[Comparison] = []
    for row in variants:
        params = tuple(sorted(row.params.items()))
        oracle_of = row.fusion.removesuffix(ORACLE_SUFFIX) if row.fusion.endswith(ORACLE_SUFFIX) else None
        for name in (REFERENCE, ABLATIONS.get(row.fusion), oracle_of):
            reference = by_name.get((name, params)) if name is not None else None
            if reference is not None and reference is not row:
                found.append(compare_rows(row, reference))
    return found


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
