"""Rendering a study: ``report.md`` (tables, methods, plots), ``report.csv`` and the terminal table."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

from fusionvo.report.compare import DIFFERENCE_METRICS, Comparison, comparisons
from fusionvo.report.conditions import CONDITION_METRICS, condition_table
from fusionvo.report.sources import commits_line, cost_line, depth_start_line, machines_line
from fusionvo.report.straight import against_straight, straight_markdown
from fusionvo.report.table import AVERAGE, RUN, Cell, ReportTable, Row, metric_decimals

METHODS = (
    "Intervals: 95 % Student-t intervals over seeds, mean ± t(0.975, n−1)·s/√n (s: sample std, ddof=1); "
    "none for n = 1. Paired differences: for each seed both rows ran, d = variant − reference (same seed = "
    "same data order and same initialisation of the shared parts); the interval is that of the mean of d. "
    "Lower is better for every metric, so a negative Δ favours the variant; **n.d.** (not distinguishable): "
    "the interval contains 0, or n < 2.\n"
)


def format_cell(cell: Cell | None, decimals: int = 2) -> str:
    """``"11.34"`` for one seed, ``"11.34 ± 0.52"`` for several, ``"—"`` when absent, ``"n/a"`` for NaN."""
    if cell is None:
        return "—"
    if not math.isfinite(cell.mean):
        return "n/a"  # undefined for some seed (e.g. t_rel of a sequence shorter than 100 m)
    if cell.std is None:
        return f"{cell.mean:.{decimals}f}"
    return f"{cell.mean:.{decimals}f} ± {cell.std:.{decimals}f}"


def _n_text(row: Row) -> str:
    return "—" if row.kind == "baseline" else str(row.n)


def to_markdown(table: ReportTable, decimals: int = 2) -> str:
    """The table in GitHub Markdown, the best mean of each column in bold."""
    header = ["variant", "n", *[c.title for c in table.columns], "status"]
    lines = [
        "| " + " | ".join(header) + " |",
        "|" + "|".join([":---", "---:", *["---:"] * len(table.columns), ":---"]) + "|",
    ]
    for i, row in enumerate(table.rows):
        cells = []
        for column in table.columns:
            text = format_cell(row.cells.get(column.key), column.decimals(decimals))
            cells.append(f"**{text}**" if i in table.best.get(column.key, set()) else text)
        lines.append("| " + " | ".join([row.label, _n_text(row), *cells, row.status]) + " |")
    return "\n".join(lines) + "\n"


def csv_header(table: ReportTable) -> list[str]:
    """CSV columns: row identity, then ``<col>`` (mean), ``<col>_std`` and the 95 % interval per metric column."""
    metric_cols = [name for c in table.columns for name in (c.key, f"{c.key}_std", f"{c.key}_ci_low", f"{c.key}_ci_high")]
    return ["label", "kind", "fusion", "params", "n", "seeds", "status", *metric_cols]


def write_csv(table: ReportTable, path: Path) -> None:
    """Full-precision CSV (floats as ``repr``, so values parse back exactly)."""
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(csv_header(table))
        for row in table.rows:
            values: list[str] = []
            for column in table.columns:
                cell = row.cells.get(column.key)
                values.append("" if cell is None else repr(cell.mean))
                values.append("" if cell is None or cell.std is None else repr(cell.std))
                values.append("" if cell is None or cell.low is None else repr(cell.low))
                values.append("" if cell is None or cell.high is None else repr(cell.high))
            writer.writerow(
                [
                    row.label,
                    row.kind,
                    row.fusion,
                    ";".join(f"{k}={v}" for k, v in row.params.items()),
                    row.n,
                    ";".join("" if s is None else str(s) for s in row.seeds),
                    row.status,
                    *values,
                ]
            )


def print_table(table: ReportTable, title: str, decimals: int = 2) -> None:
    """Print the table with rich (best cells bold green)."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    rich_table = Table(title=title, show_lines=False)
    rich_table.add_column("variant", style="cyan", no_wrap=True)
    rich_table.add_column("n", justify="right")
    for column in table.columns:
        rich_table.add_column(column.title.replace(" ", "\n", 1), justify="right", no_wrap=True)
    rich_table.add_column("status")
    for i, row in enumerate(table.rows):
        cells = []
        for column in table.columns:
            text = format_cell(row.cells.get(column.key), column.decimals(decimals))
            cells.append(f"[bold green]{text}[/]" if i in table.best.get(column.key, set()) else text)
        status = escape(row.status) if row.kind != "failed" else f"[red]{escape(row.status)}[/]"
        rich_table.add_row(escape(row.label), _n_text(row), *cells, status)
    console = Console()
    if not console.is_terminal:
        console = Console(width=max(console.width, 320))  # logs and pipes: never crop the numbers
    console.print(rich_table)
    for note in table.notes:
        console.print(f"[yellow]note:[/] {escape(note)}")


def format_interval(cell: Cell | None, decimals: int = 2) -> str:
    """``"11.34 [10.10, 12.58]"``; a single value when the interval is undefined (n = 1)."""
    if cell is None:
        return "—"
    if not math.isfinite(cell.mean):
        return "n/a"
    if cell.low is None or cell.high is None:
        return f"{cell.mean:.{decimals}f} (n={cell.n})"
    return f"{cell.mean:.{decimals}f} [{cell.low:.{decimals}f}, {cell.high:.{decimals}f}]"


def _markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join([":---", *["---:"] * (len(header) - 1)]) + "|"]
    return "\n".join([*lines, *("| " + " | ".join(row) + " |" for row in rows)]) + "\n"


def intervals_markdown(table: ReportTable, decimals: int = 2) -> str:
    """The average columns of every variant as mean [95 % interval]."""
    columns = [c for c in table.columns if c.seq in (AVERAGE, RUN)]
    rows = [[row.label, str(row.n), *[format_interval(row.cells.get(c.key), c.decimals(decimals)) for c in columns]]
            for row in table.rows if row.kind == "variant"]
    return _markdown_table(["variant", "n", *[c.title for c in columns]], rows)


def _difference_text(comparison: Comparison, metric: str, decimals: int) -> str:
    found = comparison.differences.get(metric)
    if found is None:
        return "—"
    text = format_interval(found.interval, metric_decimals(metric, decimals))
    return text if found.distinguishable else f"{text} n.d."


def differences_markdown(found: Sequence[Comparison], decimals: int = 2) -> str:
    """One row per comparison: the paired difference of each metric with its interval."""
    metrics = [(m, t) for m, t in DIFFERENCE_METRICS if any(m in c.differences for c in found)]
    rows = [[c.label, str(max((d.interval.n for d in c.differences.values()), default=0)),
             *[_difference_text(c, m, decimals) for m, _ in metrics]] for c in found]
    return _markdown_table(["comparison", "pairs", *[t for _, t in metrics]], rows)


def conditions_markdown(table: ReportTable, decimals: int = 3) -> str | None:
    """RPE per camera condition of the test sequences (average over them), one row per variant."""
    present, rows = condition_table(table)
    if not rows:
        return None
    keys = [(m, c) for m, _ in CONDITION_METRICS for c in present]
    titles = [f"{dict(CONDITION_METRICS)[m]} {c}" for m, c in keys]
    body = [[r.label, "—" if r.n is None else str(r.n),
             *[format_cell(r.cells.get(k), decimals) for k in keys]] for r in rows]
    return _markdown_table(["variant", "n", *titles], body)


def _relative(path: Path, out: Path) -> str:
    return (Path(path).relative_to(out) if Path(path).is_relative_to(out) else Path(path)).as_posix()


def write_report(
    table: ReportTable,
    out_dir: str | Path,
    decimals: int = 2,
    plots: Sequence[Path] = (),
    title: str = "Fusion study",
    figure: tuple[Path, str] | None = None,
    heldout: ReportTable | None = None,
) -> dict[str, Path]:
    """Write ``report.md`` (tables, methods, plot links) and ``report.csv`` into ``out_dir``.

    ``figure``: the per-frame error figure and its caption, shown under the condition table. ``heldout``:
    the held-out protocol's table (:mod:`fusionvo.report.heldout`), where the primary comparison is made.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md_path, csv_path = out / "report.md", out / "report.csv"
    parts = [
        f"# {title}\n",
        "Rows: pose-net variants (paper order), the constant straight-motion baseline, failed jobs. "
        "Cells: mean ± std over seeds (std with ddof=1; a single value when n = 1). "
        "Bold: lowest mean of the column among the variants. RMSE = ATE RMSE (m), t_rel in %, "
        "r_rel in deg/100 m, RPE per frame pair (m, deg); depth abs_rel of the depth net (median-scaled); "
        "exchanged % = exchanged share of the exchangeable channels, mean over CE layers and streams "
        f"(mlf only). {decimals} decimals; RPE and abs_rel {decimals + 1}.\n",
        depth_start_line(table),
        commits_line(table),
        machines_line(table),
        cost_line(table, out),
        to_markdown(table, decimals),
    ]
    if table.notes:
        parts.append("\n".join(f"- note: {note}" for note in table.notes) + "\n")
    parts += ["## 95 % intervals over seeds (test average)\n", intervals_markdown(table, decimals)]
    found = comparisons(table)
    if found:
        parts += ["## Paired differences\n", differences_markdown(found, decimals)]
    parts.append(METHODS)
    from fusionvo.report.power import study_sections  # imports this module's formatting
    primary_table, primary_found = table, found
    if heldout is not None:
        held = primary_found = comparisons(heldout)
        primary_table = heldout
        parts += ["## Held-out test (the primary protocol)\n", "Each job's checkpoint on drives nothing was trained, "
                  "validated or tuned on (heldout.json); the tables above are the test sequences of the training "
                  "data.\n", to_markdown(heldout, decimals), intervals_markdown(heldout, decimals)]
        parts += ["### Paired differences (held-out)\n", differences_markdown(held, decimals)] if held else []
    protocol = "held-out average" if heldout is not None else "test average"
    parts += study_sections(primary_table, primary_found, decimals, protocol=protocol)
    parts += straight_markdown(against_straight(primary_table), protocol)
    if heldout is not None:
        parts += straight_markdown(against_straight(table), "test average")
    conditions = conditions_markdown(table, max(decimals, 3))
    if conditions is not None:
        parts += ["## RPE by camera condition (test sequences)\n",
                  "A frame pair counts to a hard condition when either frame lies in its section "
                  "(conditions.json of the test sequences; KITTI: all normal).\n", conditions]
    if figure is not None:
        parts.append(f"![{figure[0].stem}]({_relative(figure[0], out)})\n\n{figure[1]}\n")
    parts += [f"![{Path(plot).stem}]({_relative(plot, out)})\n" for plot in plots]
    md_path.write_text("\n".join(parts))
    write_csv(table, csv_path)
    return {"markdown": md_path, "csv": csv_path}
