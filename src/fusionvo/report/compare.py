"""What a study resolves: paired differences between rows, the primary comparison and the Holm-adjusted
others, and the collapsed runs of each row (the RPE per camera condition: :mod:`fusionvo.report.conditions`).

Pure, like :mod:`fusionvo.report.table`: a :class:`ReportTable` in, comparisons out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from fusionvo.report.records import AVERAGE, JobRun
from fusionvo.report.stats import (
    Median,
    PairedDifference,
    bootstrap_median,
    holm,
    paired_difference,
)
from fusionvo.report.table import Cell, ReportTable, Row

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
# declared in advance: (variant row label, reference row label, metric); tested at ALPHA without correction
PRIMARY: tuple[str, str, str] = ("mlf", "rgb", "t_rel")
ALPHA = 0.05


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
    start = {run.seed: _start_key(run.depth_init) for run in reference.runs if run.seed is not None}
    return {run.seed for run in variant.runs if run.seed in start and start[run.seed] == _start_key(run.depth_init)}


def _start_key(path: str | None) -> str | None:
    """A start by its file name (``depth_start_<weights digest>.ckpt``): the same start whether its path is
    absolute (a job trained here) or relative to the checkout (a record restored from the repository)."""
    return Path(path).name if path else None


def compare_rows(variant: Row, reference: Row) -> Comparison:
    """The paired differences of every :data:`DIFFERENCE_METRICS` both rows have."""
    differences = {}
    seeds = _pairable_seeds(variant, reference)
    for metric, _ in DIFFERENCE_METRICS:
        found = paired_difference(_by_seed(variant, metric, seeds), _by_seed(reference, metric, seeds))
        if found is not None:
            differences[metric] = found
    return Comparison(variant, reference, differences)


def by_start(comparison: Comparison, metric: str) -> list[tuple[str, PairedDifference]]:
    """``comparison``'s paired differences on ``metric`` split by the depth start of their seeds (the file name
    of the reference runs' ``model.depth_init``), in the order of each start's first seed; [] without it.

    Example: d = −2, −3 at seeds 0, 1 from ``depth_start_aaa.ckpt`` and −1 at seed 2 from
    ``depth_start_bbb.ckpt`` give [("depth_start_aaa.ckpt", mean −2.5, n 2), ("depth_start_bbb.ckpt", −1, 1)].
    """
    found = comparison.differences.get(metric)
    if found is None:
        return []
    start = {run.seed: _start_key(run.depth_init) or "—" for run in comparison.reference.runs}
    blocks: dict[str, set[int]] = {}
    for seed in found.seeds:
        blocks.setdefault(start[seed], set()).add(seed)
    return [(key, d) for key, seeds in blocks.items()
            if (d := paired_difference(_by_seed(comparison.variant, metric, seeds),
                                       _by_seed(comparison.reference, metric, seeds))) is not None]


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


@dataclass(frozen=True)
class Resolution:
    """One comparison's paired t-test on a metric: raw p, Holm-adjusted p (None for the primary and for
    n < 2) and whether it is resolved (the p that applies below alpha)."""

    comparison: Comparison
    difference: PairedDifference
    primary: bool
    p: float | None
    p_holm: float | None
    resolved: bool


def resolve_comparisons(found: Sequence[Comparison], primary: tuple[str, str, str] = PRIMARY,
                       alpha: float = ALPHA) -> list[Resolution]:
    """The primary comparison first (its raw p), then the others with Holm's p over their family.

    ``primary`` = (variant label, reference label, metric): every comparison is tested on that metric; the
    family is the others with a p-value (n ≥ 2), m of them. Example: p = 0.01, 0.04, 0.03, 0.005 for
    four others give Holm p = 0.03, 0.06, 0.06, 0.02: two resolved at 0.05.
    """
    variant, reference, metric = primary
    measured = [(c, c.differences[metric]) for c in found if metric in c.differences]
    is_primary = [c.variant.label == variant and c.reference.label == reference for c, _ in measured]
    family = [i for i, (_, d) in enumerate(measured) if not is_primary[i] and d.p_value is not None]
    adjusted = dict(zip(family, holm([measured[i][1].p_value for i in family])))
    rows = []
    for i, (comparison, difference) in enumerate(measured):
        p = difference.p_value
        applies = p if is_primary[i] else adjusted.get(i)
        resolved = applies is not None and applies < alpha
        rows.append(Resolution(comparison, difference, is_primary[i], p, adjusted.get(i), resolved))
    return sorted(rows, key=lambda t: not t.primary)


@dataclass(frozen=True)
class Collapses:
    """A row's jobs (its runs and its failed jobs), how many collapsed, the mean over its runs and the median
    over every job (a collapsed job without a finite value counting as +∞)."""

    label: str
    jobs: int
    collapsed: int
    mean: Cell | None
    median: Median

    @property
    def rate(self) -> float:
        return self.collapsed / self.jobs


def _average(block: dict[str, dict[str, float]], metric: str) -> float | None:
    """A block's test-average value, else the mean over its sequences (None when one lacks it)."""
    if metric in block.get(AVERAGE, {}):
        return block[AVERAGE][metric]
    values = [v.get(metric) for seq, v in block.items() if seq != AVERAGE]
    return math.fsum(values) / len(values) if values and None not in values else None


def is_collapsed(run: JobRun, bar: float | None, metric: str = "t_rel") -> bool:
    """Whether a job collapsed: it failed, or its test-average ``metric`` is not finite or ≥ ``bar``.

    ``bar``: the straight-motion baseline's value on the same sequences (None: none known). Example: t_rel
    47.0 against straight motion's 46.8 collapsed (worse than driving straight on); 15.0 did not.
    """
    value = _average(run.test, metric) if run.status == "ok" else None
    return value is None or not math.isfinite(value) or (bar is not None and value >= bar)


def _failed_label(row: Row) -> str:
    """``mlf (lr=1, seed=2) [job 3]`` → ``mlf (lr=1)``: the row its job would have joined."""
    label, seed = row.label.rsplit(" [job ", 1)[0], row.params.get("seed")
    return label.replace(f", seed={seed})", ")").replace(f" (seed={seed})", "")


def collapse_table(table: ReportTable, metric: str = "t_rel") -> list[Collapses]:
    """Per variant row (and per variant whose every job failed): jobs, collapsed jobs, mean, median.

    A collapsed run stays in its row: the mean is the table's cell (its runs); the median and its
    bootstrap interval run over every job, a collapsed one without a finite value counting as +∞.
    """
    table_bar = next((r.cells[f"avg_{metric}"].mean for r in table.rows
                      if r.kind == "baseline" and f"avg_{metric}" in r.cells), None)
    groups: dict[tuple[str, tuple], tuple[str, Row | None, list[JobRun]]] = {
        (row.fusion, tuple(sorted(row.params.items()))): (row.label, row, list(row.runs))
        for row in table.rows if row.kind == "variant"}
    for row in (r for r in table.rows if r.kind == "failed"):
        key = (row.fusion, tuple(sorted((k, v) for k, v in row.params.items() if k != "seed")))
        groups.setdefault(key, (_failed_label(row), None, []))[2].extend(row.runs)
    found = []
    for label, row, runs in groups.values():
        bars = [(_average(run.baseline, metric) if run.baseline else None) for run in runs]
        collapsed = sum(is_collapsed(run, table_bar if bar is None else bar, metric) for run, bar in zip(runs, bars))
        raw = [_average(run.test, metric) if run.status == "ok" else None for run in runs]
        values = [v if v is not None and math.isfinite(v) else math.inf for v in raw]
        cell = row.cells.get(f"avg_{metric}") if row is not None else None
        found.append(Collapses(label, len(runs), collapsed, cell, bootstrap_median(values)))
    return found
