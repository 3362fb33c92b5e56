"""The study's figures: trajectories per test sequence, and the per-frame error along the hard sections."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fusionvo.report.records import JobRun, _select
from fusionvo.report.table import ReportTable, Row


def _ground_truth_path(seq: str, runs: Sequence[JobRun], gt_dir: str | Path | None) -> Path | None:
    """``gt_dir/NN.txt`` (or ``gt_dir/poses/NN.txt``), else ``<data.root>/poses/NN.txt`` of a job."""
    if gt_dir is not None:
        for candidate in (Path(gt_dir) / f"{seq}.txt", Path(gt_dir) / "poses" / f"{seq}.txt"):
            if candidate.is_file():
                return candidate
        return None
    return _data_file(Path("poses") / f"{seq}.txt", runs)


def _data_file(relative: Path, runs: Sequence[JobRun]) -> Path | None:
    """``<data.root>/relative`` of the first job whose data root holds it."""
    for run in runs:
        root = _select(run.config, "data.root")
        if isinstance(root, str):
            candidate = Path(root) / relative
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
    from fusionvo.trajectory import load_kitti_poses, rebase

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
        gt_rebased = rebase(gt)  # as the metrics re-base both trajectories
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
            methods[label] = result.aligned_in_sequence_frame(gt)
        written.append(plot_topdown(gt_rebased, methods, out / f"trajectory_{seq}.png", title=f"Sequence {seq}"))
    return written, warnings


def plot_condition_errors(
    table: ReportTable,
    out_dir: str | Path,
    sequence: str | None = None,
    variants: Sequence[str] = ("rgb", "mlf"),
    gt_dir: str | Path | None = None,
    alignment: str = "7dof",
) -> tuple[Path | None, str | None, list[str]]:
    """The paper's figure: per-frame translation error along one test sequence, hard sections shaded.

    Args:
        sequence: the test sequence (default: the last one, "10" on KITTI-like splits).
        variants: the rows drawn (their seed-0 job), e.g. ``("rgb", "mlf")``.

    Returns:
        ``(out_dir/rpe_conditions_NN.png or None, its caption naming the shaded sections, warnings)``.
    """
    from fusionvo.metrics import kitti_odometry_metrics
    from fusionvo.metrics.conditions import load_sections
    from fusionvo.plots import plot_rpe_along_sequence
    from fusionvo.trajectory import load_kitti_poses

    seq = sequence or (table.sequences[-1] if table.sequences else None)
    rows = [row for name in variants for row in table.rows if row.kind == "variant" and row.fusion == name]
    if seq is None or not rows:
        return None, None, [f"condition figure: no test sequence or none of the rows {list(variants)}"]
    runs = [r for row in rows for r in row.runs]
    gt_path = _ground_truth_path(seq, runs, gt_dir)
    if gt_path is None:
        return None, None, [f"condition figure: no ground truth for sequence {seq}"]
    gt, _ = load_kitti_poses(gt_path)
    errors, warnings = {}, []
    for row in rows:
        run = _plot_run(row)
        if not run.trajectory_path(seq).is_file():
            warnings.append(f"condition figure: {row.label} has no trajectory {run.trajectory_path(seq)}")
            continue
        poses, frame_ids = load_kitti_poses(run.trajectory_path(seq))
        result = kitti_odometry_metrics(poses, gt, alignment=alignment, frame_ids=frame_ids)
        errors[row.label] = (result.rpe_frame_ids, result.rpe_trans_per_frame)
    sections = load_sections(_data_file(Path("sequences") / seq / "conditions.json", runs))
    path = Path(out_dir) / f"rpe_conditions_{seq}.png"
    plot_rpe_along_sequence(errors, path, title=f"Sequence {seq}: per-frame translation error", sections=sections)
    shaded = ", ".join(f"{kind} {start}–{start + length - 1}" for kind, start, length in sections) or "none"
    caption = (f"Per-frame translation error along sequence {seq} ({', '.join(errors)}; seed-0 jobs); "
               f"shaded hard sections (frames): {shaded}.")
    return path, caption, warnings
