"""KITTI odometry evaluation of trajectory files: ``python -m fusionvo.evaluate``.

    python -m fusionvo.evaluate pred_dir=DIR gt_dir=DIR seqs=[9,10] alignment=7dof
    python -m fusionvo.evaluate pred_dir=[runA/trajectories,runB/trajectories] gt_dir=DIR
    python -m fusionvo.evaluate pred_dir=results/ gt_dir=DIR     # results/<method>/NN.txt

``pred_dir`` is a folder of ``NN.txt`` KITTI pose files (one method, named by the folder), a folder
of such folders (one method each), or a list of either. Prints a table of ATE RMSE, t_rel, r_rel
and RPE per sequence and method with their average, and writes ``metrics.json`` and PNG plots
(``plots/``) into ``out_dir`` (default: the pred_dir itself, or the common parent of several).

When ``gt_dir`` is a dataset's ``<root>/poses`` folder and ``<root>/sequences/NN/conditions.json``
exists (the synthetic set), the RPE per camera condition is reported too (``metrics.json``
``"conditions"``, a second table) and the rpe plots shade the hard sections
(:mod:`fusionvo.metrics.conditions`).

All logic is in importable functions (:func:`evaluate_predictions`); ``main(argv)`` runs the command line
in-process (bad input: one ``error:`` line, exit code 2; :mod:`fusionvo.utils.cli`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, ListConfig, OmegaConf
from rich.console import Console
from rich.progress import track
from rich.table import Table

from fusionvo.metrics.conditions import CONDITIONS, condition_breakdown, load_frame_conditions, load_sections
from fusionvo.metrics.odometry import ALIGNMENTS, OdometryResult, average_summaries, kitti_odometry_metrics
from fusionvo.trajectory import find_sequence_files, load_kitti_poses, sequence_name
from fusionvo.utils.cli import require, run_hydra_app, run_job
from fusionvo.utils.run_files import json_safe

__all__ = [
    "EvaluationResult",
    "conditions_table",
    "discover_methods",
    "evaluate_predictions",
    "load_ground_truth",
    "load_ground_truth_conditions",
    "metrics_summary",
    "normalize_sequences",
    "results_table",
    "write_plots",
]


@dataclass
class EvaluationResult:
    """What :func:`evaluate_predictions` computed and wrote.

    Attributes:
        results: ``{method: {seq: OdometryResult}}``.
        gt: ``{seq: (M, 4, 4) ground-truth poses}``.
        out_dir: where ``metrics.json`` and ``plots/`` went (None if nothing was written).
        metrics_path: the ``metrics.json`` written, or None.
        plot_paths: the PNGs written.
        labels: ``{seq: (M,) per-frame condition labels}`` of the sequences with a conditions.json.
        sections: ``{seq: [(kind, start, length), ...]}`` of the same sequences.
    """

    results: dict[str, dict[str, OdometryResult]]
    gt: dict[str, np.ndarray]
    out_dir: Path | None = None
    metrics_path: Path | None = None
    plot_paths: list[Path] = field(default_factory=list)
    labels: dict[str, np.ndarray] = field(default_factory=dict)
    sections: dict[str, list[tuple[str, int, int]]] = field(default_factory=dict)

    @property
    def summary(self) -> dict:
        """The JSON-ready summary (see :func:`metrics_summary`)."""
        return metrics_summary(self.results, self.labels)


def normalize_sequences(seqs: int | str | Sequence[int | str] | None) -> list[str] | None:
    """Sequence names from ints or strings: ``[9, "10"]`` -> ``["09", "10"]``; None stays None."""
    if seqs is None:
        return None
    if isinstance(seqs, int | str):
        seqs = [seqs]
    names = [sequence_name(s) for s in seqs]
    if not names:
        raise ValueError("seqs is an empty list: give sequence numbers like [9, 10], or null for all")
    return sorted(set(names))


def discover_methods(pred_dirs: str | Path | Sequence[str | Path]) -> dict[str, dict[str, Path]]:
    """Find the methods and their pose files.

    Args:
        pred_dirs: one folder or a list; each either holds ``NN.txt`` files (a method named by the
            folder) or sub-folders that do (one method each).

    Returns:
        ``{method: {seq: file}}``.
    """
    if isinstance(pred_dirs, str | Path):
        pred_dirs = [pred_dirs]
    if not pred_dirs:
        raise ValueError("pred_dir is empty: give a folder of NN.txt pose files (or a list of them)")
    methods: dict[str, dict[str, Path]] = {}
    for folder in map(Path, pred_dirs):
        if not folder.is_dir():
            raise FileNotFoundError(f"pred_dir {folder} does not exist")
        files = find_sequence_files(folder)
        found = {_method_name(folder): files} if files else {}
        if not files:
            for sub in sorted(p for p in folder.iterdir() if p.is_dir()):
                sub_files = find_sequence_files(sub)
                if sub_files:
                    found[sub.name] = sub_files
        if not found:
            raise ValueError(f"pred_dir {folder}: no pose file named like 09.txt in it or in its sub-folders")
        for name, seq_files in found.items():
            if name in methods:
                raise ValueError(f"two prediction folders give the same method name {name!r}; rename one")
            methods[name] = seq_files
    return methods


def _method_name(folder: Path) -> str:
    """A run's ``<run>/trajectories`` folder is named after the run, not after 'trajectories'."""
    folder = folder.resolve()
    return folder.parent.name if folder.name == "trajectories" else folder.name


def load_ground_truth(gt_dir: str | Path, seqs: Sequence[str]) -> dict[str, np.ndarray]:
    """Ground-truth poses ``{seq: (M, 4, 4)}`` from ``gt_dir/NN.txt``.

    Raises:
        FileNotFoundError: ``gt_dir`` or a sequence's file does not exist.
    """
    gt_dir = Path(gt_dir)
    if not gt_dir.is_dir():
        raise FileNotFoundError(f"gt_dir {gt_dir} does not exist")
    available = find_sequence_files(gt_dir)
    gt = {}
    for seq in seqs:
        if seq not in available:
            raise FileNotFoundError(
                f"no ground truth for sequence {seq}: {gt_dir / f'{seq}.txt'} does not exist"
            )
        poses, frame_ids = load_kitti_poses(available[seq])
        if frame_ids is not None:
            raise ValueError(
                f"{available[seq]}: ground truth must list every frame (12 numbers a line), not frame ids"
            )
        gt[seq] = poses
    return gt


def load_ground_truth_conditions(
    gt_dir: str | Path, gt: dict[str, np.ndarray]
) -> tuple[dict[str, np.ndarray], dict[str, list[tuple[str, int, int]]]]:
    """Per-frame condition labels and hard sections of the sequences that have them.

    Looks for ``<gt_dir>/../sequences/NN/conditions.json`` (``gt_dir`` = a dataset's ``poses/``).

    Args:
        gt_dir: folder of the ground-truth ``NN.txt`` files.
        gt: ``{seq: (M, 4, 4)}`` ground truth (M = frames the labels must cover).

    Returns:
        ``labels {seq: (M,)}`` and ``sections {seq: [(kind, start, length)]}``, both without the
        sequences that have no conditions file (empty dicts for KITTI).
    """
    labels, sections = {}, {}
    for seq, poses in gt.items():
        path = Path(gt_dir).parent / "sequences" / seq / "conditions.json"
        if path.is_file():
            labels[seq] = load_frame_conditions(path, len(poses))
            sections[seq] = load_sections(path)
    return labels, sections


def _evaluate_file(file: Path, gt: np.ndarray, alignment: str) -> OdometryResult:
    poses, frame_ids = load_kitti_poses(file)
    try:
        return kitti_odometry_metrics(poses, gt, alignment, frame_ids)
    except ValueError as err:
        raise ValueError(f"{file}: {err}") from None


def evaluate_predictions(
    pred_dir: str | Path | Sequence[str | Path],
    gt_dir: str | Path,
    seqs: int | str | Sequence[int | str] | None = None,
    alignment: str = "7dof",
    plots: bool = True,
    out_dir: str | Path | None = None,
    write: bool = True,
    progress: bool = False,
) -> EvaluationResult:
    """Evaluate one or several methods' trajectory files against KITTI ground truth.

    Args:
        pred_dir: prediction folder(s), see :func:`discover_methods`.
        gt_dir: folder of ground-truth ``NN.txt`` files.
        seqs: sequences (ints or strings); None = every sequence found in the predictions
            (then every method must hold all of them).
        alignment: ``none`` | ``scale`` | ``6dof`` | ``7dof``.
        plots: write the PNG plots.
        out_dir: where ``metrics.json`` and ``plots/`` go; default: ``pred_dir``, or the common
            parent folder of several.
        write: write ``metrics.json`` (and plots); False computes only.
        progress: show a progress bar.

    Returns:
        :class:`EvaluationResult`.
    """
    if alignment not in ALIGNMENTS:
        raise ValueError(f"alignment {alignment!r}: expected one of {', '.join(ALIGNMENTS)}")
    methods = discover_methods(pred_dir)
    wanted = normalize_sequences(seqs)
    if wanted is None:
        wanted = sorted(set().union(*(files.keys() for files in methods.values())))
    for name, files in methods.items():
        missing = [s for s in wanted if s not in files]
        if missing:
            folder = next(iter(files.values())).parent
            raise FileNotFoundError(
                f"method {name} ({folder}) has no prediction for sequence(s) {', '.join(missing)}"
                + (" (pass seqs=[...] to evaluate a subset)" if seqs is None else "")
            )
    gt = load_ground_truth(gt_dir, wanted)
    jobs = [(name, seq) for name in methods for seq in wanted]
    if progress:
        jobs = track(jobs, description="Evaluating", transient=True)
    results: dict[str, dict[str, OdometryResult]] = {name: {} for name in methods}
    for name, seq in jobs:
        results[name][seq] = _evaluate_file(methods[name][seq], gt[seq], alignment)

    labels, sections = load_ground_truth_conditions(gt_dir, gt)
    evaluation = EvaluationResult(results=results, gt=gt, labels=labels, sections=sections)
    if not write:
        return evaluation
    if out_dir is None:
        dirs = [pred_dir] if isinstance(pred_dir, str | Path) else list(pred_dir)
        out_dir = (
            Path(dirs[0]) if len(dirs) == 1 else Path(os.path.commonpath([Path(d).resolve() for d in dirs]))
        )
    evaluation.out_dir = Path(out_dir)
    evaluation.out_dir.mkdir(parents=True, exist_ok=True)
    summary = metrics_summary(results, labels)
    summary.update(gt_dir=str(gt_dir), alignment=alignment, sequences=wanted)
    evaluation.metrics_path = evaluation.out_dir / "metrics.json"
    # NaN (no sub-sequence long enough) -> null, so metrics.json is strict JSON
    evaluation.metrics_path.write_text(json.dumps(json_safe(summary), indent=2) + "\n")
    if plots:
        evaluation.plot_paths = write_plots(
            results, gt, evaluation.out_dir / "plots", progress=progress, sections=sections
        )
    return evaluation


def metrics_summary(
    results: dict[str, dict[str, OdometryResult]], labels: dict[str, np.ndarray] | None = None
) -> dict:
    """``{"methods": {method: {seq: {t_rel, r_rel, ate_rmse, rpe_trans, rpe_rot, per_length,
    num_segments}, "average": {...}}}}`` (per_length keyed by metres as strings, values
    ``{"t_rel", "r_rel"}``); with condition ``labels`` ``{seq: (M,)}`` (not empty) also
    ``"conditions": {method: {seq: {condition: {rpe_trans, rpe_rot, pairs}}, "average": {...}}}``
    (:func:`fusionvo.metrics.condition_breakdown`; a sequence without labels counts as all normal)."""
    methods = {}
    for name, per_seq in results.items():
        entry: dict[str, dict] = {}
        for seq, result in per_seq.items():
            entry[seq] = {
                **result.summary(),
                "per_length": {str(n): {"t_rel": t, "r_rel": r} for n, (t, r) in result.per_length.items()},
                "num_segments": result.num_segments,
            }
        entry["average"] = average_summaries([r.summary() for r in per_seq.values()])
        methods[name] = entry
    summary: dict = {"methods": methods}
    if labels:
        summary["conditions"] = {name: condition_breakdown(per_seq, labels) for name, per_seq in results.items()}
    return summary


def results_table(results: dict[str, dict[str, OdometryResult]], alignment: str = "") -> Table:
    """A rich table: one row per (method, sequence) and an average row per method."""
    table = Table(title=f"KITTI odometry ({alignment} alignment)" if alignment else "KITTI odometry")
    for column in ("Method", "Seq", "ATE (m)", "t_rel (%)", "r_rel (°/100m)", "RPE (m)", "RPE (°)"):
        table.add_column(column, justify="left" if column in ("Method", "Seq") else "right")
    for name, per_seq in results.items():
        rows = [(seq, r.summary()) for seq, r in per_seq.items()]
        rows.append(("average", average_summaries([s for _, s in rows])))
        for k, (seq, s) in enumerate(rows):
            table.add_row(
                name if k == 0 else "",
                seq,
                f"{s['ate_rmse']:.3f}",
                f"{s['t_rel']:.3f}",
                f"{s['r_rel']:.3f}",
                f"{s['rpe_trans']:.3f}",
                f"{s['rpe_rot']:.3f}",
                style="bold" if seq == "average" else None,
                end_section=seq == "average",
            )
    return table


def conditions_table(conditions: dict[str, dict[str, dict[str, dict[str, float]]]]) -> Table:
    """A rich table of ``metrics_summary(...)["conditions"]``: RPE per method, sequence and condition."""
    table = Table(title="RPE by camera condition")
    for column in ("Method", "Seq", "Condition", "Pairs", "RPE (m)", "RPE (°)"):
        table.add_column(column, justify="left" if column in ("Method", "Seq", "Condition") else "right")
    for name, per_seq in conditions.items():
        for k, (seq, table_of_seq) in enumerate(per_seq.items()):
            for j, cond in enumerate(c for c in CONDITIONS if c in table_of_seq):
                row = table_of_seq[cond]
                table.add_row(
                    name if k == j == 0 else "", seq if j == 0 else "", cond, str(row["pairs"]),
                    f"{row['rpe_trans']:.3f}", f"{row['rpe_rot']:.3f}",
                    style="bold" if seq == "average" else None,
                )
    return table


def write_plots(
    results: dict[str, dict[str, OdometryResult]],
    gt: dict[str, np.ndarray],
    plot_dir: Path,
    progress: bool = False,
    sections: dict[str, list[tuple[str, int, int]]] | None = None,
) -> list[Path]:
    """Per sequence, all methods overlaid: ``trajectory_NN.png``, ``segment_errors_NN.png``, ``rpe_NN.png``
    (the last with ``sections[seq]`` shaded)."""
    # Imported here: matplotlib costs import time that metrics-only callers should not pay.
    from fusionvo.plots import plot_sequence

    seqs = sorted(set().union(*(per_seq.keys() for per_seq in results.values())))
    if progress:
        seqs = track(seqs, description="Plotting", transient=True)
    paths = []
    for seq in seqs:
        of_seq = {name: per_seq[seq] for name, per_seq in results.items() if seq in per_seq}
        paths += plot_sequence(seq, gt[seq], of_seq, plot_dir, sections=(sections or {}).get(seq, ()))
    return paths


def _config_value(cfg: DictConfig, key: str):
    value = require(cfg, key, "python -m fusionvo.evaluate pred_dir=DIR gt_dir=DIR")
    return OmegaConf.to_container(value) if isinstance(value, ListConfig) else value


def task(cfg: DictConfig) -> None:
    """The Hydra task function: evaluate, print the table, write metrics.json and plots
    (:func:`fusionvo.utils.cli.run_job`: one-line errors)."""
    run_job(lambda: _run(cfg), debug=cfg.get("debug", False), prog="fusionvo.evaluate")


def _run(cfg: DictConfig) -> None:
    console = Console()
    evaluation = evaluate_predictions(
        pred_dir=_config_value(cfg, "pred_dir"),
        gt_dir=_config_value(cfg, "gt_dir"),
        seqs=_config_value(cfg, "seqs"),
        alignment=cfg.alignment,
        plots=cfg.plots,
        out_dir=cfg.out_dir,
        progress=console.is_terminal,
    )
    console.print(results_table(evaluation.results, cfg.alignment))
    if evaluation.labels:
        console.print(conditions_table(evaluation.summary["conditions"]))
    console.print(f"wrote {evaluation.metrics_path} and {len(evaluation.plot_paths)} plots")


def main(argv: list[str] | None = None) -> None:
    """``python -m fusionvo.evaluate ARGS`` in this process (``argv``: ARGS, None: ``sys.argv[1:]``); a
    failure ends in ``SystemExit`` with the code of :mod:`fusionvo.utils.cli`."""
    run_hydra_app(task, "evaluate", argv, prog="fusionvo.evaluate")


if __name__ == "__main__":
    main()
