"""Turn a Hydra multirun folder into the paper's fusion-comparison table, with its uncertainty.

``python -m fusionvo.report DIR`` (or ``dir=DIR``) reads every job of the sweep
(``DIR/<job>/{metrics.json,config.yaml,.hydra/overrides.yaml,trajectories/NN.txt}``), groups the jobs
into rows (one per study variant and per value of any other swept key, seeds pooled), and writes
``DIR/report.md``, ``DIR/report.csv`` and ``DIR/plots/``.

The parts: :mod:`~fusionvo.report.records` (collect the jobs' run records), :mod:`~fusionvo.report.table`
and :mod:`~fusionvo.report.compare` (pure: the table, the paired differences, RPE per condition, with
:mod:`~fusionvo.report.stats`' intervals), :mod:`~fusionvo.report.render` (Markdown, CSV, terminal),
:mod:`~fusionvo.report.figures` (plots) and :mod:`~fusionvo.report.cli` (the entry point).
"""

from fusionvo.report.cli import _positional_to_override, main, make_report
from fusionvo.report.compare import comparisons
from fusionvo.report.conditions import condition_table
from fusionvo.report.labels import PAPER_ORDER
from fusionvo.report.records import JobRun, collect_runs, read_job
from fusionvo.report.render import format_cell, to_markdown, write_csv, write_report
from fusionvo.report.stats import mean_interval, paired_difference, t_quantile
from fusionvo.report.table import BASELINE_LABEL, Cell, Column, ReportTable, Row, build_table

__all__ = [
    "BASELINE_LABEL", "PAPER_ORDER", "Cell", "Column", "JobRun", "ReportTable", "Row", "_positional_to_override",
    "build_table", "collect_runs", "comparisons", "condition_table", "format_cell", "main", "make_report",
    "mean_interval", "paired_difference", "read_job", "t_quantile", "to_markdown", "write_csv", "write_report",
]
