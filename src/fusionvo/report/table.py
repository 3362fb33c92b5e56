"""The comparison table of a study (pure: records in, table out; no files).

Rows group jobs by variant × every other swept key (seeds pooled) in the paper's order, then the
straight-motion baseline, then one row per failed job. A cell is the mean, std (ddof=1), n and the
95 % t-interval over the seeds (:mod:`fusionvo.report.stats`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from fusionvo.report.labels import fusion_rank, param_sort_value, row_label, short_paths, swept_keys
from fusionvo.report.records import AVERAGE, JobRun
from fusionvo.report.stats import Interval, mean_interval

# (metrics.json key, column title) in the paper's order; every metric is "lower is better".
METRICS: tuple[tuple[str, str], ...] = (
    ("ate_rmse", "RMSE (m)"),
    ("t_rel", "t_rel (%)"),
    ("r_rel", "r_rel (deg/100m)"),
)
# metrics shown for the average only (per-frame errors, where straight motion is the bar to beat)
AVERAGE_ONLY_METRICS: tuple[tuple[str, str], ...] = (("rpe_trans", "RPE t (m)"), ("rpe_rot", "RPE r (deg)"))
# per-run values from metrics.json: the test depth error and the channel exchange (mlf)
RUN = "run"
RUN_METRICS: tuple[tuple[str, str], ...] = (("abs_rel", "depth abs_rel"), ("exchanged", "exchanged %"))
NOT_RANKED = frozenset({"exchanged"})  # no "lower is better" for these
#: Metrics a tenth the size of the others (m and deg per frame pair, depth abs_rel): one more digit each,
#: so a row against the straight-motion bar (RPE t 0.169 m) prints apart from it.
FINE_METRICS = frozenset({"rpe_trans", "rpe_rot", "abs_rel"})
BASELINE_LABEL = "straight (baseline)"


#: One metric over the seeds of a row: mean, std (None for one seed), n, 95 % interval (None for one).
Cell = Interval


@dataclass
class Row:
    """One table row: a variant (seeds pooled), the straight-motion baseline, or a failed job."""

    label: str
    kind: str  # "variant" | "baseline" | "failed"
    fusion: str
    params: dict[str, str]
    runs: list[JobRun]
    status: str
    cells: dict[str, Cell] = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of successful seeds behind the row (0 for failed rows)."""
        return len(self.runs) if self.kind == "variant" else (0 if self.kind == "failed" else 1)

    @property
    def seeds(self) -> list[int | None]:
        return [run.seed for run in self.runs]


def metric_decimals(metric: str, decimals: int = 2) -> int:
    """The digits ``metric`` prints with: ``decimals``, one more for :data:`FINE_METRICS`.

    >>> metric_decimals("t_rel"), metric_decimals("rpe_trans")
    (2, 3)
    """
    return decimals + 1 if metric in FINE_METRICS else decimals


@dataclass
class Column:
    """A table column: ``metric`` of test sequence ``seq`` (``"average"`` for the average)."""

    seq: str
    metric: str

    @property
    def key(self) -> str:
        return f"{'avg' if self.seq == AVERAGE else self.seq}_{self.metric}"

    def decimals(self, decimals: int = 2) -> int:
        return metric_decimals(self.metric, decimals)

    @property
    def title(self) -> str:
        if self.seq == RUN:
            return dict(RUN_METRICS)[self.metric]
        title = dict(METRICS + AVERAGE_ONLY_METRICS)[self.metric]
        return f"{'Avg.' if self.seq == AVERAGE else self.seq} {title}"


@dataclass
class ReportTable:
    """The comparison table: rows in paper order, columns per sequence, best cells per column."""

    sequences: list[str]
    columns: list[Column]
    rows: list[Row]
    best: dict[str, set[int]]  # column key -> indices (into rows) of the best variant rows
    notes: list[str] = field(default_factory=list)


def _run_values(run_block: dict[str, dict[str, float]], sequences: list[str], column: Column) -> float | None:
    """One run's value for a column; the average falls back to the mean over the sequences."""
    if column.seq in run_block and column.metric in run_block[column.seq]:
        return run_block[column.seq][column.metric]
    if column.seq == AVERAGE:
        values = [run_block[s][column.metric] for s in sequences if column.metric in run_block.get(s, {})]
        if values and len(values) == len(sequences):
            return float(np.mean(values))
    return None


def _aggregate(blocks: list[dict[str, dict[str, float]]], sequences: list[str], columns: list[Column]):
    cells: dict[str, Cell] = {}
    for column in columns:
        values = [v for b in blocks if (v := _run_values(b, sequences, column)) is not None]
        if not values:
            continue
        cells[column.key] = mean_interval(values)
    return cells


def _same_block(a: dict[str, dict[str, float]], b: dict[str, dict[str, float]]) -> bool:
    """Equal metric blocks, NaN equal to NaN (JSON null), up to float round-off."""
    if a.keys() != b.keys() or any(a[k].keys() != b[k].keys() for k in a):
        return False
    return all(
        np.isclose(a[k][m], b[k][m], rtol=1e-9, atol=0.0, equal_nan=True) for k in a for m in a[k]
    )


def build_table(runs: Sequence[JobRun]) -> ReportTable:
    """Group jobs into rows (fusion × other swept keys; seeds pooled) and aggregate the metrics.

    Args:
        runs: jobs from :func:`collect_runs`.

    Returns:
        The table: variant rows in paper order, then the straight-motion baseline row, then one
        row per failed/missing job. ``best`` marks the lowest mean of each column among variants.
    """
    if not runs:
        raise ValueError("build_table needs at least one job; got an empty list")
    ok_runs = [r for r in runs if r.status == "ok"]
    sequences = sorted({seq for r in ok_runs for seq in r.test if seq != AVERAGE})
    columns = [Column(seq, m) for seq in [*sequences, AVERAGE] for m, _ in METRICS]
    columns += [Column(AVERAGE, m) for m, _ in AVERAGE_ONLY_METRICS]
    columns += [Column(RUN, m) for m, _ in RUN_METRICS if any(m in r.run_values for r in ok_runs)]
    swept = swept_keys(runs)
    short = short_paths(runs, swept)
    notes: list[str] = []

    groups: dict[tuple[str, tuple], list[JobRun]] = {}
    for run in ok_runs:
        params = tuple((k, run.overrides.get(k)) for k in swept)
        groups.setdefault((run.fusion, params), []).append(run)

    def group_order(item: tuple[tuple[str, tuple], list[JobRun]]):
        (fusion, params), _ = item
        return (fusion_rank(fusion), [param_sort_value(v) for _, v in params])

    rows: list[Row] = []
    for (fusion, params), members in sorted(groups.items(), key=group_order):
        params_dict = {k: v for k, v in params if v is not None}
        seeds = [r.seed for r in members]
        if len(set(seeds)) < len(seeds):
            notes.append(f"{row_label(fusion, params_dict, short)}: several jobs share a seed ({seeds}); all are pooled")
        rows.append(
            Row(
                label=row_label(fusion, params_dict, short),
                kind="variant",
                fusion=fusion,
                params=params_dict,
                runs=members,
                status="ok",
                cells=_aggregate([{**r.test, RUN: r.run_values} for r in members], sequences, columns),
            )
        )
        partial = [c.title for c in columns if c.key in rows[-1].cells and rows[-1].cells[c.key].n < len(members)]
        if partial:
            notes.append(f"{rows[-1].label}: {', '.join(partial)} cover fewer than its {len(members)} jobs")

    best: dict[str, set[int]] = {}
    for column in columns:
        if column.metric in NOT_RANKED:
            continue
        means = {i: row.cells[column.key].mean for i, row in enumerate(rows) if column.key in row.cells}
        finite = {i: m for i, m in means.items() if math.isfinite(m)}
        if finite:
            lowest = min(finite.values())
            best[column.key] = {i for i, m in finite.items() if m == lowest}

    with_baseline = [r for r in ok_runs if r.baseline]
    if with_baseline:
        reference = with_baseline[0]
        rows.append(
            Row(
                label=BASELINE_LABEL,
                kind="baseline",
                fusion="straight",
                params={},
                runs=[reference],
                status="ok",
                cells=_aggregate([reference.baseline], sequences, columns),
            )
        )
        differing = [r.job for r in with_baseline[1:] if not _same_block(r.baseline, reference.baseline)]
        if differing:
            notes.append(
                f"baseline_straight differs between jobs (shown: job {reference.job}; differing: {differing})"
            )

    for run in runs:
        if run.status == "ok":
            continue
        params_dict = {k: run.overrides[k] for k in swept if k in run.overrides}
        if run.seed is not None:
            params_dict["seed"] = str(run.seed)
        rows.append(
            Row(
                label=f"{row_label(run.fusion, params_dict, short)} [job {run.job}]",
                kind="failed",
                fusion=run.fusion,
                params=params_dict,
                runs=[run],
                status=f"{run.status}: {run.error}",
            )
        )
    return ReportTable(sequences=sequences, columns=columns, rows=rows, best=best, notes=notes)
