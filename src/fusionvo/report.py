"""Turn a Hydra multirun folder into the paper's fusion-comparison table.

``python -m fusionvo.report DIR`` (or ``dir=DIR``) reads every job of the sweep
(``DIR/<job>/{metrics.json,.hydra/config.yaml,.hydra/overrides.yaml,trajectories/NN.txt}``),
groups the jobs into rows (one per fusion variant and per value of any other swept key, seeds
pooled), and writes ``DIR/report.md``, ``DIR/report.csv`` and ``DIR/plots/trajectory_NN.png``.

Rows follow the paper's order (rgb, depth, early, late, middle, mlf); columns are ATE RMSE,
t_rel and r_rel per test sequence, then their average. Several seeds give ``mean ± std``
(std with ddof=1). Failed or killed jobs stay visible as failed rows.
"""

from __future__ import annotations

import csv
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, ListConfig, OmegaConf

from fusionvo.utils.cli import CONF_DIR, fail, one_line_errors

PAPER_ORDER: tuple[str, ...] = ("rgb", "depth", "early", "late", "middle", "mlf")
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
AVERAGE = "average"
BASELINE_LABEL = "straight (baseline)"
# Config locations that may name the pose-net variant, tried in order after metrics.json "fusion".
FUSION_CONFIG_KEYS: tuple[str, ...] = ("fusion.name", "model.pose_net.name", "pose_net.name", "fusion")
# Override keys that select the variant or the seed: they never become part of a row label.
FUSION_OVERRIDE_KEYS = frozenset({"fusion", "fusion.name", "model.pose_net.name", "pose_net.name", "variant"})


@dataclass
class JobRun:
    """One job of a multirun, as read from its folder.

    ``test``/``baseline`` map a sequence id (e.g. ``"09"``, and ``"average"``) to
    ``{"ate_rmse", "t_rel", "r_rel", ...}``; both are empty for failed or missing jobs.
    """

    job_dir: Path
    job: str
    status: str  # "ok" | "failed" | "missing"
    error: str | None
    fusion: str
    seed: int | None
    overrides: dict[str, str]
    test: dict[str, dict[str, float]] = field(default_factory=dict)
    baseline: dict[str, dict[str, float]] = field(default_factory=dict)
    config: DictConfig | None = None
    launch_dir: Path | None = None  # where training was started (hydra.runtime.cwd): base of relative paths
    run_values: dict[str, float] = field(default_factory=dict)  # RUN_METRICS of this job
    depth_init: str | None = None  # the checkpoint the depth net started from

    def trajectory_path(self, seq: str) -> Path:
        """Predicted camera-to-world trajectory of test sequence ``seq`` (KITTI format)."""
        return self.job_dir / "trajectories" / f"{seq}.txt"


@dataclass
class Cell:
    """Aggregate of one metric over the seeds of a row; ``std`` is None for a single seed."""

    mean: float
    std: float | None
    n: int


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


@dataclass
class Column:
    """A table column: ``metric`` of test sequence ``seq`` (``"average"`` for the average)."""

    seq: str
    metric: str

    @property
    def key(self) -> str:
        return f"{'avg' if self.seq == AVERAGE else self.seq}_{self.metric}"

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


# --------------------------------------------------------------------------- reading jobs


def _first_line(text: str | None) -> str:
    """First non-empty line of an error message (tracebacks are long; a table cell is not)."""
    for line in (text or "").splitlines():
        if line.strip():
            return line.strip()
    return "no error message recorded"


def _read_overrides(path: Path) -> dict[str, str]:
    """``.hydra/overrides.yaml`` (a list of ``key=value`` strings) as a dict; {} when absent."""
    if not path.is_file():
        return {}
    raw = OmegaConf.load(path)
    if not isinstance(raw, ListConfig):
        raise ValueError(f"{path}: expected a YAML list of 'key=value' overrides, got {type(raw).__name__}")
    overrides: dict[str, str] = {}
    for item in raw:
        key, sep, value = str(item).partition("=")
        if not sep:
            raise ValueError(f"{path}: override {item!r} is not of the form key=value")
        overrides[key.lstrip("+~")] = value
    return overrides


def _select(config: DictConfig | None, key: str) -> Any:
    """``OmegaConf.select`` that treats unresolvable interpolations (``${hydra:...}``) as absent."""
    if config is None:
        return None
    try:
        return OmegaConf.select(config, key, throw_on_resolution_failure=False)
    except Exception:  # noqa: BLE001 - a broken interpolation just means "not available here"
        return None


def _fusion_of(metrics: dict[str, Any], config: DictConfig | None, overrides: dict[str, str]) -> str:
    """The job's study row: metrics.json's variant (conf/variant/) or fusion, then the config, then the overrides."""
    for key in ("variant", "fusion"):
        if isinstance(metrics.get(key), str):
            return metrics[key]
    for key in FUSION_CONFIG_KEYS:
        value = _select(config, key)
        if isinstance(value, str):
            return value
    for key in FUSION_OVERRIDE_KEYS:
        if key in overrides:
            return overrides[key]
    return "unknown"


def _seed_of(metrics: dict[str, Any], config: DictConfig | None, overrides: dict[str, str]) -> int | None:
    for value in (metrics.get("seed"), _select(config, "seed"), overrides.get("seed")):
        if value is not None:
            try:
                return int(value)
            except (TypeError, ValueError):
                continue
    return None


def _metric_block(raw: Any, path: Path, name: str) -> dict[str, dict[str, float]]:
    """Validate a ``{"09": {"t_rel": ..}, ..., "average": {..}}`` block of metrics.json."""
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: '{name}' must map sequence ids to metric dicts, got {type(raw).__name__}")
    block: dict[str, dict[str, float]] = {}
    for seq, values in raw.items():
        if not isinstance(values, dict):
            raise ValueError(f"{path}: '{name}.{seq}' must be a dict of metrics, got {values!r}")
        # null is how metrics.json stores NaN (e.g. t_rel of a sequence shorter than 100 m)
        block[str(seq)] = {
            k: float("nan") if v is None else float(v) for k, v in values.items() if v is None or isinstance(v, int | float)
        }
    return block


def _is_job_dir(path: Path) -> bool:
    return path.is_dir() and ((path / ".hydra").is_dir() or (path / "metrics.json").is_file())


def _job_sort_key(path: Path) -> tuple[int, str]:
    # Hydra numbers jobs 0, 1, ..., 10: sort numerically, not as strings.
    return (int(path.name), "") if path.name.isdigit() else (sys.maxsize, path.name)


def read_job(job_dir: Path) -> JobRun:
    """Read one job folder; a missing metrics.json gives a ``status="missing"`` job, never an error."""
    job_dir = Path(job_dir)
    # fusionvo.train also writes the resolved config next to metrics.json; Hydra's copy keeps ${...}.
    config_path = next(
        (p for p in (job_dir / "config.yaml", job_dir / ".hydra" / "config.yaml") if p.is_file()), None
    )
    config = OmegaConf.load(config_path) if config_path is not None else None
    if config is not None and not isinstance(config, DictConfig):
        raise ValueError(f"{config_path}: expected a YAML mapping, got {type(config).__name__}")
    overrides = _read_overrides(job_dir / ".hydra" / "overrides.yaml")
    hydra_path = job_dir / ".hydra" / "hydra.yaml"
    launch_dir = _select(OmegaConf.load(hydra_path), "hydra.runtime.cwd") if hydra_path.is_file() else None
    metrics_path = job_dir / "metrics.json"
    metrics: dict[str, Any] = {}
    status, error = "ok", None
    if not metrics_path.is_file():
        status, error = "missing", "metrics.json not found (job killed or still running?)"
    else:
        try:
            metrics = json.loads(metrics_path.read_text())
        except json.JSONDecodeError as exc:
            status, error = "failed", f"metrics.json is not valid JSON ({exc})"
        if status == "ok" and not isinstance(metrics, dict):
            status, error, metrics = "failed", "metrics.json does not hold a JSON object", {}
    test: dict[str, dict[str, float]] = {}
    baseline: dict[str, dict[str, float]] = {}
    if status == "ok":
        recorded = str(metrics.get("status", "ok"))
        test = _metric_block(metrics.get("test"), metrics_path, "test")
        baseline = _metric_block(metrics.get("baseline_straight"), metrics_path, "baseline_straight")
        if recorded != "ok":
            status, error = "failed", _first_line(metrics.get("error"))
            if recorded != "failed":
                error = f"status {recorded!r}: {error}"
        elif not [seq for seq in test if seq != AVERAGE]:
            status, error = "failed", "metrics.json has status 'ok' but no per-sequence 'test' results"
    run_values: dict[str, float] = {}
    if status == "ok":
        depth = metrics.get("test_depth")
        if isinstance(depth, dict) and isinstance(depth.get("abs_rel"), int | float):
            run_values["abs_rel"] = float(depth["abs_rel"])
        exchange = metrics.get("exchange")
        if isinstance(exchange, dict) and isinstance(exchange.get("mean_exchangeable"), int | float):
            run_values["exchanged"] = 100.0 * float(exchange["mean_exchangeable"])
    return JobRun(
        run_values=run_values,
        depth_init=metrics.get("depth_init") if isinstance(metrics.get("depth_init"), str) else None,
        job_dir=job_dir,
        job=job_dir.name,
        status=status,
        error=None if error is None else _first_line(error),
        fusion=_fusion_of(metrics, config, overrides),
        seed=_seed_of(metrics, config, overrides),
        overrides=overrides,
        test=test if status == "ok" else {},
        baseline=baseline,
        config=config,
        launch_dir=Path(launch_dir) if isinstance(launch_dir, str) else None,
    )


def collect_runs(directory: str | Path) -> list[JobRun]:
    """Read every job of a Hydra multirun folder (or a single run folder), in job order.

    Raises:
        FileNotFoundError: ``directory`` does not exist.
        ValueError: it holds no job folder (no ``.hydra/`` nor ``metrics.json`` anywhere).
    """
    root = Path(directory)
    if not root.is_dir():
        raise FileNotFoundError(f"multirun folder {root} does not exist (expected DIR/<job>/metrics.json)")
    job_dirs = sorted((p for p in root.iterdir() if _is_job_dir(p)), key=_job_sort_key)
    if not job_dirs and _is_job_dir(root):
        job_dirs = [root]  # a single (non-multirun) run folder
    if not job_dirs:
        raise ValueError(
            f"{root} holds no job folders: expected Hydra multirun jobs DIR/<n>/ with .hydra/ or metrics.json"
        )
    return [read_job(p) for p in job_dirs]


# --------------------------------------------------------------------------- building the table


def _swept_keys(runs: Sequence[JobRun]) -> list[str]:
    """Override keys whose value differs between jobs, except the fusion and seed keys."""
    keys = sorted({k for run in runs for k in run.overrides})
    swept = []
    for key in keys:
        if key in FUSION_OVERRIDE_KEYS or key.split(".")[-1] == "seed" or key.startswith("hydra."):
            continue
        if len({run.overrides.get(key) for run in runs}) > 1:
            swept.append(key)
    return swept


def _fusion_rank(fusion: str) -> tuple[int, str]:
    return (PAPER_ORDER.index(fusion), "") if fusion in PAPER_ORDER else (len(PAPER_ORDER), fusion)


def _label(fusion: str, params: dict[str, str]) -> str:
    extra = ", ".join(f"{k}={v}" for k, v in params.items() if v is not None)
    return f"{fusion} ({extra})" if extra else fusion


def _param_sort_value(value: str | None) -> tuple[int, float, str]:
    # Numeric sweep values in numeric order (1e-3 before 1e-2), others alphabetically.
    if value is None:
        return (0, 0.0, "")
    try:
        return (1, float(value), value)
    except ValueError:
        return (2, 0.0, value)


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
        arr = np.asarray(values, dtype=np.float64)
        std = float(np.std(arr, ddof=1)) if arr.size >= 2 else None
        cells[column.key] = Cell(mean=float(np.mean(arr)), std=std, n=int(arr.size))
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
    swept = _swept_keys(runs)
    notes: list[str] = []

    groups: dict[tuple[str, tuple], list[JobRun]] = {}
    for run in ok_runs:
        params = tuple((k, run.overrides.get(k)) for k in swept)
        groups.setdefault((run.fusion, params), []).append(run)

    def group_order(item: tuple[tuple[str, tuple], list[JobRun]]):
        (fusion, params), _ = item
        return (_fusion_rank(fusion), [_param_sort_value(v) for _, v in params])

    rows: list[Row] = []
    for (fusion, params), members in sorted(groups.items(), key=group_order):
        params_dict = {k: v for k, v in params if v is not None}
        seeds = [r.seed for r in members]
        if len(set(seeds)) < len(seeds):
            notes.append(f"{_label(fusion, params_dict)}: several jobs share a seed ({seeds}); all are pooled")
        rows.append(
            Row(
                label=_label(fusion, params_dict),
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
                label=f"{_label(run.fusion, params_dict)} [job {run.job}]",
                kind="failed",
                fusion=run.fusion,
                params=params_dict,
                runs=[run],
                status=f"{run.status}: {run.error}",
            )
        )
    return ReportTable(sequences=sequences, columns=columns, rows=rows, best=best, notes=notes)


# --------------------------------------------------------------------------- rendering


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
            text = format_cell(row.cells.get(column.key), decimals)
            cells.append(f"**{text}**" if i in table.best.get(column.key, set()) else text)
        lines.append("| " + " | ".join([row.label, _n_text(row), *cells, row.status]) + " |")
    return "\n".join(lines) + "\n"


def csv_header(table: ReportTable) -> list[str]:
    """CSV columns: row identity, then ``<col>`` (mean) and ``<col>_std`` per metric column."""
    metric_cols = [name for c in table.columns for name in (c.key, f"{c.key}_std")]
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
            text = format_cell(row.cells.get(column.key), decimals)
            cells.append(f"[bold green]{text}[/]" if i in table.best.get(column.key, set()) else text)
        status = escape(row.status) if row.kind != "failed" else f"[red]{escape(row.status)}[/]"
        rich_table.add_row(escape(row.label), _n_text(row), *cells, status)
    console = Console()
    if not console.is_terminal:
        console = Console(width=max(console.width, 320))  # logs and pipes: never crop the numbers
    console.print(rich_table)
    for note in table.notes:
        console.print(f"[yellow]note:[/] {escape(note)}")


# --------------------------------------------------------------------------- plots


def _ground_truth_path(seq: str, runs: Sequence[JobRun], gt_dir: str | Path | None) -> Path | None:
    """``gt_dir/NN.txt`` (or ``gt_dir/poses/NN.txt``), else ``<data.root>/poses/NN.txt`` of a job."""
    if gt_dir is not None:
        for candidate in (Path(gt_dir) / f"{seq}.txt", Path(gt_dir) / "poses" / f"{seq}.txt"):
            if candidate.is_file():
                return candidate
        return None
    for run in runs:
        root = _select(run.config, "data.root")
        if isinstance(root, str):
            candidate = Path(root) / "poses" / f"{seq}.txt"
            if not candidate.is_absolute():
                # Relative roots in a composed config are relative to where training was started.
                candidate = (run.launch_dir or Path.cwd()) / candidate
            if candidate.is_file():
                return candidate
    return None


def _plot_run(row: Row) -> JobRun:
    """The run whose trajectory represents a row: seed 0, else the first seed."""
    for run in row.runs:
        if run.seed == 0:
            return run
    return row.runs[0]


def plot_trajectories(
    table: ReportTable,
    out_dir: str | Path,
    gt_dir: str | Path | None = None,
    alignment: str = "7dof",
) -> tuple[list[Path], list[str]]:
    """Overlay every variant's trajectory on the ground truth, one top-down (x–z) plot per sequence.

    Each variant is drawn from its seed-0 job (else its first seed), re-based and aligned to the
    ground truth (``alignment``, as in the metrics: monocular predictions have an arbitrary scale).

    Returns:
        The written PNG paths and warnings (a sequence without ground truth is not plotted; a
        variant without a trajectory file is left out of the plot).
    """
    from fusionvo.metrics import kitti_odometry_metrics
    from fusionvo.plots import plot_trajectories as plot_topdown
    from fusionvo.trajectory import load_kitti_poses

    out = Path(out_dir)
    variant_rows = [row for row in table.rows if row.kind == "variant"]
    written: list[Path] = []
    warnings: list[str] = []
    for seq in table.sequences:
        gt_path = _ground_truth_path(seq, [r for row in variant_rows for r in row.runs], gt_dir)
        if gt_path is None:
            where = f"gt_dir={gt_dir}" if gt_dir is not None else "<data.root>/poses of the jobs' configs"
            warnings.append(f"sequence {seq}: no ground truth NN.txt found in {where}; no plot (pass gt_dir=)")
            continue
        gt, _ = load_kitti_poses(gt_path)
        gt_rebased = np.linalg.solve(gt[:1], gt)  # the metrics re-base both trajectories to their first pose
        methods: dict[str, np.ndarray] = {}
        for row in variant_rows:
            run = _plot_run(row)
            path = run.trajectory_path(seq)
            if not path.is_file():
                warnings.append(f"sequence {seq}: {row.label} has no trajectory file {path}")
                continue
            poses, frame_ids = load_kitti_poses(path)
            result = kitti_odometry_metrics(poses, gt, alignment=alignment, frame_ids=frame_ids)
            label = row.label if run.seed is None else f"{row.label} (seed {run.seed})"
            methods[label] = result.aligned
        written.append(plot_topdown(gt_rebased, methods, out / f"trajectory_{seq}.png", title=f"Sequence {seq}"))
    return written, warnings


# --------------------------------------------------------------------------- report


def _depth_start_line(table: ReportTable) -> str:
    """Which depth-net start the variants used (``model.depth_init``)."""
    starts = sorted({run.depth_init or "none (fresh depth net)" for row in table.rows if row.kind == "variant"
                     for run in row.runs})
    return f"Depth start (model.depth_init): {'; '.join(starts) if starts else 'n/a'}.\n"


def write_report(
    table: ReportTable,
    out_dir: str | Path,
    decimals: int = 2,
    plots: Sequence[Path] = (),
    title: str = "Fusion study",
) -> dict[str, Path]:
    """Write ``report.md`` (table, notes, plot links) and ``report.csv`` into ``out_dir``."""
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
        "(mlf only).\n",
        _depth_start_line(table),
        to_markdown(table, decimals),
    ]
    if table.notes:
        parts.append("\n".join(f"- note: {note}" for note in table.notes) + "\n")
    for plot in plots:
        rel = Path(plot).relative_to(out) if Path(plot).is_relative_to(out) else Path(plot)
        parts.append(f"![{rel.stem}]({rel.as_posix()})\n")
    md_path.write_text("\n".join(parts))
    write_csv(table, csv_path)
    return {"markdown": md_path, "csv": csv_path}


def make_report(
    directory: str | Path,
    gt_dir: str | Path | None = None,
    alignment: str = "7dof",
    decimals: int = 2,
    plots: bool = True,
    quiet: bool = False,
) -> dict[str, Any]:
    """Collect, tabulate, plot and write the report of a multirun folder; returns the paths."""
    runs = collect_runs(directory)
    table = build_table(runs)
    plot_paths: list[Path] = []
    if plots and table.sequences:
        plot_paths, warnings = plot_trajectories(table, Path(directory) / "plots", gt_dir, alignment)
        table.notes.extend(warnings)
    paths = write_report(table, directory, decimals, plot_paths, title=f"Fusion study: {Path(directory).name}")
    if not quiet:
        print_table(table, title=str(directory), decimals=decimals)
        print(f"wrote {paths['markdown']} and {paths['csv']}" + (f" and {len(plot_paths)} plots" if plots else ""))
    return {"table": table, **paths, "plots": plot_paths}


def _hydra_main(cfg: DictConfig) -> None:
    if OmegaConf.is_missing(cfg, "dir"):
        fail("no multirun folder given: python -m fusionvo.report DIR (or dir=DIR)")
    with one_line_errors():
        make_report(cfg.dir, gt_dir=cfg.gt_dir, alignment=cfg.alignment, decimals=cfg.decimals, plots=cfg.plots)


# Hydra flags whose next argument is their value, not a positional DIR.
_HYDRA_FLAGS_WITH_VALUE = frozenset(
    {"--cfg", "-c", "--package", "-p", "--config-path", "-cp", "--config-name", "-cn", "--config-dir", "-cd"}
)


def _positional_to_override(argv: list[str]) -> list[str]:
    """Let ``python -m fusionvo.report DIR`` mean ``dir=DIR`` (Hydra only takes key=value)."""
    converted: list[str] = []
    for i, arg in enumerate(argv):
        follows_flag = i > 0 and argv[i - 1] in _HYDRA_FLAGS_WITH_VALUE
        if "=" not in arg and not arg.startswith("-") and not follows_flag:
            arg = f"dir={arg}"
        converted.append(arg)
    return converted


def main() -> None:
    import hydra

    sys.argv = [sys.argv[0], *_positional_to_override(sys.argv[1:])]
    hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="report")(_hydra_main)()


if __name__ == "__main__":
    main()
